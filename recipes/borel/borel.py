"""BOReL (Dorfman, Shenfeld & Tamar 2021): offline meta-RL from per-task logged data (gridworld, point robot).

    brl run borel [env=gridworld|point_robot] [stage=collect|vae|relabel|train|eval|all|online]
                  [relabel.enabled=true|false] [seed=S]
                  [inputs.dataset=PATH] [inputs.vae=PATH] [inputs.hyper_dataset=PATH] [inputs.policy=PATH]
    python recipes/borel/borel.py [-m] [key=value ...]

The stages, each writing into the run's directory and reading its predecessor's output by path
(``stage=all`` runs them in order, skipping those whose output is given, e.g. ``inputs.dataset=PATH``
trains on an existing dataset):

1. ``collect``: one DQN per task (TorchRL's ``DQNLoss``; the 21 goals' networks evaluated as one
   batched ensemble), each trained on its own task's trial env with random start cells; every trial it
   collects is kept, so the dataset is its whole replay buffer (``dataset/``: memory-mapped, manifest,
   atomic, resumable -- ``collect.path=`` an unfinished dataset continues it). ``env=point_robot``:
   one SAC per task (TorchRL's ``SACLoss``, the networks again one ensemble each), random starts.
2. ``vae``: variBAD's encoder and reward decoder (gridworld: multi-head Bernoulli; point robot:
   regression on ``(m, s′)``) trained offline on whole trials of the
   dataset, with reward relabelling (``relabel.enabled``): a trial's first ``relabel.episodes`` episodes
   replaced by other tasks' and their rewards recomputed for this trial's goal (``vae/``).
3. ``relabel``: every transition's state augmented with the trained encoder's posterior
   (``hyper_dataset/``, a new dataset whose manifest names the source and the encoder's weights);
   ``relabel.policy_copies=K`` adds K reward-relabelled copies of every trial for the offline policy.
4. ``train``: DQN (point robot: SAC) on the hyper-states, meta-batches of ``train.tasks_per_batch`` tasks
   (``policy/``), evaluated online along the way.
5. ``eval``: the policy online and greedy, the encoder updating the belief at every step, on every goal
   (point robot: ``env.eval_tasks`` goals evenly spaced on the semicircle); the undiscounted return of
   each episode, next to the exact Bayes-optimal values on the gridworld (``eval.csv``, ``curves.png``,
   ``belief.png``; point robot: ``behaviour.png``, the paths of episodes 1 and 2).

``stage=online`` is online off-policy variBAD instead ("online BOReL", ``recipes/borel/online.py``): the
same VAE and DQN / SAC trained online from a replay buffer of trials, evaluated against environment frames.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import hydra
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType
from tqdm import tqdm

from brl_torchrl.beliefs import VAEBelief
from brl_torchrl.data import DatasetWriter, RewardRelabel, env_metadata, load_dataset
from brl_torchrl.data.relabel import check_encoder, relabel_states, state_dict_sha256
from brl_torchrl.loggers import check_logger_config, finish_logger, log_image, log_metrics, make_logger
from brl_torchrl.results import make_run_dir, register_resolvers, save_figure_atomic, write_bytes_atomic, \
    write_csv_atomic

from brl_recipes.borel.agents import (HYPER_STATE, TERMINALS, TaskBatchSampler, hyper_state_policy,
                                      make_collection_agent)
from brl_recipes.borel.continuous import make_sac_collection_agent
from brl_recipes.borel.tasks import (ENVS, LOSSES, build_offline_agent, build_vae, evaluate, goal_reward,
                                     is_grid, make_base_env, make_prior, reward_function, train_goals)
from brl_recipes.borel.online import online
from brl_recipes.schema import (ConfigError, RunConfig, check_output_dir, config_dict, recipe_main, setting,
                                validate)
from brl_recipes.varibad.references import reference_values
from brl_recipes.varibad.utils import (load_checkpoint, rollout_trial, save_checkpoint, set_torch_rng_state,
                                      torch_rng_state)
from brl_recipes.varibad.visualise import belief_figure, curves_figure, task_figure

register_resolvers()

STAGES = ("collect", "vae", "relabel", "train", "eval", "all", "online")
#: the online policy's reward (``online.reward``): the collected one, or R⁺ under the VAE's / the exact belief
ONLINE_REWARDS = ("env", "belief_vae", "belief_exact")
#: the online policy's belief input (``online.belief``): the VAE's posterior, its reward decoder's goal
#: distribution over the cells (gridworld), or the exact posterior (gridworld)
ONLINE_BELIEFS = ("vae", "decoded", "exact")
STAGE_FORMAT = "brl-borel-stage"
#: the rollout keys a dataset keeps (the writer adds ``task`` and ``task_id``)
DATASET_KEYS = ["observation", "action", "episode", ("next", "observation"), ("next", "final_observation"),
                ("next", "reward"), ("next", "done"), ("next", "terminated"), ("next", "truncated"),
                ("next", "inner_done"), ("next", "episode"), ("next", "task")]
EVAL_SEED_OFFSET = 15485863


# ---------------------------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    name: str = setting("gridworld", choices=ENVS)
    size: int = setting(5, ge=3, le=64)  # gridworld side
    horizon: int = setting(15, ge=1)
    episodes: int = setting(4, ge=2)
    train_tasks: int = setting(80, ge=2)  # point robot: goals collected (the gridworld collects all 21)
    eval_tasks: int = setting(20, ge=1)  # point robot: evaluation goals, evenly spaced on the semicircle


def _existing_dir(value: str | None) -> str | None:
    return None if value is None or Path(value).is_dir() else "no such directory"


@dataclass
class InputsConfig:
    dataset: str | None = setting(None, check=_existing_dir)
    vae: str | None = setting(None, check=_existing_dir)
    hyper_dataset: str | None = setting(None, check=_existing_dir)
    policy: str | None = setting(None, check=_existing_dir)


@dataclass
class CollectConfig:
    path: str | None = setting(None)
    trials_per_task: int = setting(510, ge=1)
    initial_trials: int = setting(10, ge=0)
    trials_per_iteration: int = setting(5, ge=1)
    updates_per_iteration: int = setting(200, ge=0)
    batch_size: int = setting(256, ge=1)
    layers: list[int] = setting([16, 16], ge=1)
    lr: float = setting(3e-4, gt=0.0, le=1.0)
    gamma: float = setting(0.99, ge=0.0, le=1.0)
    target_tau: float = setting(0.005, gt=0.0, le=1.0)
    eps_init: float = setting(1.0, ge=0.0, le=1.0)
    eps_end: float = setting(0.0, ge=0.0, le=1.0)
    eps_trials: int = setting(250, ge=1)
    start: str = setting("uniform", choices=("uniform", "prior"))
    write_every: int = setting(10, ge=1)
    alpha: float = setting(0.01, gt=0.0)  # SAC's entropy coefficient (continuous actions)


@dataclass
class VAEConfig:
    lr: float = setting(3e-4, gt=0.0, le=1.0)
    latent_dim: int = setting(5, ge=1)
    hidden_size: int = setting(64, ge=1)
    action_embedding: int = setting(0, ge=0)
    reward_embedding: int = setting(8, ge=0)
    state_embedding: int = setting(32, ge=0)
    decoder_layers: list[int] = setting([32, 32], ge=1)
    kl_weight: float = setting(0.05, ge=0.0)
    kl_to: str = setting("previous", choices=("previous", "prior"))
    batch_trials: int = setting(64, ge=1)
    updates: int = setting(3000, ge=1)
    elbo_subsample: int | None = setting(None, ge=1)  # ELBO terms (posteriors) drawn per trial; null: all
    decode_subsample: int | None = setting(None, ge=1)  # decoded steps drawn per posterior; null: all
    decode_task: bool = setting(False)  # variBAD's task decoder beside the reward decoder (the trial's task)
    state_input: str = setting("coords", choices=("coords", "cell"))  # encoder input: (x, y) or the cell one-hot


@dataclass
class RelabelConfig:
    enabled: bool = setting(True)
    episodes: int = setting(2, ge=1)
    policy_copies: int = setting(0, ge=0)  # reward-relabelled copies of each trial in the offline RL data
    policy_original: bool = setting(True)  # the original trials kept beside those copies


@dataclass
class TrainConfig:
    loss: str = setting("dqn", choices=("dqn", "cql", "sac"))
    terminal: str = setting("goal", choices=TERMINALS)
    cql_weight: float = setting(1.0, ge=0.0)
    layers: list[int] = setting([64, 64], ge=1)
    lr: float = setting(3e-4, gt=0.0, le=1.0)
    gamma: float = setting(0.99, ge=0.0, le=1.0)
    target_tau: float = setting(0.005, gt=0.0, le=1.0)
    tasks_per_batch: int = setting(16, ge=1)
    transitions_per_task: int = setting(256, ge=1)
    updates: int = setting(30000, ge=1)
    eval_interval: int = setting(2500, ge=1)
    alpha: float = setting(0.01, gt=0.0)  # SAC's entropy coefficient (continuous actions)


@dataclass
class EvalConfig:
    extra_episodes: int = setting(2, ge=0)


@dataclass
class OnlineConfig:
    frames: int = setting(1_000_000, ge=1)
    num_envs: int = setting(16, ge=1)
    initial_trials: int = setting(320, ge=0)
    buffer_trials: int = setting(10000, ge=1)
    vae_updates: int = setting(10, ge=0)
    rl_updates: int = setting(50, ge=0)
    rl_batch_trials: int = setting(16, ge=1)
    eps_init: float = setting(1.0, ge=0.0, le=1.0)
    eps_end: float = setting(0.1, ge=0.0, le=1.0)
    eps_frames: int = setting(200_000, ge=1)
    eval_interval: int = setting(20, ge=1)
    reward: str = setting("env", choices=ONLINE_REWARDS)
    belief: str = setting("vae", choices=ONLINE_BELIEFS)
    kl_weight: float | None = setting(None, ge=0.0)  # the online VAE's KL weight (null: vae.kl_weight)
    belief_samples: int = setting(40, ge=1)
    belief_normalise: bool = setting(True)


@dataclass
class BorelConfig(RunConfig):
    """``brl run borel``: the offline meta-RL recipe's config."""

    stage: str = setting("all", choices=STAGES)
    threads: int = setting(1, ge=1, le=1024)
    env: EnvConfig = setting(EnvConfig)
    inputs: InputsConfig = setting(InputsConfig)
    collect: CollectConfig = setting(CollectConfig)
    vae: VAEConfig = setting(VAEConfig)
    relabel: RelabelConfig = setting(RelabelConfig)
    train: TrainConfig = setting(TrainConfig)
    eval: EvalConfig = setting(EvalConfig)
    online: OnlineConfig = setting(OnlineConfig)
    progress: bool = setting(True)
    plot: bool = setting(True)
    output_dir: str = setting("runs/borel", check=check_output_dir)


#: the input each stage run alone needs
NEEDS = {"vae": "dataset", "relabel": "vae", "train": "hyper_dataset", "eval": "policy"}
#: the inputs each stage reads (stage=all: any, each given one skips the stage that makes it)
READS = {"collect": (), "vae": ("dataset",), "relabel": ("vae",), "train": ("hyper_dataset", "vae"),
         "eval": ("policy",), "online": (), "all": ("dataset", "vae", "hyper_dataset", "policy")}


#: options that only the gridworld serves: (field, value, why, what to use instead)
GRID_ONLY = [
    (("online", "reward"), "belief_exact", "the exact goal posterior exists for env.name=gridworld only",
     "online.reward=belief_vae or env"),
    (("online", "belief"), "exact", "the exact goal posterior exists for env.name=gridworld only",
     "online.belief=vae"),
    (("online", "belief"), "decoded", "a goal distribution over the cells needs the gridworld's multi-head "
     "reward decoder", "online.belief=vae"),
    (("vae", "state_input"), "cell", "a one-hot of the cell needs the gridworld's cells",
     "vae.state_input=coords"),
]


def check_config(cfg) -> dict:
    """The config against :class:`BorelConfig`, then what ties fields together (``ConfigError`` naming the
    field), before anything is built or written."""
    out = validate(config_dict(cfg), BorelConfig)
    e, c = out["env"], out["collect"]
    if out["relabel"]["episodes"] >= e["episodes"]:
        raise ConfigError(f"relabel.episodes={out['relabel']['episodes']}: it must be below env.episodes="
                          f"{e['episodes']} (the trial's last episodes keep their own task's data)")
    if c["initial_trials"] > c["trials_per_task"]:
        raise ConfigError(f"collect.initial_trials={c['initial_trials']}: it must not exceed "
                          f"collect.trials_per_task={c['trials_per_task']}")
    name = e["name"]
    if out["train"]["loss"] not in LOSSES[name]:
        raise ConfigError(f"train.loss={out['train']['loss']!r}: env.name={name} takes "
                          f"{' or '.join(LOSSES[name])} ({'discrete' if name == 'gridworld' else 'continuous'} "
                          f"actions)")
    tasks = len(make_prior(cfg).goal_cells) if name == "gridworld" else e["train_tasks"]
    if out["train"]["tasks_per_batch"] > tasks:
        where = "goal cells of the gridworld" if name == "gridworld" else "training goals (env.train_tasks)"
        raise ConfigError(f"train.tasks_per_batch={out['train']['tasks_per_batch']}: larger than the {tasks} "
                          f"{where} the dataset holds")
    o = out["online"]
    if name != "gridworld":
        for (group, key), value, why, instead in GRID_ONLY:
            if out[group][key] == value:
                raise ConfigError(f"{group}.{key}={value}: {why} (env.name={name}); use {instead}")
    if o["belief"] == "exact" and o["reward"] == "belief_vae":
        raise ConfigError("online.reward=belief_vae: it needs the VAE, which online.belief=exact does not train; "
                          "use online.reward=env or belief_exact, or online.belief=vae")
    unread = [k for k, v in out["inputs"].items() if v is not None and k not in READS[out["stage"]]]
    if unread:
        reads = ", ".join(f"inputs.{k}" for k in READS[out["stage"]]) or "no inputs"
        raise ConfigError(f"inputs.{unread[0]}: stage={out['stage']} does not read it (it reads {reads}); "
                          f"drop it, or run the stage that does")
    need = NEEDS.get(out["stage"])
    if need is not None and out["inputs"][need] is None:
        raise ConfigError(f"stage={out['stage']} reads the previous stage's output: set inputs.{need}=PATH "
                          f"(or run stage=all)")
    if c["path"] is not None and out["stage"] in ("collect", "all"):
        p = Path(c["path"])
        if p.exists():
            raise ConfigError(f"collect.path={c['path']}: a dataset exists there already (a dataset is written "
                              f"once); an unfinished collection is the folder {p.name}.partial, which is resumed")
    return out


def _writable_path(field: str, path) -> None:
    """Refuse a path whose nearest existing ancestor is not a writable directory (before anything is made)."""
    p = Path(path).absolute()
    parent = next((a for a in p.parents if a.exists()), None)
    try:  # a real directory made and removed there (os.access says yes to root on read-only file systems)
        if parent is None or not parent.is_dir():
            raise OSError("not a directory")
        os.rmdir(tempfile.mkdtemp(dir=parent, prefix=".brl-write-check-"))
    except OSError as err:
        raise ConfigError(f"{field}={path}: cannot be created ({parent} is not a writable directory: "
                          f"{err.strerror or err})") from None


def check_inputs(cfg) -> None:
    """Each input the stage reads, checked before the run folder is made (a ``ValueError`` naming the file
    and field: the same checks the stage itself makes), so a bad input leaves nothing behind."""
    stage, given = cfg.stage, cfg.inputs
    if stage in ("collect", "all") and given.dataset is None and cfg.collect.path is not None:
        _writable_path("collect.path", cfg.collect.path)
    env = make_base_env(cfg, 1, cfg.env.episodes, 0)
    if given.dataset is not None and stage in ("vae", "all"):
        check_encoder(build_vae(cfg, cfg.vae).encoder, load_dataset(given.dataset, expect_env=env))
    if given.vae is not None and stage in ("relabel", "all") and not (stage == "all" and given.hyper_dataset):
        read_stage(given.vae, "vae")
    if given.hyper_dataset is not None and stage in ("train", "all") and not (stage == "all" and given.policy):
        hyper = load_dataset(given.hyper_dataset, expect_env=env)
        if HYPER_STATE not in hyper.data.keys():
            raise ValueError(f"dataset {str(hyper.path)!r}: field schema lacks {HYPER_STATE!r} (not a "
                             f"state-relabelled dataset: run stage=relabel first)")
        _vae_of_hyper_dataset(cfg, hyper)
    if given.policy is not None and stage in ("eval", "all"):
        read_stage(given.policy, "policy")


# ---------------------------------------------------------------------------------------------- stage files
def _sha256_file(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def write_stage(folder: Path, stage: str, weights: dict, sources: dict, info: dict) -> Path:
    """``folder/weights.pt`` (a verified checkpoint) and ``folder/manifest.json`` naming the stage, its
    sources (paths and the sha256 of their manifests) and the weights' sha256; the manifest is written
    last, so a folder without one is an interrupted stage."""
    folder.mkdir(parents=True, exist_ok=True)
    save_checkpoint(folder / "weights.pt", weights)
    manifest = {"format": STAGE_FORMAT, "stage": stage, "weights": "weights.pt",
                "weights_sha256": _sha256_file(folder / "weights.pt"),
                "sources": {k: {"path": str(Path(p).resolve()),
                                "manifest_sha256": _sha256_file(Path(p) / "manifest.json")}
                            for k, p in sources.items()},
                **info}
    write_bytes_atomic(folder / "manifest.json", json.dumps(manifest, indent=1).encode())
    return folder


def read_stage(folder, stage: str) -> tuple[dict, dict]:
    """The manifest and weights of a stage folder, checked: its manifest's format and stage, the weights'
    checksum, and that every source it was made from still has the manifest it had (``ValueError``
    naming the file and field otherwise)."""
    folder = Path(folder)
    mpath = folder / "manifest.json"
    if not mpath.is_file():
        raise ValueError(f"{stage} folder {str(folder)!r}: no manifest.json (not a {stage} stage's output, or the "
                         f"stage was interrupted)")
    try:
        manifest = json.loads(mpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"manifest {str(mpath)!r}: not valid JSON ({err})") from None
    if manifest.get("format") != STAGE_FORMAT or manifest.get("stage") != stage:
        raise ValueError(f"manifest {str(mpath)!r}: field format/stage is {manifest.get('format')!r}/"
                         f"{manifest.get('stage')!r}, expected {STAGE_FORMAT!r}/{stage!r}")
    weights = folder / manifest.get("weights", "weights.pt")
    if not weights.is_file() or _sha256_file(weights) != manifest.get("weights_sha256"):
        raise ValueError(f"{stage} weights {str(weights)!r}: missing or their sha256 differs from field "
                         f"weights_sha256 of {str(mpath)!r}")
    for name, src in manifest.get("sources", {}).items():
        m = Path(src["path"]) / "manifest.json"
        if not m.is_file() or _sha256_file(m) != src["manifest_sha256"]:
            raise ValueError(f"manifest {str(mpath)!r}: field sources.{name} names {src['path']!r}, which is "
                             f"missing or has changed since this stage was made")
    return manifest, load_checkpoint(weights)


# ---------------------------------------------------------------------------------------------- 1. collect
def _collection_state_path(path: Path) -> Path:
    return path.with_name(path.name + ".collect-state.pt")


def collect(cfg, run_dir: Path, logger) -> Path:
    """Stage 1: the per-task agents' (DQN / SAC) whole replay buffers as a dataset; returns its path."""
    c, dev = cfg.collect, torch.device(cfg.device)
    path = Path(c.path) if c.path is not None else run_dir / "dataset"
    goals = train_goals(cfg).to(dev)
    K, m, T = len(goals), c.trials_per_iteration, cfg.env.horizon * cfg.env.episodes
    env = TransformedEnv(make_base_env(cfg, K * m, cfg.env.episodes, cfg.seed, start=c.start))
    tasks = goals.repeat_interleave(m, 0)  # sub-env j runs task j // m
    iterations = math.ceil(c.trials_per_task / m)
    capacity = iterations * m * T  # per task: every transition is kept
    if is_grid(cfg):
        agent = make_collection_agent(c, goals.cpu(), make_prior(cfg).num_states, 2, env.action_spec, capacity,
                                      dev)
    else:
        agent = make_sac_collection_agent(c, goals, 2, env.action_spec, capacity, goal_reward(cfg), dev)
    meta = env_metadata(env)
    skip = ("path", "write_every") + (("alpha",) if is_grid(cfg) else ())
    settings = {k: v for k, v in OmegaConf.to_container(c, resolve=True).items() if k not in skip}
    writer = DatasetWriter(path, env=meta, agent={"name": "DQN" if is_grid(cfg) else "SAC", "per_task": True,
                                                  "seed": cfg.seed, **settings}, resume=True)
    state_path = _collection_state_path(path)
    start_it = 0
    if not writer.complete and writer.progress() and state_path.is_file():
        # resume from the collector's state saved after a commit; trials committed after it (a crash
        # between the commit and the state) are collected again identically and skipped by add_trials
        state = load_checkpoint(state_path)
        start_it = state["iteration"]
        done = [writer.num_trials(k) for k in range(K)]
        if any(d < start_it * m for d in done):
            raise ValueError(f"{state_path}: the collector's state (iteration {start_it}) is ahead of the trials "
                             f"committed in {writer.partial} ({done}); delete both to collect afresh")
        agent.buffer.extend(torch.stack([writer.committed_trials(k)[: start_it * m] for k in range(K)], 0)
                            .reshape(K, -1).to(dev))
        agent.load_state_dict(state["agent"])
        set_torch_rng_state(state["torch_rng"])
        env.base_env.set_rng_state(state["env_rng"])
        print(f"collect: resuming {path} at iteration {start_it} ({start_it * m} trials per task)", flush=True)
    pending: list[TensorDict] = []
    bar = tqdm(range(start_it, iterations), disable=not cfg.progress, desc="collect")
    initial_its = math.ceil(c.initial_trials / m)
    eps_steps = c.eps_trials * T  # frames per task over which epsilon anneals
    for it in bar if not writer.complete else []:
        # epsilon: 1 over the initial random trials, then annealed linearly over eps_trials per task
        frames = max(0, it - initial_its) * m * T
        eps = 1.0 if it < initial_its else c.eps_init + min(1.0, frames / eps_steps) * (c.eps_end - c.eps_init)
        agent.explore.eps.fill_(eps)
        td = rollout_trial(env, agent.policy, T, ExplorationType.RANDOM, tasks)
        td["task"] = td["next", "task"]  # (the root entry at t = 0 is the previous trial's: set_tasks)
        batch = td.select(*DATASET_KEYS, "task")
        batch.set("task_id", torch.arange(K, device=dev).repeat_interleave(m).unsqueeze(-1).expand(K * m, T))
        agent.buffer.extend(batch.reshape(K, -1))  # (sub-envs are task-major: rows k*m .. k*m+m-1)
        pending.append(batch.cpu())
        updates = c.updates_per_iteration if it >= initial_its else 0
        losses = [agent.update(c.batch_size) for _ in range(updates)]
        if (it + 1) % c.write_every == 0 or it + 1 == iterations:
            block = torch.stack(pending, 0)  # [iterations, K*m, T]
            for k in range(K):
                trials = block[:, k * m:(k + 1) * m].reshape(-1, T)
                writer.add_trials(k, goals[k].reshape(-1).tolist(), trials,
                                  first_trial=(it + 1 - len(pending)) * m)
            pending.clear()
            save_checkpoint(state_path, {"iteration": it + 1, "agent": agent.state_dict(),
                                         "torch_rng": torch_rng_state(), "env_rng": env.base_env.rng_state()})
        ret = float(td["next", "reward"].sum() / (K * m))
        log_metrics(logger, {"collect/trial_return": ret, "collect/epsilon": eps,
                             **({"collect/loss": sum(losses) / len(losses)} if losses else {})}, it)
        bar.set_postfix(ret=f"{ret:.2f}", eps=f"{eps:.2f}")
    dataset = writer.finalize()
    state_path.unlink(missing_ok=True)
    print(f"collect: {dataset.num_trials} trials, {dataset.num_transitions} transitions -> {path}", flush=True)
    return path


# ---------------------------------------------------------------------------------------------- 2. vae
def train_vae(cfg, run_dir: Path, dataset_path, logger) -> Path:
    """Stage 2: the VAE trained offline on whole trials (reward relabelling with ``relabel.enabled``)."""
    v, dev = cfg.vae, torch.device(cfg.device)
    env = make_base_env(cfg, 1, cfg.env.episodes, 0)
    ds = load_dataset(dataset_path, expect_env=env)
    vae = build_vae(cfg, v)
    check_encoder(vae.encoder, ds)
    optim = torch.optim.Adam(vae.parameters(), lr=v.lr)
    relabel = RewardRelabel(ds, reward_function(cfg, env), episodes=cfg.relabel.episodes,
                            enabled=cfg.relabel.enabled, seed=cfg.seed)
    rb = ds.replay_buffer(v.batch_trials, transform=relabel)
    history = []
    bar = tqdm(range(v.updates), disable=not cfg.progress, desc="vae")
    for i in bar:
        batch = rb.sample().to(dev)
        out = vae(batch)
        terms = {k: val for k, val in out.items() if k.startswith("loss_")}
        total = sum(terms.values())
        if not torch.isfinite(total):
            raise RuntimeError(f"vae: the ELBO is {float(total)} at update {i}; stopping (nothing written)")
        optim.zero_grad(set_to_none=True)
        total.backward()
        optim.step()
        if i % 100 == 0 or i + 1 == v.updates:
            row = {f"vae/{k}": float(val.detach()) for k, val in terms.items()}
            log_metrics(logger, row, i)
            history.append({"update": i, **row})
            bar.set_postfix(loss=f"{float(total.detach()):.3f}")
    info = {"config": OmegaConf.to_container(v, resolve=True), "relabel": OmegaConf.to_container(cfg.relabel),
            "final": history[-1], "env": OmegaConf.to_container(cfg.env)}
    return write_stage(run_dir / "vae", "vae", {"vae": vae.state_dict()}, {"dataset": dataset_path}, info)


def load_vae(cfg, folder) -> tuple[dict, object]:
    manifest, weights = read_stage(folder, "vae")
    vae = build_vae(cfg, OmegaConf.create(manifest["config"]))
    vae.load_state_dict(weights["vae"])
    return manifest, vae


# ---------------------------------------------------------------------------------------------- 3. relabel
def relabel(cfg, run_dir: Path, vae_dir) -> Path:
    """Stage 3: the dataset with every state augmented by the encoder's posterior (a new dataset)."""
    manifest, vae = load_vae(cfg, vae_dir)
    ds = load_dataset(manifest["sources"]["dataset"]["path"])
    out = run_dir / "hyper_dataset"
    r = cfg.relabel
    copies = {}
    if r.enabled and r.policy_copies > 0:  # reward relabelling for the policy's data too
        env = make_base_env(cfg, 1, cfg.env.episodes, 0)
        rr = RewardRelabel(ds, reward_function(cfg, env), episodes=r.episodes, seed=cfg.seed)
        copies = {"reward_relabel": rr,
                  "relabelled_copies": r.policy_copies, "keep_original": r.policy_original}
    # the next hyper-state holds the state reached (the point robot's continuous states: at an inner
    # episode's end, not the next episode's start; the gridworld keeps the start cell, as it was trained)
    relabel_states(ds, vae.encoder.eval(), out, hyperstate_key=HYPER_STATE,
                   next_hyperstate_observation_key=None if is_grid(cfg) else "final_observation", **copies)
    return out


# ---------------------------------------------------------------------------------------------- 4. train
def _vae_of_hyper_dataset(cfg, hyper) -> tuple[Path, object]:
    """The VAE folder whose encoder relabelled ``hyper`` (found next to it or through ``inputs.vae``),
    checked against the encoder's sha256 in the dataset's manifest."""
    rec = hyper.agent.get("state_relabelling", {})
    candidates = [Path(p) for p in (cfg.inputs.vae, Path(hyper.path).parent / "vae") if p is not None]
    for folder in candidates:
        if (folder / "manifest.json").is_file():
            _, vae = load_vae(cfg, folder)
            if state_dict_sha256(vae.encoder) == rec.get("encoder", {}).get("state_dict_sha256"):
                return folder, vae
    raise ValueError(f"dataset {str(hyper.path)!r}: no VAE folder whose encoder matches field "
                     f"agent.state_relabelling.encoder.state_dict_sha256 of its manifest (looked in "
                     f"{[str(p) for p in candidates]}; pass inputs.vae=PATH)")


def train(cfg, run_dir: Path, hyper_path, logger) -> tuple[Path, list]:
    """Stage 4: DQN / SAC on hyper-state transitions in meta-batches of tasks; evaluated online every
    ``train.eval_interval`` updates."""
    t, dev = cfg.train, torch.device(cfg.device)
    hyper = load_dataset(hyper_path, expect_env=make_base_env(cfg, 1, cfg.env.episodes, 0))
    vae_dir, vae = _vae_of_hyper_dataset(cfg, hyper)
    keys = [HYPER_STATE, "action", ("next", HYPER_STATE), ("next", "reward"), ("next", "done")]
    missing = [k for k in keys if k not in hyper.data.keys(include_nested=True)]
    if missing:
        raise ValueError(f"dataset {str(hyper.path)!r}: field schema lacks {missing} (not a state-relabelled "
                         f"dataset: run stage=relabel first)")
    data = hyper.data.select(*keys).to_tensordict().to(dev)
    entries = hyper.manifest["tasks"]
    gen = torch.Generator().manual_seed(cfg.seed)
    sampler = TaskBatchSampler(data, torch.tensor([e["offset"] for e in entries]),
                               torch.tensor([e["trials"] for e in entries]), t.tasks_per_batch,
                               t.transitions_per_task, gen, terminal=t.terminal,
                               goal_reward=goal_reward(cfg))
    agent = build_offline_agent(cfg, t, data[HYPER_STATE].shape[-1])
    episodes = cfg.env.episodes + cfg.eval.extra_episodes
    history, losses = [], []
    start = time.perf_counter()
    bar = tqdm(range(1, t.updates + 1), disable=not cfg.progress, desc="train")
    for i in bar:
        losses.append(agent.update(sampler.sample()))
        if i % t.eval_interval == 0 or i == t.updates:
            returns = evaluate(cfg, agent.actor, vae.encoder, episodes, cfg.seed + EVAL_SEED_OFFSET).mean(0)
            row = {"updates": i, "wall_s": round(time.perf_counter() - start, 2),
                   "loss": round(sum(losses) / len(losses), 6),
                   **{f"episode_{e + 1}": round(float(r), 4) for e, r in enumerate(returns)}}
            losses.clear()
            history.append(row)
            log_metrics(logger, {f"train/{k}": v for k, v in row.items() if k != "updates"}, i)
            bar.set_postfix(ep=" ".join(f"{float(r):.2f}" for r in returns[: cfg.env.episodes]))
    info = {"config": OmegaConf.to_container(t, resolve=True), "history": history,
            "vae": str(Path(vae_dir).resolve()), "env": OmegaConf.to_container(cfg.env)}
    folder = write_stage(run_dir / "policy", "policy", {"actor": agent.actor.state_dict()},
                         {"hyper_dataset": hyper_path}, info)
    return folder, history


# ---------------------------------------------------------------------------------------------- 5. eval
def final_evaluation(cfg, run_dir: Path, policy_dir, logger, history=None) -> dict:
    """Stage 5: per-episode returns on every goal beside the exact references; eval.csv and pictures."""
    manifest, weights = read_stage(policy_dir, "policy")
    # the policy's data came from the env this config describes (or the evaluation would run another one)
    hyper = load_dataset(manifest["sources"]["hyper_dataset"]["path"],
                         expect_env=make_base_env(cfg, 1, cfg.env.episodes, 0))
    cfg_vae = OmegaConf.merge(cfg, {"inputs": {"vae": manifest["vae"]}})
    _, vae = _vae_of_hyper_dataset(cfg_vae, hyper)
    agent = build_offline_agent(cfg, OmegaConf.create(manifest["config"]), hyper.data[HYPER_STATE].shape[-1])
    agent.actor.load_state_dict(weights["actor"])
    episodes = cfg.env.episodes + cfg.eval.extra_episodes
    returns = evaluate(cfg, agent.actor, vae.encoder, episodes, cfg.seed + EVAL_SEED_OFFSET).mean(0)
    prior = make_prior(cfg)
    # the gridworld's exact references (the point robot has none: its Bayes-optimal values are not known)
    refs = reference_values(prior, cfg.env.horizon, cfg.env.episodes, episodes) if is_grid(cfg) else {}
    label = "borel" + ("" if cfg.relabel.enabled else " (no relabelling)")
    rows = [[label, *[round(float(r), 4) for r in returns]]]
    rows += [[name, *[round(v, 4) for v in vals]] for name, vals in refs.items()]
    write_csv_atomic(run_dir / "eval.csv", ["agent", *[f"episode_{e + 1}" for e in range(episodes)]], rows)
    log_metrics(logger, {f"final/episode_{e + 1}": float(r) for e, r in enumerate(returns)}, 0)
    if cfg.plot:
        hist = history if history is not None else manifest.get("history", [])
        if hist:
            algo = "DQN" if is_grid(cfg) else "SAC"
            title = f"BOReL offline {algo} ({'with' if cfg.relabel.enabled else 'no'} reward relabelling)"
            rows_x = [{**r, "frames": r["updates"]} for r in hist]
            curves = curves_figure(rows_x, refs, cfg.env.episodes, title=title)
            curves.axes[0].set_xlabel(f"offline {algo} updates")
            save_figure_atomic(curves, run_dir / "curves.png", dpi=110, bbox_inches="tight")
            log_image(logger, "eval/curves", run_dir / "curves.png", 0)
        picture = _PictureAgent(prior, vae, agent.actor)
        if is_grid(cfg):
            fig, name = belief_figure(picture, _picture_cfg(cfg), seed=cfg.seed), "belief"
        else:  # the xy paths of episodes 1 and 2 over the goal semicircle, four goals
            fig = task_figure(picture, _picture_cfg(cfg), seed=cfg.seed,
                              title=f"BOReL offline SAC ({'with' if cfg.relabel.enabled else 'no'} reward "
                                    f"relabelling): one trial per goal")
            name = "behaviour"
        save_figure_atomic(fig, run_dir / f"{name}.png", dpi=110)
        log_image(logger, f"eval/{name}", run_dir / f"{name}.png", 0)
    return {"returns": [float(r) for r in returns], "references": refs}


class _PictureAgent(SimpleNamespace):
    """What ``belief_figure`` reads of an agent: its policy, prior, VAE and how it attaches to an env."""

    def __init__(self, prior, vae, actor):
        super().__init__(prior=prior, vae_loss=vae, encoder=vae.encoder, policy=hyper_state_policy(actor))

    def attach(self, env):
        env.append_transform(VAEBelief(self.encoder))
        return env


def _picture_cfg(cfg):
    """The meta-RL recipes' env config of the same env (what their picture functions read)."""
    env = {"name": cfg.env.name, "size": cfg.env.size, "horizon": cfg.env.horizon, "episodes": cfg.env.episodes,
           "task": {}, "variant": "borel", "reward": "sparse"}
    return OmegaConf.create({"env": env, "device": cfg.device, "eval": {"exploration": "deterministic"}})


# ---------------------------------------------------------------------------------------------- the recipe
def run(cfg, overrides=None):
    """Run ``cfg.stage`` (or all stages in order) into the run's own directory; returns what it made."""
    check_config(cfg)
    check_logger_config(cfg.logger)
    check_inputs(cfg)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    run_dir = make_run_dir(cfg, "borel", overrides)
    logger = make_logger(cfg.logger, run_dir, OmegaConf.to_container(cfg, resolve=True))
    stage, out = cfg.stage, {"out_dir": run_dir}
    try:
        given = cfg.inputs  # with stage=all, a stage whose output is given as an input is skipped

        def runs(name: str, output: str) -> bool:
            return stage == name or (stage == "all" and given[output] is None)

        dataset = given.dataset
        if runs("collect", "dataset"):
            dataset = out["dataset"] = collect(cfg, run_dir, logger)
        vae_dir = given.vae
        if runs("vae", "vae"):
            vae_dir = out["vae"] = train_vae(cfg, run_dir, dataset, logger)
        hyper = given.hyper_dataset
        if runs("relabel", "hyper_dataset"):
            hyper = out["hyper_dataset"] = relabel(cfg, run_dir, vae_dir)
        policy, history = given.policy, None
        if runs("train", "policy"):
            policy, history = train(cfg, run_dir, hyper, logger)
            out["policy"], out["history"] = policy, history
        if stage == "online":
            out["online"] = online(cfg, run_dir, logger, write_stage)
            h = out["online"]["history"][-1]
            shown = [f"{h[f'episode_{e + 1}']:.3f}" for e in range(cfg.env.episodes + cfg.eval.extra_episodes)]
            print(f"online BOReL after {h['frames']} frames: " + " / ".join(shown), flush=True)
        if stage in ("eval", "all"):
            out["final"] = final_evaluation(cfg, run_dir, policy, logger, history)
            final = out["final"]
            refs = final["references"].get("bayes_optimal")
            print("BOReL per-episode returns: " + " / ".join(f"{r:.3f}" for r in final["returns"])
                  + ("   (Bayes-optimal " + " / ".join(f"{r:.3f}" for r in refs) + ")" if refs else ""),
                  flush=True)
    finally:
        finish_logger(logger)
    return out


@hydra.main(config_path=".", config_name="config", version_base=None)
@recipe_main
def main(cfg) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
