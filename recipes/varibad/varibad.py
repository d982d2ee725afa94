"""variBAD (and RL², oracle, belief-oracle) with PPO on the gridworld, against exact Bayes-optimal values.

    brl run varibad [agent=varibad|rl2|oracle|belief_oracle] [env=gridworld|gridworld3] [seed=S]
                    [collector.total_frames=N] [time_limit_minutes=M] [resume=PATH]
                    [logger.backend=wandb|csv|tensorboard|none]
    python recipes/varibad/varibad.py -m seed=0,1,2 env=gridworld3     # Hydra multirun

Each iteration takes one batch from a TorchRL ``Collector`` of ``frames_per_batch = env.num_envs × T``
frames: one whole trial (k episodes of H steps, T = kH) in each sub-env (the collector resets the env
at each batch, so every trial draws its task at the start of its batch), runs PPO (TorchRL's
``ClipPPOLoss`` with GAE) on minibatches drawn from a ``ReplayBuffer`` with a
``SamplerWithoutReplacement`` (``loss.ppo_epochs`` × ``loss.minibatches``), then ``vae.updates`` ELBO
steps on trials sampled from a replay buffer of whole trials. Evaluation logs the undiscounted return
of each episode 1..k (and ``eval.extra_episodes`` beyond k) next to the exact Bayes-optimal and oracle
values computed from the env definition; results go to the run's own directory
``output_dir/<exp_name>/`` (eval.csv, curves.png, belief.png, checkpoint.pt, ``.hydra/``, the logger's
files) and to the logger. ``resume=PATH`` continues a run from its checkpoint (verified: format, version,
sha256) with the checkpoint's whole config; only the options named on the command line change, and only
the ``RESUMABLE`` ones (``collector.total_frames``, ``time_limit_minutes``, ``logger``, ``output_dir``, ...).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType
from torchrl.modules import set_recurrent_mode
from tqdm import tqdm

from brl_torchrl.loggers import check_logger_config, finish_logger, log_image, log_metrics, make_logger
from brl_torchrl.modules import NoisyFirstEpisodes
from brl_torchrl.results import make_run_dir, register_resolvers, save_figure_atomic, write_csv_atomic
from brl_torchrl.scaling import make_meta_collector, sync_weights

# Absolute imports: the recipe runs the same through `brl run varibad` and as a script.
from brl_recipes.varibad.references import reference_values
from brl_recipes.varibad.tasks import TERMINATING
from brl_recipes.schema import command_line_overrides, override_key, recipe_main, refuse_other_agents_options
from brl_recipes.varibad.utils import (
    Agent,
    check_config,
    env_info,
    env_rng_state,
    eval_exploration,
    forget_unread_network_options,
    make_agent,
    make_env,
    make_prior,
    make_vae_buffer,
    mean_trial_return,
    per_episode_returns,
    rollout_trial,
    load_checkpoint,
    sample_env_tasks,
    save_checkpoint,
    set_env_rng_state,
    set_torch_rng_state,
    torch_rng_state,
    trials_of,
)
from brl_recipes.varibad.visualise import belief_figure, curves_figure, task_figure

register_resolvers()  # ${generate_exp_name:...} in config.yaml's hydra.run.dir

# Options a resumed run may change on its command line; everything else comes from the checkpoint.
RESUMABLE = ("collector", "time_limit_minutes", "progress", "plot", "resume", "logger", "output_dir")
# Seeds of the evaluation envs, offset from the training env's ``seed`` (distinct streams of tasks).
EVAL_SEED_OFFSET, FINAL_EVAL_SEED_OFFSET = 7919, 15485863
WORKER_SEED_OFFSET = 1_000_003  # collection workers: seed + offset × (worker + 1) + first iteration
# Options whose default is not what a checkpoint saved before the option existed was trained with: such a
# checkpoint resumes with this value (the behaviour it had), not the current default.
EARLIER_BEHAVIOUR = {"collector.noisy_first_episodes": 0.0}


# ---------------------------------------------------------------------------------------------- what a run holds
@dataclass
class Setup:
    """What a run builds from its config; fixed for the whole run."""

    cfg: DictConfig  # the effective config (the checkpoint's on resume, see ``start``)
    device: torch.device
    prior: object
    agent: Agent
    env: TransformedEnv  # training: one trial of k episodes per sub-env and iteration (via the collector)
    eval_env: TransformedEnv  # periodic evaluation: k + eval.extra_episodes episodes
    buffer: ReplayBuffer | None  # whole trials for the ELBO (variBAD only)
    ppo_buffer: ReplayBuffer  # the current batch, drawn in minibatches without replacement
    refs: dict  # exact per-episode reference values
    name: str
    out_dir: Path | None = None  # the run directory (``make_run_dir``), set by ``run``

    @property
    def ckpt_path(self) -> Path:
        return self.out_dir / "checkpoint.pt"

    @property
    def trial_steps(self) -> int:
        return self.cfg.env.horizon * self.cfg.env.episodes

    @property
    def frames_per_batch(self) -> int:
        return self.cfg.env.num_envs * self.trial_steps

    @property
    def eval_episodes(self) -> int:
        return self.cfg.env.episodes + self.cfg.eval.extra_episodes

    @property
    def iterations(self) -> int:
        return max(1, math.ceil(float(self.cfg.collector.total_frames) / self.frames_per_batch))


@dataclass
class Progress:
    """What a run has done so far: saved in every checkpoint, restored on resume."""

    iteration: int = 0
    frames: int = 0
    wall: float = 0.0  # seconds in the training loop
    history: list = field(default_factory=list)  # one row per evaluation


def build(cfg) -> Setup:
    """Seed torch, then build the agent, the envs, the buffer and the references."""
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    device = torch.device(cfg.device)
    prior = make_prior(cfg)
    agent = make_agent(cfg, prior, device, env_info(cfg))
    eval_episodes = cfg.env.episodes + cfg.eval.extra_episodes
    env = make_env(cfg, cfg.env.num_envs, cfg.env.episodes, cfg.seed, device, agent)
    eval_env = make_env(cfg, cfg.eval.trials, eval_episodes, cfg.seed + EVAL_SEED_OFFSET, device, agent,
                        split="test")
    buffer = make_vae_buffer(cfg, device) if agent.vae_loss is not None else None
    ppo_buffer = make_ppo_buffer(cfg, env.batch_size[0] * cfg.env.horizon * cfg.env.episodes, agent.recurrent,
                                 device)
    # exact per-episode references exist for the gridworld (its goal prior); none for the continuous tasks
    refs = reference_values(prior, cfg.env.horizon, cfg.env.episodes, eval_episodes) if prior is not None else {}
    name = f"{cfg.agent}-{cfg.env.label}-seed{cfg.seed}"
    return Setup(cfg, device, prior, agent, env, eval_env, buffer, ppo_buffer, refs, name)


def make_ppo_buffer(cfg, frames_per_batch: int, recurrent: bool, device) -> ReplayBuffer:
    """The PPO minibatch buffer, as in TorchRL's sota PPO scripts: one collected batch at a time, drawn
    without replacement; RL² draws whole trials (items ``[T]``) to keep the recurrence, the others frames."""
    items = cfg.env.num_envs if recurrent else frames_per_batch
    return ReplayBuffer(storage=LazyTensorStorage(items, device=device), sampler=SamplerWithoutReplacement(),
                        batch_size=max(1, items // cfg.loss.minibatches))


def make_collector(setup: Setup, iterations: int) -> Collector:
    """A ``Collector`` of ``iterations`` batches of one whole trial per sub-env (``reset_at_each_iter``:
    each batch's trials draw their tasks at the batch start, from the env's RNG as it stands then).

    Building it resets the env and may run the policy once; the env's and torch's RNG states are put back
    afterwards, so the collector's construction draws nothing and a resumed run (which builds a new
    collector after restoring the checkpoint's RNG states) collects the same trials as a straight run."""
    env_rng, torch_rng = env_rng_state(setup.env), torch_rng_state()
    col = setup.cfg.collector
    total = iterations * setup.frames_per_batch
    if col.backend == "local":
        collector = Collector(setup.env, collection_policy(setup), frames_per_batch=setup.frames_per_batch,
                              total_frames=total, reset_at_each_iter=True,
                              exploration_type=ExplorationType.RANDOM, auto_register_policy_transforms=False,
                              device=setup.device, trust_policy=True)
    else:
        collector = make_worker_collector(setup, iterations)
    set_env_rng_state(setup.env, env_rng)
    set_torch_rng_state(torch_rng)
    return collector


def collection_policy(setup: Setup, policy=None):
    """The policy that collects training trials: ``policy`` (default: the agent's), followed by
    ``NoisyFirstEpisodes`` when ``collector.noisy_first_episodes`` > 0 (PPO then keeps only the samples it
    marks on-policy). In worker processes each worker's batch gets its own share of noisy sub-envs."""
    policy = setup.agent.policy if policy is None else policy
    col = setup.cfg.collector
    if not col.get("noisy_first_episodes", 0.0):
        return policy
    noise = NoisyFirstEpisodes(setup.env.action_spec[0], fraction=col.noisy_first_episodes,
                               epsilon=col.noisy_epsilon)
    return TensorDictSequential(policy, noise)


def make_worker_collector(setup: Setup, iterations: int):
    """Collection over ``collector.workers`` worker processes (``collector.backend``: TorchRL's
    ``MultiSyncCollector``, or its torch.distributed ``DistributedCollector`` with ``collector.launcher``).
    Each worker steps ``env.num_envs / workers`` sub-envs with a seed of its own, offset by the iteration
    the collector starts at (so that a resumed run draws new tasks; worker-based collection is not
    bit-reproducible across a resume, the single-process one is). The policy's weights -- variBAD's
    encoder included, its belief computed policy-side -- go to the workers after every update
    (``sync_weights``)."""
    cfg = setup.cfg
    col = cfg.collector
    start = setup.iterations - iterations  # the first iteration this collector serves
    seeds = [cfg.seed + WORKER_SEED_OFFSET * (w + 1) + start for w in range(col.workers)]
    fns, policy = setup.agent.worker_envs(cfg, seeds)
    return make_meta_collector(fns, collection_policy(setup, policy), frames_per_batch=setup.frames_per_batch,
                               total_frames=iterations * setup.frames_per_batch, workers=col.workers,
                               backend=col.backend, launcher=col.launcher, reset_at_each_iter=True,
                               exploration_type=ExplorationType.RANDOM, trust_policy=True)


# ---------------------------------------------------------------------------------------------- resume
def _resumable(key: str) -> bool:
    return any(key == r or key.startswith(r + ".") for r in RESUMABLE)


def _plain(value):
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value


def resumed_config(cfg, saved: dict, overrides: list[str]) -> tuple[DictConfig, list[str]]:
    """The checkpoint's whole config ``saved`` (options added to the recipe since then take the current
    defaults, or, in ``EARLIER_BEHAVIOUR``, the value that keeps the run as it was trained), with
    ``resume`` and the command line's ``overrides`` of ``RESUMABLE`` options from ``cfg``; restating
    another option's value is allowed, changing it is a ``ValueError``. Returns the config and the
    applied overrides."""
    saved = OmegaConf.create(saved)
    for key, value in EARLIER_BEHAVIOUR.items():
        if OmegaConf.select(saved, key, default="<missing>") == "<missing>":
            OmegaConf.update(saved, key, value, force_add=True)
    out = OmegaConf.merge(cfg, saved)
    out.resume = cfg.resume
    applied, refused = [], []
    for override in overrides:
        key = override_key(override)
        if key == "resume" or key.startswith("hydra.") or key == "hydra":
            continue
        ours, theirs = OmegaConf.select(cfg, key, default=None), OmegaConf.select(out, key, default=None)
        if _resumable(key):
            OmegaConf.update(out, key, ours, merge=False, force_add=True)
            applied.append(override)
        elif _plain(ours) != _plain(theirs):
            refused.append(f"{key} (checkpoint: {_plain(theirs)!r}, command line: {_plain(ours)!r})")
    if refused:
        raise ValueError(f"resume={cfg.resume}: the checkpoint fixes {', '.join(refused)}; a resumed run "
                         f"may change only {', '.join(RESUMABLE)}")
    return out, applied


#: the option groups only some agents read (a command-line value for another agent changes nothing)
AGENT_GROUPS = {"vae": ("varibad",), "rl2": ("rl2",)}


def start(cfg, overrides=None) -> tuple[Setup, Progress]:
    """Check ``cfg`` and build the run: fresh, or, with ``resume=PATH``, restored from that checkpoint
    exactly where it stopped, with the checkpoint's whole config except the command line's overrides
    (``overrides``, see ``command_line_overrides``) of ``RESUMABLE`` options (see ``resumed_config``)."""
    check_config(cfg)
    check_logger_config(cfg.logger)
    if cfg.resume is None:
        refuse_other_agents_options(str(cfg.agent), command_line_overrides(overrides), AGENT_GROUPS)
        return build(cfg), Progress()
    ckpt = load_checkpoint(str(cfg.resume))
    state_keys = ("config", "agent", "iteration", "frames", "wall", "history")
    if not all(key in ckpt for key in state_keys) or not isinstance(ckpt["config"], dict) \
            or "agent" not in ckpt["config"] or "vae" not in ckpt["config"]:
        raise ValueError(f"checkpoint {cfg.resume}: not a checkpoint of brl run varibad / rl2 (it has no "
                         f"{' / '.join(k for k in state_keys if k not in ckpt) or 'agent or VAE config'}); "
                         f"resume a run with its own recipe")
    if ckpt["config"]["agent"] != cfg.agent:
        theirs = ckpt["config"]["agent"]
        how = "brl run rl2" if theirs == "rl2" else f"brl run varibad agent={theirs}"
        raise ValueError(f"resume={cfg.resume}: the checkpoint is a run of agent={theirs!r}, this command runs "
                         f"agent={cfg.agent!r}; resume it with {how} resume=...")
    try:
        saved, applied = resumed_config(cfg, ckpt["config"], command_line_overrides(overrides))
    except KeyError as err:  # pragma: no cover - a verified checkpoint of another layout
        raise ValueError(f"checkpoint {cfg.resume}: no {err} entry") from None
    print(f"resume from {cfg.resume} (iteration {ckpt['iteration']}, {ckpt['frames']} frames): the checkpoint's "
          f"config, " + (f"overrides: {' '.join(applied)}" if applied else "no overrides"), flush=True)
    forget_unread_network_options(saved)  # a checkpoint of before they were refused
    check_config(saved)
    check_logger_config(saved.logger)
    setup = build(saved)
    setup.agent.load_state_dict(ckpt["agent"])
    if setup.buffer is not None:
        setup.buffer.load_state_dict(ckpt["buffer"])
    set_env_rng_state(setup.env, ckpt["env_rng"])
    set_env_rng_state(setup.eval_env, ckpt["eval_env_rng"])
    set_torch_rng_state(ckpt["torch_rng"])
    return setup, Progress(ckpt["iteration"], ckpt["frames"], ckpt["wall"], ckpt["history"])


def checkpoint(setup: Setup, progress: Progress) -> None:
    """Save everything ``start`` restores."""
    save_checkpoint(setup.ckpt_path, {
        "config": OmegaConf.to_container(setup.cfg, resolve=True), "iteration": progress.iteration,
        "frames": progress.frames, "wall": progress.wall, "history": progress.history,
        "agent": setup.agent.state_dict(),
        "buffer": setup.buffer.state_dict() if setup.buffer is not None else None,
        "env_rng": env_rng_state(setup.env), "eval_env_rng": env_rng_state(setup.eval_env),
        "torch_rng": torch_rng_state(),
    })


# ---------------------------------------------------------------------------------------------- training
class NonFiniteLoss(RuntimeError):
    pass


def _check_finite(losses: dict, where: str, iteration: int) -> None:
    for name, value in losses.items():
        if not torch.isfinite(value).all():
            raise NonFiniteLoss(f"{where} loss term {name!r} is {float(value.detach())} at iteration {iteration}; "
                                f"stopping (the last good checkpoint is kept)")


def ppo_update(agent, batch, cfg, iteration: int, buffer: ReplayBuffer | None = None) -> dict:
    """``loss.ppo_epochs`` passes of clipped-PPO steps over the batch ``[N, T]``, on minibatches drawn
    without replacement from ``buffer`` (``make_ppo_buffer``; built here if not given)."""
    with torch.no_grad(), set_recurrent_mode(agent.recurrent):
        agent.advantage(batch)
    data = batch.exclude("next", "collector")
    if not agent.recurrent:  # frames are independent samples; RL² keeps whole trials for BPTT
        data = data.reshape(-1)
        if "policy_sample" in data.keys():  # NoisyFirstEpisodes: its noisy episodes are not PPO's samples
            data = data[data["policy_sample"]]
    if buffer is None:
        buffer = make_ppo_buffer(cfg, batch.numel(), agent.recurrent, data.device)
    buffer.empty()
    buffer.extend(data)
    per_epoch = math.ceil(len(buffer) / buffer.batch_size)
    params = list(agent.ppo.parameters())
    sums = {}
    n = 0
    for _ in range(cfg.loss.ppo_epochs):
        for _ in range(per_epoch):
            with set_recurrent_mode(agent.recurrent):
                loss = agent.ppo(buffer.sample())
            terms = {k: loss[k] for k in ("loss_objective", "loss_critic", "loss_entropy")}
            _check_finite(terms, "PPO", iteration)
            total = sum(terms.values())
            agent.ppo_optim.zero_grad(set_to_none=True)
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.optim.max_grad_norm)
            agent.ppo_optim.step()
            logged = dict(terms)
            if "value_clip_fraction" in loss.keys():  # with loss.clip_value
                logged["value_clip_fraction"] = loss["value_clip_fraction"]
            for k, v in logged.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            n += 1
    return {f"train/{k}": v / n for k, v in sums.items()}


def vae_update(agent, buffer, cfg, iteration: int) -> dict:
    """``vae.updates`` ELBO steps on trials sampled from the buffer."""
    if agent.vae_loss is None or len(buffer) < cfg.vae.batch_trials:
        return {}
    sums = {}
    for _ in range(cfg.vae.updates):
        loss = agent.vae_loss(buffer.sample())
        terms = {k: v for k, v in loss.items() if k.startswith("loss_")}
        _check_finite(terms, "VAE", iteration)
        agent.vae_optim.zero_grad(set_to_none=True)
        sum(terms.values()).backward()
        if cfg.vae.max_grad_norm is not None:  # the encoder and the decoders clipped apart, as the reference
            encoder = list(agent.vae_loss.encoder.parameters())
            ids = {id(p) for p in encoder}
            decoders = [p for p in agent.vae_loss.parameters() if id(p) not in ids]
            for params in (encoder, decoders):
                torch.nn.utils.clip_grad_norm_(params, cfg.vae.max_grad_norm)
        agent.vae_optim.step()
        for k, v in loss.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
    return {f"vae/{k}": v / cfg.vae.updates for k, v in sums.items()}


def run_fraction(cfg, progress: Progress, iterations: int) -> float:
    """The fraction of the run done before this update, in [0, 1]: the larger of ``iteration / iterations``
    and ``wall / time limit`` (from the checkpointed progress, so a resumed run continues a schedule)."""
    done = progress.iteration / max(iterations, 1)
    if cfg.time_limit_minutes is not None:
        done = max(done, progress.wall / (60.0 * float(cfg.time_limit_minutes)))
    return min(max(done, 0.0), 1.0)


def set_annealed_lr(optim, cfg, progress: Progress, iterations: int) -> float:
    """``optim.lr · (1 − f)`` into every parameter group of ``optim``, ``f`` the :func:`run_fraction`."""
    lr = float(cfg.optim.lr) * (1.0 - run_fraction(cfg, progress, iterations))
    for group in optim.param_groups:
        group["lr"] = lr
    return lr


def set_entropy_schedule(ppo, cfg, progress: Progress, iterations: int) -> list[float]:
    """``c₀ + f · (c₁ − c₀)`` as the per-episode entropy coefficients of ``ppo``, ``c₀`` / ``c₁`` the
    config's ``loss.entropy_coef_episodes`` / ``_end`` and ``f`` the :func:`run_fraction`."""
    f = run_fraction(cfg, progress, iterations)
    coeffs = [c0 + f * (c1 - c0) for c0, c1 in zip(cfg.loss.entropy_coef_episodes,
                                                    cfg.loss.entropy_coef_episodes_end, strict=True)]
    ppo.set_entropy_coeffs(coeffs)
    return coeffs


def train_iteration(setup: Setup, progress: Progress, batches, collector=None) -> tuple[dict, float]:
    """Take the collector's next batch (one trial in every sub-env), then PPO and ELBO updates (and, for
    worker-based collection, the new weights sent to the workers); returns the mean losses and the mean
    trial return."""
    cfg, agent = setup.cfg, setup.agent
    t0 = time.perf_counter()
    batch = next(batches)
    if cfg.collector.backend != "local":
        agent.complete_beliefs(batch)
    if setup.buffer is not None:
        # the VAE learns from the raw rewards; where a robot can fall, from each row's first trial
        setup.buffer.extend(trials_of(batch, first_trial_only=cfg.env.name in TERMINATING))
    ppo_batch = agent.reward_scale(batch) if agent.reward_scale is not None else batch
    lr = set_annealed_lr(agent.ppo_optim, cfg, progress, setup.iterations) if cfg.optim.anneal_lr else None
    entropy = None
    if cfg.loss.get("entropy_coef_episodes_end") is not None:
        entropy = set_entropy_schedule(agent.ppo, cfg, progress, setup.iterations)
    losses = ppo_update(agent, ppo_batch, cfg, progress.iteration, setup.ppo_buffer)
    if lr is not None:
        losses["train/lr"] = lr
    if entropy is not None:
        losses.update({f"train/entropy_coef_episode_{e + 1}": c for e, c in enumerate(entropy)})
    agent.update_input_statistics(batch)  # after the update: a batch is collected and trained on alike
    losses.update(vae_update(agent, setup.buffer, cfg, progress.iteration))
    if collector is not None and cfg.collector.backend != "local":
        sync_weights(collector)
    progress.iteration += 1
    progress.frames += setup.frames_per_batch
    progress.wall += time.perf_counter() - t0
    return losses, mean_trial_return(batch)


def train(setup: Setup, progress: Progress, logger) -> dict:
    """Iterate until ``collector.total_frames`` (or ``time_limit_minutes``), logging, evaluating and
    checkpointing at their intervals; returns the last iteration's losses."""
    cfg = setup.cfg
    limit_s = None if cfg.time_limit_minutes is None else 60.0 * float(cfg.time_limit_minutes)
    losses = {}
    if progress.iteration >= setup.iterations:
        return losses
    collector = make_collector(setup, setup.iterations - progress.iteration)
    batches = iter(collector)
    try:
        with tqdm(total=setup.iterations, initial=progress.iteration, disable=not cfg.progress,
                  desc=setup.name) as bar:
            while progress.iteration < setup.iterations and (limit_s is None or progress.wall < limit_s):
                losses, train_return = _train_step(setup, progress, logger, batches, bar, collector)
    finally:
        batches.close()
        # the single-process collector runs the run's own env (kept for checkpoints); workers own theirs
        if setup.cfg.collector.backend == "local":
            collector.shutdown(close_env=False)
        else:
            collector.shutdown()
    return losses


def _train_step(setup: Setup, progress: Progress, logger, batches, bar, collector=None) -> tuple[dict, float]:
    """One iteration, then its logging, evaluation and checkpoint at their intervals."""
    cfg = setup.cfg
    losses, train_return = train_iteration(setup, progress, batches, collector)
    it = progress.iteration
    if it % 10 == 0 or it == setup.iterations:
        log_metrics(logger, {**losses, "train/trial_return": train_return,
                             "train/fps": progress.frames / max(progress.wall, 1e-9)}, progress.frames)
    if it % cfg.eval.interval == 0:
        returns = record_evaluation(setup, progress, logger, setup.eval_env)
        bar.set_postfix(ep=" ".join(f"{float(r):.2f}" for r in returns[: cfg.env.episodes]))
    if it % cfg.checkpoint.interval == 0:
        checkpoint(setup, progress)
    bar.update(1)
    return losses, train_return

# ---------------------------------------------------------------------------------------------- evaluation
def evaluate(agent, eval_env, cfg, goals: torch.Tensor | None = None) -> torch.Tensor:
    """Mean undiscounted return of each episode ``1 … k + extra`` over the eval env's sub-envs: fresh
    tasks from the prior, or the given ``goals`` (one per sub-env)."""
    episodes = cfg.env.episodes + cfg.eval.extra_episodes
    td = rollout_trial(eval_env, agent.policy, episodes * cfg.env.horizon, eval_exploration(cfg), goals)
    return per_episode_returns(td, episodes).mean(0).cpu()


def record_evaluation(setup: Setup, progress: Progress, logger, env: TransformedEnv,
                      goals: torch.Tensor | None = None) -> torch.Tensor:
    """Evaluate on ``env`` (see ``evaluate``), append the row to the history and log it."""
    returns = evaluate(setup.agent, env, setup.cfg, goals)
    row = {"iteration": progress.iteration, "frames": progress.frames, "wall_s": round(progress.wall, 2),
           "trials": env.batch_size[0]}
    row.update({f"episode_{e + 1}": round(float(r), 4) for e, r in enumerate(returns)})
    progress.history.append(row)
    log_metrics(logger, {f"eval/episode_{e + 1}": r for e, r in enumerate(returns)}, progress.frames)
    return returns


def final_evaluation(setup: Setup, progress: Progress, logger) -> dict:
    """The reported figures. Gridworld: every goal equally often (about ``eval.final_trials`` trials; with
    the deterministic policy and dynamics one trial per goal would already be exact). Continuous tasks:
    ``eval.final_trials`` tasks drawn from the task distribution (the test goals where the env has a
    train / test split) by a generator of their own seed. Returns its row."""
    cfg = setup.cfg
    seed = cfg.seed + FINAL_EVAL_SEED_OFFSET
    if setup.prior is not None:
        goal_cells = setup.prior.goal_cells
        tasks = goal_cells.repeat(max(1, round(cfg.eval.final_trials / len(goal_cells)))).to(setup.device)
    else:
        tasks = sample_env_tasks(make_env(cfg, 1, 1, seed, setup.device, split="test"), cfg.eval.final_trials)
    env = make_env(cfg, len(tasks), setup.eval_episodes, seed, setup.device, setup.agent, split="test")
    record_evaluation(setup, progress, logger, env, tasks)
    return progress.history[-1]


# ---------------------------------------------------------------------------------------------- outputs
def summary(setup: Setup, progress: Progress, final: dict, fps: float) -> str:
    """The final evaluation per episode next to the exact references."""
    refs = setup.refs
    lines = [f"{setup.name}: {progress.frames:.3g} frames in {progress.wall:.0f} s "
             f"({fps:.0f} frames/s, whole loop)"]
    for e in range(setup.eval_episodes):
        tag = "" if e < setup.cfg.env.episodes else "  (beyond k)"
        line = f"  episode {e + 1}: {final[f'episode_{e + 1}']:9.3f}"
        if refs:
            line += (f"   Bayes-optimal {refs['bayes_optimal'][e]:7.3f}   oracle {refs['oracle'][e]:7.3f}   "
                     f"posterior sampling {refs['posterior_sampling'][e]:7.3f}")
        lines.append(line + tag)
    return "\n".join(lines)


def write_outputs(setup: Setup, progress: Progress, logger) -> None:
    """``eval.csv`` and, with ``plot``, ``curves.png`` (and variBAD's ``belief.png``) in ``out_dir``."""
    cfg, history, out_dir = setup.cfg, progress.history, setup.out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    header = list(dict.fromkeys(k for row in history for k in row))
    write_csv_atomic(out_dir / "eval.csv", header, [[row.get(h, "") for h in header] for row in history])
    if cfg.plot:
        curves = curves_figure(history, setup.refs, cfg.env.episodes, title=setup.name)
        save_figure_atomic(curves, out_dir / "curves.png", dpi=110, bbox_inches="tight")
        log_image(logger, "eval/curves", out_dir / "curves.png", progress.frames)
        grid_belief = setup.agent.kind == "varibad" and setup.prior is not None
        if grid_belief and setup.agent.vae_loss.reward_decoder is None:
            print("belief.png not drawn: it shows the reward decoder's goal probabilities, and this run has no "
                  "reward decoder (vae.decode_reward=false)")
        elif grid_belief:
            fig = belief_figure(setup.agent, cfg, seed=cfg.seed)
            save_figure_atomic(fig, out_dir / "belief.png", dpi=110)
            log_image(logger, "eval/belief", out_dir / "belief.png", progress.frames)
        if setup.prior is None:  # trajectories over the goals / velocity against its target
            fig = task_figure(setup.agent, cfg, seed=cfg.seed + FINAL_EVAL_SEED_OFFSET, title=setup.name)
            save_figure_atomic(fig, out_dir / "behaviour.png", dpi=110, bbox_inches="tight")
            log_image(logger, "eval/behaviour", out_dir / "behaviour.png", progress.frames)


# ---------------------------------------------------------------------------------------------- the recipe
def run(cfg, overrides=None, recipe: str = "varibad"):
    """Train and evaluate; ``overrides``: the command line's (for the run's ``.hydra/overrides.yaml`` and,
    with ``resume=PATH``, the options that differ from the checkpoint's; see ``start``)."""
    setup, progress = start(cfg, overrides)
    cfg = setup.cfg  # on resume: the checkpoint's options
    setup.out_dir = make_run_dir(cfg, recipe, overrides)
    logger = make_logger(cfg.logger, setup.out_dir, OmegaConf.to_container(cfg, resolve=True))
    # the exact references, as flat lines over the training axis (first and last frame)
    refs = {f"reference/{name}/episode_{e + 1}": v for name, vals in setup.refs.items()
            for e, v in enumerate(vals)}
    log_metrics(logger, refs, max(progress.frames, 1))
    try:
        losses = train(setup, progress, logger)
    except NonFiniteLoss as err:
        finish_logger(logger)
        where = setup.ckpt_path if setup.ckpt_path.exists() else "none yet"
        raise RuntimeError(f"{setup.name}: {err}; checkpoint: {where}") from None
    checkpoint(setup, progress)
    final = final_evaluation(setup, progress, logger)
    fps = progress.frames / max(progress.wall, 1e-9)
    print(summary(setup, progress, final, fps))
    write_outputs(setup, progress, logger)
    log_metrics(logger, {"final/fps": fps, **{f"final/episode_{e + 1}": final[f"episode_{e + 1}"]
                                              for e in range(setup.eval_episodes)}}, progress.frames)
    log_metrics(logger, refs, progress.frames)
    finish_logger(logger)
    return {"history": progress.history, "fps": fps, "frames": progress.frames, "wall": progress.wall,
            "losses": losses, "references": setup.refs, "out_dir": setup.out_dir}


@hydra.main(config_path=".", config_name="config", version_base=None)
@recipe_main
def main(cfg) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
