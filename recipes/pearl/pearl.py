"""PEARL (Rakelly et al. 2019): off-policy meta-RL with a probabilistic context encoder and posterior sampling.

    brl run pearl [env=point_robot|point_robot_varibad|cheetah_vel|gridworld] [algo.total_frames=N]
                  [time_limit_minutes=M] [seed=S] [key=value ...]
    python recipes/pearl/pearl.py [-m] [key=value ...]

A fixed list of training tasks, each with its own replay buffer (every transition collected on it) and
context buffer (its latest collection only). Each iteration collects data on ``algo.tasks_per_iteration``
training tasks -- ``algo.prior_steps`` steps with ``z`` from the prior (into both buffers),
``algo.posterior_steps`` with ``z`` from the posterior of a context drawn from the task's context buffer
(into both), ``algo.extra_rl_steps`` likewise but into the RL buffer only -- then takes
``algo.updates_per_iteration`` gradient steps of :class:`~brl_torchrl.losses.PEARLLoss` (TorchRL's SAC, or
discrete SAC on the gridworld, on ``(s, z)``) on meta-batches of ``algo.meta_batch`` tasks.

Evaluation on the test tasks, deterministic actions, ``z`` from :class:`~brl_torchrl.beliefs.PEARLPosterior`:
the per-episode protocol of the variBAD comparisons (``z`` from the prior in episode 1, a fresh posterior
sample at the start of every later episode, over the env's ``k`` episodes) and PEARL's own protocol
(``eval.pearl_episodes`` trajectories, the first ``eval.prior_episodes`` with the trial's prior sample, then
posterior samples). Writes ``eval.csv`` (both protocols against frames), ``curves.png`` and ``weights.pt``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import hydra
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tensordict.nn.distributions import NormalParamExtractor
from torchrl.data import Bounded
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import DiscreteSACLoss, SACLoss, SoftUpdate
from tqdm import tqdm

from brl_envs import PointRobotEnv
from brl_torchrl.beliefs import PEARLPosterior
from brl_torchrl.data import MultiTaskReplayBuffer
from brl_torchrl.losses import PEARLLoss
from brl_torchrl.loggers import check_logger_config, finish_logger, log_image, log_metrics, make_logger
from brl_torchrl.modules import ContextEncoder, DirectTensorDictModule, mlp, sample_latent
from brl_torchrl.results import make_run_dir, register_resolvers, save_figure_atomic, write_csv_atomic

from brl_recipes.schema import ConfigError, RunConfig, check_output_dir, config_dict, recipe_main, setting, \
    validate
from brl_recipes.varibad.references import reference_values
from brl_recipes.varibad.tasks import ENVS, TERMINATING, EnvInfo, check_env_config, env_info, make_base_env, \
    make_prior, set_env_tasks
from brl_recipes.varibad.utils import Concat, per_episode_returns, rollout_trial, save_checkpoint
from brl_recipes.varibad.visualise import curves_figure

register_resolvers()

CRITIC_REWARDS = ("reward", "dense_reward")
TASK_SEED_OFFSET = 7919  # the task lists' generator: seed + offset (apart from the envs' seeds)


# ---------------------------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    name: str = setting("point_robot", choices=ENVS)
    label: str = setting("point_robot")
    size: int | None = setting(None, ge=2, le=64)  # gridworld only
    variant: str | None = setting("pearl", choices=("varibad", "borel", "pearl"))  # point robot only
    reward: str = setting("sparse", choices=("sparse", "dense"))  # point robot only
    task: dict = setting({})
    xml_file: str | None = setting(None)
    threads: int | None = setting(None, ge=1)
    horizon: int = setting(20, ge=1)
    episodes: int = setting(3, ge=1)  # k of the per-episode evaluation (the env's trial)
    train_tasks: int | None = setting(100, ge=1)  # tasks drawn for training (null: the env's own list)
    test_tasks: int | None = setting(30, ge=1)


@dataclass
class NetworkConfig:
    layers: list[int] = setting([300, 300, 300], ge=1)  # actor and critics
    encoder_layers: list[int] = setting([200, 200, 200], ge=1)
    latent_dim: int = setting(5, ge=1)
    next_observation: bool = setting(False)  # s' in the context
    prior_in_posterior: bool = setting(True)  # q(z|c) = prior x factors (false: the factors alone)


@dataclass
class AlgoConfig:
    total_frames: int = setting(1_000_000, ge=1)
    meta_batch: int = setting(16, ge=1)
    initial_steps: int = setting(2000, ge=1)  # per training task, z from the prior, before any update
    tasks_per_iteration: int = setting(5, ge=1)
    prior_steps: int = setting(400, ge=1)  # the context buffer is cleared each iteration: refilled from the prior
    posterior_steps: int = setting(0, ge=0)
    extra_rl_steps: int = setting(600, ge=0)
    updates_per_iteration: int = setting(2000, ge=0)
    batch_size: int = setting(256, ge=1)  # RL transitions per task
    context_batch: int = setting(100, ge=1)  # context transitions per task
    buffer_size: int = setting(1_000_000, ge=1)  # transitions per task
    gamma: float = setting(0.99, ge=0.0, le=1.0)
    target_tau: float = setting(0.005, gt=0.0, le=1.0)
    lr: float = setting(3e-4, gt=0.0, le=1.0)
    context_lr: float = setting(3e-4, gt=0.0, le=1.0)
    reward_scale: float = setting(5.0, gt=0.0)
    alpha: float = setting(1.0, gt=0.0)  # SAC's entropy weight (its initial value when learnt)
    target_entropy: float | None = setting(None)  # null: alpha fixed (the reference); a number: alpha learnt
    kl_weight: float = setting(0.1, ge=0.0)
    critic_reward: str = setting("reward", choices=CRITIC_REWARDS)


@dataclass
class EvalConfig:
    interval: int = setting(5, ge=1)  # iterations between evaluations
    trials: int = setting(1, ge=1)  # trials per test task
    prior_episodes: int = setting(2, ge=1)  # PEARL's protocol: trajectories with the prior sample
    pearl_episodes: int = setting(3, ge=1)  # PEARL's protocol: trajectories per test task


@dataclass
class PearlConfig(RunConfig):
    """``brl run pearl``: the PEARL recipe's config."""

    threads: int = setting(1, ge=1, le=1024)
    env: EnvConfig = setting(EnvConfig)
    network: NetworkConfig = setting(NetworkConfig)
    algo: AlgoConfig = setting(AlgoConfig)
    eval: EvalConfig = setting(EvalConfig)
    time_limit_minutes: float | None = setting(None, gt=0.0)
    progress: bool = setting(True)
    plot: bool = setting(True)
    output_dir: str = setting("runs/pearl", check=check_output_dir)


def check_config(cfg) -> dict:
    """The config against :class:`PearlConfig`, then what ties fields together (``ConfigError`` naming the
    field), before anything is built or written."""
    out = validate(config_dict(cfg), PearlConfig)
    e, a, ev = out["env"], out["algo"], out["eval"]
    check_env_config(e, "pearl", {})
    if e["name"] in TERMINATING:
        raise ConfigError(f"env.name={e['name']!r}: its episodes end early when the robot falls, and PEARL's "
                          f"collection plays fixed-length trajectories of env.horizon steps; use one of "
                          f"{', '.join(n for n in ENVS if n not in TERMINATING)}")
    if e["name"] in ("gridworld",) or (e["name"] == "point_robot" and e["variant"] == "pearl"):
        # the env's own task list (every goal cell; PEARL's 80 / 20 goals)
        for field in ("train_tasks", "test_tasks"):
            if e[field] is not None:
                which = " (variant pearl)" if e["name"] == "point_robot" else ""
                raise ConfigError(f"env.{field}={e[field]}: env.name={e['name']!r}{which} has its own task list, "
                                  f"which this option would not change; leave it at null")
    elif e["train_tasks"] is None or e["test_tasks"] is None:
        raise ConfigError(f"env.train_tasks / env.test_tasks: env.name={e['name']!r} has no task list of its own; "
                          f"give the number of tasks to draw for training and testing")
    if ev["prior_episodes"] > ev["pearl_episodes"]:
        raise ConfigError(f"eval.prior_episodes={ev['prior_episodes']} must be <= eval.pearl_episodes="
                          f"{ev['pearl_episodes']}")
    if a["critic_reward"] == "dense_reward" and e["name"] != "point_robot":
        raise ConfigError(f"algo.critic_reward=dense_reward: only the point robot has a dense reward beside its "
                          f"sparse one, not env.name={e['name']!r}")
    return out


# ---------------------------------------------------------------------------------------------- tasks
def task_lists(cfg) -> tuple[torch.Tensor, torch.Tensor]:
    """The training and test tasks: the gridworld's goal cells (both), the PEARL point robot's 80 / 20 goals,
    or ``env.train_tasks`` / ``env.test_tasks`` tasks drawn from the family's distribution (seeded)."""
    e = cfg.env
    if e.name == "gridworld":
        cells = make_prior(cfg).goal_cells.clone()
        return cells, cells
    if e.name == "point_robot" and e.variant == "pearl":
        kw = dict(e.task or {})
        return (PointRobotEnv(1, variant="pearl", split="train", **kw).goal_list.clone(),
                PointRobotEnv(1, variant="pearl", split="test", **kw).goal_list.clone())
    base = make_base_env(cfg, 1, 1, cfg.seed + TASK_SEED_OFFSET, "cpu")
    try:
        draw = base.sample_goals if isinstance(base, PointRobotEnv) else base.sample_tasks
        return draw(e.train_tasks), draw(e.test_tasks)
    finally:
        base.close()


# ---------------------------------------------------------------------------------------------- agent
@dataclass
class Agent:
    encoder: ContextEncoder
    actor: ProbabilisticActor
    loss: PEARLLoss
    optim: torch.optim.Optimizer
    target: SoftUpdate
    info: EnvInfo


def make_agent(cfg, info: EnvInfo, device) -> Agent:
    """PEARL's networks (actor and twin critics on ``(s, z)``, the context encoder), loss and optimiser."""
    n, D, S, A = cfg.network, cfg.network.latent_dim, info.obs_dim, info.action_dim
    if not info.discrete and not isinstance(info.action_spec, Bounded):
        raise ConfigError(f"env.name={cfg.env.name!r}: PEARL's tanh-Gaussian actor needs a bounded action space")
    layers = list(n.layers)
    fixed = cfg.algo.target_entropy is None
    target_entropy = 0.0 if fixed else float(cfg.algo.target_entropy)
    encoder = ContextEncoder(S, A, D, list(n.encoder_layers), discrete_actions=info.discrete,
                             next_observation=n.next_observation, prior=n.prior_in_posterior)
    if info.discrete:
        actor = ProbabilisticActor(
            DirectTensorDictModule(_Cat(mlp(S + D, layers, A)), ["observation", "latent"], ["logits"]),
            in_keys=["logits"], out_keys=["action"], distribution_class=torch.distributions.Categorical)
        q = DirectTensorDictModule(_Cat(mlp(S + D, layers, A)), ["observation", "latent"], ["action_value"])
        sac = DiscreteSACLoss(actor, q, num_actions=A, action_space="categorical", fixed_alpha=fixed,
                              alpha_init=cfg.algo.alpha, loss_function="l2", target_entropy=target_entropy)
    else:
        space = info.action_spec.space
        actor = ProbabilisticActor(
            DirectTensorDictModule(_Cat(torch.nn.Sequential(mlp(S + D, layers, 2 * A), NormalParamExtractor())),
                             ["observation", "latent"], ["loc", "scale"]),
            in_keys=["loc", "scale"], out_keys=["action"], spec=info.action_spec, distribution_class=TanhNormal,
            distribution_kwargs={"low": space.low, "high": space.high})
        q = ValueOperator(_Cat(mlp(S + A + D, layers, 1)), in_keys=["observation", "action", "latent"])
        sac = SACLoss(actor, q, fixed_alpha=fixed, alpha_init=cfg.algo.alpha, loss_function="l2",
                      target_entropy=target_entropy)
    sac.make_value_estimator(gamma=cfg.algo.gamma)
    # TorchRL registers the target-entropy buffer on first access; touch it so that a fresh agent's state
    # dict has the keys of a trained one's (weights.pt loads with strict=True)
    _ = sac.target_entropy
    loss = PEARLLoss(encoder, sac, kl_weight=cfg.algo.kl_weight, reward_scale=cfg.algo.reward_scale,
                     rl_reward_key=cfg.algo.critic_reward, context_reward_key="reward").to(device)
    others = [p for name, p in loss.named_parameters() if not name.startswith("encoder.")]
    optim = torch.optim.Adam([{"params": others, "lr": cfg.algo.lr},
                              {"params": list(loss.encoder.parameters()), "lr": cfg.algo.context_lr}])
    return Agent(encoder, actor, loss, optim, SoftUpdate(sac, tau=cfg.algo.target_tau), info)


class _Cat(torch.nn.Module):
    """``net(cat(inputs))``: the state, the latent (and the action) into one MLP."""

    def __init__(self, net: torch.nn.Module):
        super().__init__()
        self.cat, self.net = Concat(), net

    def forward(self, *xs):
        return self.net(self.cat(*xs))


def update(agent: Agent, batch: TensorDict) -> dict:
    """One gradient step on PEARL's loss and the critics' Polyak update; the logged terms."""
    out = agent.loss(batch)
    total = out["loss_qvalue"] + out["loss_kl"] + out["loss_actor"] + out["loss_alpha"]
    agent.optim.zero_grad(set_to_none=True)
    total.backward()
    agent.optim.step()
    agent.target.step()
    return {k: float(v.detach()) for k, v in out.items()}


# ---------------------------------------------------------------------------------------------- data
STORED = ["observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
          ("next", "terminated"), ("next", "truncated")]


def _stored(rollout: TensorDict, critic_reward: str) -> TensorDict:
    td = rollout.select(*STORED, strict=False)
    nxt = rollout.get("next")
    if "final_observation" in nxt.keys():  # the state reached (a trial of one episode has no restart)
        td.set(("next", "observation"), nxt.get("final_observation"))
    if critic_reward != "reward":
        td.set(("next", critic_reward), nxt.get(critic_reward))
    return td


def _on_device(tasks: torch.Tensor, device) -> torch.Tensor:
    """Task vectors on the env's device; the gridworld's goal cells stay where they are (its env maps them)."""
    return tasks.to(device) if tasks.is_floating_point() else tasks


class Collector:
    """Trajectories of one episode each on given training tasks, with ``z`` given per sub-env: from the
    prior, or from the posterior of a context drawn from each task's context buffer."""

    def __init__(self, cfg, agent: Agent, tasks: torch.Tensor, device):
        self.cfg, self.agent, self.tasks = cfg, agent, tasks
        self.n = min(cfg.algo.tasks_per_iteration, len(tasks))
        self.env = TransformedEnv(make_base_env(cfg, self.n, 1, cfg.seed, device))
        self.H, self.device = cfg.env.horizon, device
        self.frames = 0

    def trajectories(self, task_ids: torch.Tensor, steps: int, z_of) -> list[TensorDict]:
        """``ceil(steps / H)`` trajectories on each of ``task_ids`` (at most ``n``), ``z = z_of(task_ids)``
        drawn anew for each; returns the rollouts ``[len(task_ids), H]`` to store."""
        out, k = [], len(task_ids)
        pad = self.n - k
        for _ in range(math.ceil(steps / self.H)):
            z = z_of(task_ids)
            if pad:  # idle sub-envs run on the first task, their data are dropped
                ids = torch.cat([task_ids, task_ids[:1].expand(pad)])
                z = torch.cat([z, z[:1].expand(pad, -1)])
            else:
                ids = task_ids
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                td = self.env.reset()
                set_env_tasks(self.env, _on_device(self.tasks[ids.cpu()], self.device))
                td.set("latent", z)  # not an env key: rollout carries it from step to step unchanged
                roll = self.env.rollout(self.H, self.agent.actor, auto_reset=False, tensordict=td,
                                        break_when_any_done=False)
            if not bool((roll["latent"] == z.unsqueeze(1)).all()):  # pragma: no cover - a TorchRL change
                raise RuntimeError("PEARL collection: the latent did not stay fixed along the trajectory")
            out.append(_stored(roll[:k], self.cfg.algo.critic_reward))
            self.frames += k * self.H
        return out

    def close(self):
        self.env.close()


def prior_z(agent: Agent, device):
    D = agent.encoder.latent_dim
    return lambda ids: torch.randn(len(ids), D, device=device)


def posterior_z(agent: Agent, context: MultiTaskReplayBuffer, batch: int):
    """``z ~ q(z | c)`` with ``c`` drawn from each task's context buffer (PEARL's collection)."""
    def draw(ids):
        with torch.no_grad():
            return sample_latent(*agent.loss.posterior(context.sample(ids, batch)))
    return draw


def sample_batch(cfg, rl: MultiTaskReplayBuffer, context: MultiTaskReplayBuffer, num_tasks: int,
                 gen: torch.Generator) -> TensorDict:
    a = cfg.algo
    tasks = torch.randperm(num_tasks, generator=gen)[:a.meta_batch]
    return TensorDict({"transitions": rl.sample(tasks, a.batch_size),
                       "context": context.sample(tasks, a.context_batch)}, [len(tasks)])


# ---------------------------------------------------------------------------------------------- evaluation
class Evaluator:
    """Both protocols on every test task (``eval.trials`` trials each), deterministic actions."""

    def __init__(self, cfg, agent: Agent, tasks: torch.Tensor, device):
        self.cfg, self.agent, self.device = cfg, agent, device
        self.tasks = _on_device(tasks.repeat_interleave(cfg.eval.trials, 0), device)
        n = len(self.tasks)
        self.protocols = {
            "per_episode": (cfg.env.episodes, 1),
            "pearl": (cfg.eval.pearl_episodes, cfg.eval.prior_episodes),
        }
        self.envs = {name: TransformedEnv(make_base_env(cfg, n, k, cfg.seed + 1000 + i, device, split="test"),
                                          PEARLPosterior(agent.encoder, prior_episodes=prior))
                     for i, (name, (k, prior)) in enumerate(self.protocols.items())}

    def __call__(self) -> dict[str, list[float]]:
        out = {}
        for name, env in self.envs.items():
            k = self.protocols[name][0]
            td = rollout_trial(env, self.agent.actor, k * self.cfg.env.horizon, ExplorationType.DETERMINISTIC,
                               goals=self.tasks)
            out[name] = per_episode_returns(td, k).mean(0).tolist()
        return out

    def close(self):
        for env in self.envs.values():
            env.close()


# ---------------------------------------------------------------------------------------------- the recipe
def run(cfg, overrides=None) -> dict:
    """Train PEARL on ``cfg`` into the run's own directory; returns the evaluation history and the run dir."""
    check_config(cfg)
    check_logger_config(cfg.logger)
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    device = torch.device(cfg.device)
    info = env_info(cfg)
    train_tasks, test_tasks = task_lists(cfg)
    a = cfg.algo
    G = len(train_tasks)
    for field, value in (("algo.meta_batch", a.meta_batch), ("algo.tasks_per_iteration", a.tasks_per_iteration)):
        if value > G:
            raise ConfigError(f"{field}={value}: larger than the {G} training tasks")
    initial = G * math.ceil(a.initial_steps / cfg.env.horizon) * cfg.env.horizon
    if a.total_frames <= initial:
        raise ConfigError(f"algo.total_frames={a.total_frames}: the initial collection alone takes {initial} "
                          f"frames ({G} training tasks x algo.initial_steps={a.initial_steps} in whole "
                          f"{cfg.env.horizon}-step trajectories), so no update would be made; raise it")
    run_dir = make_run_dir(cfg, "pearl", overrides)
    logger = make_logger(cfg.logger, run_dir, OmegaConf.to_container(cfg, resolve=True))
    agent = make_agent(cfg, info, device)
    collector = Collector(cfg, agent, train_tasks, device)
    evaluator = Evaluator(cfg, agent, test_tasks, device)
    rl = MultiTaskReplayBuffer(G, a.buffer_size)
    context = MultiTaskReplayBuffer(G, a.buffer_size)
    gen = torch.Generator().manual_seed(cfg.seed)
    history, started = [], time.monotonic()
    refs = _references(cfg)
    try:
        # every training task's first data: z from the prior, into both buffers
        for chunk in torch.arange(G).split(collector.n):
            for roll in collector.trajectories(chunk, a.initial_steps, prior_z(agent, device)):
                rl.extend(chunk, roll)
                context.extend(chunk, roll)
        iteration, losses = 0, {}
        bar = tqdm(total=a.total_frames, disable=not cfg.progress, desc="pearl")
        while collector.frames < a.total_frames:
            if cfg.time_limit_minutes is not None and time.monotonic() - started > 60 * cfg.time_limit_minutes:
                break
            before = collector.frames
            ids = torch.randperm(G, generator=gen)[:collector.n]
            context.clear(ids)
            for steps, z_of, into_context in ((a.prior_steps, prior_z(agent, device), True),
                                              (a.posterior_steps, None, True),
                                              (a.extra_rl_steps, None, False)):
                if steps == 0:
                    continue
                z_of = z_of or posterior_z(agent, context, a.context_batch)
                for roll in collector.trajectories(ids, steps, z_of):
                    rl.extend(ids, roll)
                    if into_context:
                        context.extend(ids, roll)
            for _ in range(a.updates_per_iteration):
                losses = update(agent, sample_batch(cfg, rl, context, G, gen))
            iteration += 1
            bar.update(collector.frames - before)
            if iteration % cfg.eval.interval == 0 or collector.frames >= a.total_frames:
                history.append(_evaluate(evaluator, iteration, collector.frames, time.monotonic() - started))
                log_metrics(logger, {**{f"train/{k}": v for k, v in losses.items()}, **_flat(history[-1])},
                            collector.frames)
                write_eval_csv(cfg, run_dir, history)
        bar.close()
        if not history or history[-1]["frames"] != collector.frames:
            history.append(_evaluate(evaluator, iteration, collector.frames, time.monotonic() - started))
            log_metrics(logger, _flat(history[-1]), collector.frames)
        _write_results(cfg, run_dir, history, refs, agent, logger)
    finally:
        collector.close()
        evaluator.close()
        finish_logger(logger)
    last = history[-1]
    print(f"PEARL after {last['frames']} frames ({last['seconds']:.0f} s): per-episode "
          + " / ".join(f"{r:.2f}" for r in last["per_episode"]) + "; PEARL protocol "
          + " / ".join(f"{r:.2f}" for r in last["pearl"]), flush=True)
    return {"history": history, "out_dir": run_dir, "references": refs}


def _references(cfg) -> dict:
    if cfg.env.name != "gridworld":
        return {}
    return reference_values(make_prior(cfg), cfg.env.horizon, cfg.env.episodes, cfg.env.episodes)


def _evaluate(evaluator: Evaluator, iteration: int, frames: int, seconds: float) -> dict:
    return {"iteration": iteration, "frames": frames, "seconds": seconds, **evaluator()}


def _flat(row: dict) -> dict:
    out = {}
    for name in ("per_episode", "pearl"):
        out.update({f"eval/{name}_episode_{e + 1}": r for e, r in enumerate(row[name])})
    return out


def write_eval_csv(cfg, run_dir: Path, history: list) -> None:
    """``eval.csv``: both protocols' per-episode returns at every evaluation so far (rewritten atomically
    after each, so a stopped run keeps its curve)."""
    k, kp = cfg.env.episodes, cfg.eval.pearl_episodes
    header = ["iteration", "frames", "seconds"] + [f"episode_{e + 1}" for e in range(k)] \
        + [f"pearl_episode_{e + 1}" for e in range(kp)]
    rows = [[h["iteration"], h["frames"], round(h["seconds"], 1), *h["per_episode"], *h["pearl"]] for h in history]
    write_csv_atomic(run_dir / "eval.csv", header, rows)


def _write_results(cfg, run_dir: Path, history: list, refs: dict, agent: Agent, logger) -> None:
    k = cfg.env.episodes
    write_eval_csv(cfg, run_dir, history)
    save_checkpoint(run_dir / "weights.pt", {"encoder": agent.encoder.state_dict(),
                                             "loss": agent.loss.state_dict(),
                                             "config": OmegaConf.to_container(cfg, resolve=True)})
    if cfg.plot:
        import matplotlib.pyplot as plt

        curves = [{"frames": h["frames"], **{f"episode_{e + 1}": r for e, r in enumerate(h["per_episode"])}}
                  for h in history]
        fig = curves_figure(curves, refs, k, title=f"PEARL on {cfg.env.label} (per-episode protocol)")
        path = save_figure_atomic(fig, run_dir / "curves.png", dpi=110)
        plt.close(fig)
        log_image(logger, "curves", path, history[-1]["frames"])


@hydra.main(config_path=".", config_name="config", version_base=None)
@recipe_main
def main(cfg) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
