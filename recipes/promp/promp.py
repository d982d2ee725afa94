"""ProMP and E-MAML: gradient-based meta-RL (a policy adapted by policy-gradient steps on episode 1).

    brl run promp [agent=promp|emaml] [env=point_robot|cheetah_vel] [seed=S] [meta.total_frames=N]
                  [inner.lr=A] [inner.steps=K] [time_limit_minutes=M] [logger.backend=wandb|csv|none]
    python recipes/promp/promp.py [-m] [key=value ...]                  # Hydra multirun

Each meta-iteration samples ``meta.tasks_per_batch`` tasks, runs ``meta.rollouts_per_task`` trials of
each (sub-envs task-major), and per trial: episode 1 with the meta-policy ``π_θ`` (sampled: the
adaptation data), then the adaptation ``θ'_T = θ + α ∇J^in`` on the task's episode-1 data
(:func:`~brl_torchrl.losses.gradient_meta.adapt`), then episode 2 with ``π_θ'_T``. Advantages: discounted
returns minus a per-task linear feature baseline. The meta-update takes ``outer.steps`` Adam steps on
:class:`~brl_torchrl.losses.ProMPLoss` or :class:`~brl_torchrl.losses.EMAMLLoss` (second-order
meta-gradients through the adaptation, ``torch.func``).

Evaluation follows variBAD's per-episode protocol on fresh tasks (the test split where the env has one):
one trial per task, episode 1 sampled from ``π_θ``, the adaptation on it (``eval.rollouts_per_task``
episode-1 trajectories per task; 1 by default), and episodes 2 … k with the adapted policy; the mean
undiscounted return of each episode goes to ``eval.csv``, ``curves.png`` and the logger. The run directory
also holds ``policy.pt`` (the meta-policy's weights, a verified checkpoint). No resume.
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
from torch import nn
from torch.func import vmap
from torchrl.data import Bounded
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import ClipTransform
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
from tqdm import tqdm

from brl_torchrl.loggers import check_logger_config, finish_logger, log_image, log_metrics, make_logger
from brl_torchrl.losses.gradient_meta import (EMAMLLoss, ProMPLoss, TaskAdaptedPolicy, actor_params, adapt,
                                              make_gaussian_actor, task_advantages)
from brl_torchrl.results import make_run_dir, register_resolvers, save_figure_atomic, write_csv_atomic

from brl_recipes.schema import (ConfigError, RunConfig, check_nonempty, check_output_dir, command_line_overrides,
                                config_dict, recipe_main, refuse_other_agents_options, setting, validate)
from brl_recipes.varibad.tasks import (ENVS, TERMINATING, check_env_config, env_info, make_base_env,
                                       sample_env_tasks, set_env_tasks)
from brl_recipes.varibad.utils import save_checkpoint
from brl_recipes.varibad.visualise import curves_figure

register_resolvers()

AGENTS = ("promp", "emaml")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
EVAL_SEED_OFFSET, FINAL_EVAL_SEED_OFFSET = 7919, 15485863
#: the data the losses read, per step
DATA_KEYS = ["observation", "action", "action_log_prob", ("next", "reward")]


# ---------------------------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    name: str = setting("point_robot", choices=ENVS)
    label: str = setting("point_robot_sparse", check=check_nonempty)
    variant: str | None = setting("varibad", choices=("varibad", "borel", "pearl"))  # point robot only
    reward: str = setting("sparse", choices=("sparse", "dense"))  # point robot only
    task: dict = setting({})  # task-distribution parameters (cheetah_vel: low, high; ...)
    xml_file: str | None = setting(None)
    threads: int | None = setting(None, ge=1)  # MuJoCo physics threads
    horizon: int = setting(100, ge=1)
    episodes: int = setting(3, ge=2)  # episode 1: the adaptation data; 2 ... k: the adapted policy


@dataclass
class MetaConfig:
    tasks_per_batch: int = setting(40, ge=1)  # T: tasks per meta-batch
    rollouts_per_task: int = setting(1, ge=1)  # M: trials per task and meta-batch
    total_frames: int = setting(3_000_000, ge=1)  # env frames trained on (episodes 1 and 2 of each trial)


@dataclass
class PolicyConfig:
    layers: list[int] = setting([64, 64], ge=1)
    activation: str = setting("tanh", choices=tuple(ACTIVATIONS))
    init_log_std: float = setting(0.0, ge=-5.0, le=2.0)
    distribution: str = setting("normal", choices=("normal", "tanh_normal"))


@dataclass
class InnerConfig:
    lr: float = setting(0.1, gt=0.0)
    steps: int = setting(1, ge=1)
    first_order: bool = setting(False)


@dataclass
class OuterConfig:
    lr: float = setting(1e-3, gt=0.0, le=1.0)
    steps: int = setting(5, ge=1)
    clip_epsilon: float = setting(0.3, gt=0.0, le=1.0)
    kl_coef: float = setting(5e-4, ge=0.0)
    exploration_coef: float = setting(1.0, ge=0.0)
    max_grad_norm: float | None = setting(None, gt=0.0)


@dataclass
class AdvantageConfig:
    gamma: float = setting(0.99, ge=0.0, le=1.0)
    baseline: str = setting("linear", choices=("linear", "none"))
    normalize: bool = setting(True)


@dataclass
class EvalConfig:
    interval: int = setting(25, ge=1)
    tasks: int = setting(64, ge=1)
    final_tasks: int = setting(256, ge=1)
    rollouts_per_task: int = setting(1, ge=1)
    exploration: str = setting("random", choices=("random", "deterministic"))


@dataclass
class PromPConfig(RunConfig):
    """``brl run promp``: the gradient-based meta-RL recipe's config."""

    agent: str = setting("promp", choices=AGENTS)
    threads: int = setting(1, ge=1, le=1024)
    time_limit_minutes: float | None = setting(None, gt=0.0)
    env: EnvConfig = setting(EnvConfig)
    meta: MetaConfig = setting(MetaConfig)
    policy: PolicyConfig = setting(PolicyConfig)
    inner: InnerConfig = setting(InnerConfig)
    outer: OuterConfig = setting(OuterConfig)
    advantage: AdvantageConfig = setting(AdvantageConfig)
    eval: EvalConfig = setting(EvalConfig)
    progress: bool = setting(True)
    plot: bool = setting(True)
    output_dir: str = setting("runs/promp", check=check_output_dir)


def _continuous_envs() -> tuple[str, ...]:
    return tuple(n for n in ENVS if n != "gridworld" and n not in TERMINATING)


def check_config(cfg) -> dict:
    """Every config error detectable before anything is built or written (``ConfigError`` naming the
    field): the schema, then the env (continuous actions, fixed-length episodes, its own parameters) and
    the meta-batch against the env's task list."""
    out = validate(config_dict(cfg), PromPConfig)
    env = out["env"]
    name = env["name"]
    if name not in _continuous_envs():
        why = ("its actions are discrete and the policy is Gaussian" if name == "gridworld" else
               "its inner episodes end early when the robot falls, and the meta-batch holds fixed-length episodes")
        raise ConfigError(f"env.name={name!r}: agent={out['agent']} cannot serve this env ({why}); allowed: "
                          f"{', '.join(_continuous_envs())}")
    if name != "point_robot" and env.get("variant") is not None:
        raise ConfigError(f"env.variant={env['variant']!r}: only the point robot has variants (set "
                          f"env.variant=null)")
    check_env_config(env, out["agent"], {})
    T = out["meta"]["tasks_per_batch"]
    if name == "point_robot":
        from brl_envs import PointRobotEnv

        goals = PointRobotEnv(1, variant=env["variant"], **dict(env.get("task") or {})).goal_list
        if goals is not None and T > goals.shape[0]:
            raise ConfigError(f"meta.tasks_per_batch={T}: larger than the task list of env.variant="
                              f"{env['variant']!r} ({goals.shape[0]} training goals; a meta-batch holds distinct "
                              f"tasks)")
    if out["agent"] == "emaml" and out["outer"]["exploration_coef"] > 0 and T < 2:
        raise ConfigError(f"meta.tasks_per_batch={T}: agent=emaml's exploration term standardises the "
                          f"post-update returns over the tasks and needs at least 2 (or outer.exploration_coef=0)")
    return out


# ---------------------------------------------------------------------------------------------- builders
@dataclass
class Setup:
    cfg: object
    device: torch.device
    actor: nn.Module
    loss: nn.Module
    optim: torch.optim.Optimizer
    env: TransformedEnv
    eval_env: TransformedEnv
    task_gen: torch.Generator
    name: str
    out_dir: Path | None = None

    @property
    def frames_per_batch(self) -> int:
        m = self.cfg.meta
        return 2 * self.cfg.env.horizon * m.tasks_per_batch * m.rollouts_per_task

    @property
    def iterations(self) -> int:
        return max(1, math.ceil(float(self.cfg.meta.total_frames) / self.frames_per_batch))


def make_env(cfg, num_envs: int, episodes: int, seed: int, device, split: str = "train") -> TransformedEnv:
    """The batched trial env; a Gaussian policy's actions are clipped to the bounds on their way to the env
    (``ClipTransform``: the tensordict keeps the sampled action, whose log-prob the losses use)."""
    env = TransformedEnv(make_base_env(cfg, num_envs, episodes, seed, device, split=split))
    spec = env.action_spec
    if isinstance(spec, Bounded):
        env.append_transform(ClipTransform(in_keys_inv=["action"], low=spec.space.low.min().item(),
                                           high=spec.space.high.max().item()))
    return env


def make_loss(cfg, actor):
    o, i = cfg.outer, cfg.inner
    common = dict(inner_lr=i.lr, inner_steps=i.steps, clip_epsilon=o.clip_epsilon, first_order=i.first_order)
    if cfg.agent == "promp":
        return ProMPLoss(actor, kl_coef=o.kl_coef, **common)
    return EMAMLLoss(actor, exploration_coef=o.exploration_coef, **common)


def build(cfg) -> Setup:
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    device = torch.device(cfg.device)
    info = env_info(cfg)
    if info.discrete:  # pragma: no cover - refused by check_config
        raise ConfigError(f"env.name={cfg.env.name!r}: discrete actions")
    p = cfg.policy
    actor = make_gaussian_actor(info.obs_dim, info.action_spec, layers=list(p.layers),
                                activation=ACTIVATIONS[p.activation], init_log_std=p.init_log_std,
                                distribution=p.distribution, device=device)
    loss = make_loss(cfg, actor)
    optim = torch.optim.Adam(actor.parameters(), lr=cfg.outer.lr)
    m = cfg.meta
    env = make_env(cfg, m.tasks_per_batch * m.rollouts_per_task, 2, cfg.seed, device)
    eval_env = make_env(cfg, cfg.eval.tasks * cfg.eval.rollouts_per_task, cfg.env.episodes,
                        cfg.seed + EVAL_SEED_OFFSET, device, split="test")
    gen = torch.Generator().manual_seed(cfg.seed)
    name = f"{cfg.agent}-{cfg.env.label}-seed{cfg.seed}"
    return Setup(cfg, device, actor, loss, optim, env, eval_env, gen, name)


# ---------------------------------------------------------------------------------------------- trials
def sample_tasks(env: TransformedEnv, n: int, gen: torch.Generator) -> torch.Tensor:
    """``n`` distinct tasks from the env's goal list (if it has one), else ``n`` draws from its task
    distribution."""
    goals = getattr(env.base_env, "goal_list", None)
    if goals is not None:
        return goals[torch.randperm(goals.shape[0], generator=gen)[:n].to(goals.device)]
    return sample_env_tasks(env, n)


def adapted_params(setup: Setup, pre: TensorDict) -> dict:
    """Each task's adapted parameters ``{name: [T, ...]}`` from its pre-update data ``[T, M, H]``."""
    cfg = setup.cfg
    theta = actor_params(setup.actor, detach=True)
    estimator = "lvc" if cfg.agent == "promp" else "vpg"

    def one(data):
        return adapt(setup.actor, theta, data.reshape(-1), inner_lr=cfg.inner.lr, inner_steps=cfg.inner.steps,
                     estimator=estimator)

    return {k: v.detach() for k, v in vmap(one)(pre).items()}


def run_trials(setup: Setup, env: TransformedEnv, tasks: torch.Tensor, rollouts: int, post_episodes: int,
               post_exploration: ExplorationType) -> tuple[TensorDict, TensorDict]:
    """One trial per sub-env (task ``j // rollouts``): episode 1 sampled from ``π_θ``, the adaptation on
    each task's episode-1 data, then ``post_episodes`` episodes of the adapted policy. Returns the
    pre-update data ``[T, M, H]`` (with ``advantage``) and the post-update data ``[T, M, post_episodes·H]``."""
    cfg = setup.cfg
    T, M, H = tasks.shape[0], rollouts, cfg.env.horizon
    a = cfg.advantage
    with torch.no_grad():
        td = env.reset()
        set_env_tasks(env, tasks.repeat_interleave(M, 0))
        with set_exploration_type(ExplorationType.RANDOM):
            full = env.rollout(H, setup.actor, auto_reset=False, tensordict=td, break_when_any_done=False)
        start = step_mdp(full[:, -1])  # the first state of episode 2 (the env's in-step inner reset)
    pre = full.select(*DATA_KEYS).reshape(T, M, H)
    pre["advantage"] = task_advantages(pre["next", "reward"], pre["observation"], a.gamma, a.baseline, a.normalize)
    policy = TaskAdaptedPolicy(setup.actor, adapted_params(setup, pre))
    with torch.no_grad(), set_exploration_type(post_exploration):
        post = env.rollout(post_episodes * H, policy, auto_reset=False, tensordict=start,
                           break_when_any_done=False)
    return pre, post.select(*DATA_KEYS).reshape(T, M, post_episodes * H)


def meta_batch(setup: Setup) -> tuple[TensorDict, torch.Tensor]:
    """The training data of one meta-iteration: ``{"pre", "post"}`` ``[T]`` and the per-episode returns."""
    cfg = setup.cfg
    m, a = cfg.meta, cfg.advantage
    tasks = sample_tasks(setup.env, m.tasks_per_batch, setup.task_gen)
    pre, post = run_trials(setup, setup.env, tasks, m.rollouts_per_task, 1, ExplorationType.RANDOM)
    post["advantage"] = task_advantages(post["next", "reward"], post["observation"], a.gamma, a.baseline,
                                        a.normalize)
    returns = torch.stack([part["next", "reward"].sum((-2, -1)).mean() for part in (pre, post)])
    keys = [*DATA_KEYS, "advantage"]
    return TensorDict({"pre": pre.select(*keys), "post": post.select(*keys)}, [m.tasks_per_batch]), returns


def meta_update(setup: Setup, batch: TensorDict, iteration: int) -> dict:
    """``outer.steps`` Adam steps on the meta-objective; returns the mean loss terms and diagnostics."""
    cfg = setup.cfg
    sums: dict[str, float] = {}
    for _ in range(cfg.outer.steps):
        out = setup.loss(batch)
        terms = {k: v for k, v in out.items() if k.startswith("loss_")}
        total = sum(terms.values())
        if not torch.isfinite(total):
            raise RuntimeError(f"{setup.name}: the meta-loss is {float(total)} at iteration {iteration}; stopping")
        setup.optim.zero_grad(set_to_none=True)
        total.backward()
        if cfg.outer.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(setup.actor.parameters(), cfg.outer.max_grad_norm)
        setup.optim.step()
        for k, v in out.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach())
    return {f"train/{k}": v / cfg.outer.steps for k, v in sums.items()}


# ---------------------------------------------------------------------------------------------- evaluation
def evaluate(setup: Setup, env: TransformedEnv, tasks: torch.Tensor) -> torch.Tensor:
    """Mean undiscounted return of each episode ``1 … k`` over one trial per task (``eval.rollouts_per_task``
    episode-1 trajectories feed each task's adaptation)."""
    cfg = setup.cfg
    k, H = cfg.env.episodes, cfg.env.horizon
    explore = ExplorationType.RANDOM if cfg.eval.exploration == "random" else ExplorationType.DETERMINISTIC
    pre, post = run_trials(setup, env, tasks, cfg.eval.rollouts_per_task, k - 1, explore)
    first = pre["next", "reward"].sum((-2, -1)).mean()
    later = post["next", "reward"].reshape(*post.batch_size[:2], k - 1, H).sum(-1).mean((0, 1))
    return torch.cat([first.reshape(1), later]).cpu().double()


def record(setup: Setup, history: list, logger, iteration: int, frames: int, wall: float, env,
           tasks) -> torch.Tensor:
    returns = evaluate(setup, env, tasks)
    row = {"iteration": iteration, "frames": frames, "wall_s": round(wall, 2), "tasks": tasks.shape[0]}
    row.update({f"episode_{e + 1}": round(float(r), 4) for e, r in enumerate(returns)})
    history.append(row)
    log_metrics(logger, {f"eval/episode_{e + 1}": float(r) for e, r in enumerate(returns)}, max(frames, 1))
    return returns


def final_tasks(setup: Setup) -> tuple[TransformedEnv, torch.Tensor]:
    cfg = setup.cfg
    seed = cfg.seed + FINAL_EVAL_SEED_OFFSET
    env = make_env(cfg, cfg.eval.final_tasks * cfg.eval.rollouts_per_task, cfg.env.episodes, seed, setup.device,
                   split="test")
    return env, sample_tasks(env, cfg.eval.final_tasks, torch.Generator().manual_seed(seed))


# ---------------------------------------------------------------------------------------------- the recipe
#: the outer-loop options one agent alone reads
AGENT_OPTIONS = {"outer.kl_coef": ("promp",), "outer.exploration_coef": ("emaml",)}


def run(cfg, overrides=None):
    """Train and evaluate; returns the history, the final row, frames, wall time and the run directory."""
    check_config(cfg)
    check_logger_config(cfg.logger)
    refuse_other_agents_options(str(cfg.agent), command_line_overrides(overrides), AGENT_OPTIONS)
    setup = build(cfg)
    setup.out_dir = make_run_dir(cfg, "promp", overrides)
    logger = make_logger(cfg.logger, setup.out_dir, OmegaConf.to_container(cfg, resolve=True))
    limit_s = None if cfg.time_limit_minutes is None else 60.0 * float(cfg.time_limit_minutes)
    history: list = []
    frames, wall, it = 0, 0.0, 0
    eval_gen = torch.Generator().manual_seed(cfg.seed + EVAL_SEED_OFFSET)
    eval_tasks = sample_tasks(setup.eval_env, cfg.eval.tasks, eval_gen)
    record(setup, history, logger, 0, 0, 0.0, setup.eval_env, eval_tasks)
    with tqdm(total=setup.iterations, disable=not cfg.progress, desc=setup.name) as bar:
        while it < setup.iterations and (limit_s is None or wall < limit_s):
            t0 = time.perf_counter()
            batch, returns = meta_batch(setup)
            losses = meta_update(setup, batch, it)
            wall += time.perf_counter() - t0
            it += 1
            frames += setup.frames_per_batch
            if it % 10 == 0 or it == setup.iterations:
                log_metrics(logger, {**losses, "train/episode_1": float(returns[0]),
                                     "train/episode_2": float(returns[1]), "train/fps": frames / max(wall, 1e-9)},
                            frames)
            if it % cfg.eval.interval == 0:
                r = record(setup, history, logger, it, frames, wall, setup.eval_env, eval_tasks)
                bar.set_postfix(ep=" ".join(f"{float(x):.2f}" for x in r))
            bar.update(1)
    env, tasks = final_tasks(setup)
    final = record(setup, history, logger, it, frames, wall, env, tasks)
    fps = frames / max(wall, 1e-9)
    print(f"{setup.name}: {frames:.3g} frames in {wall:.0f} s ({fps:.0f} frames/s, {it} meta-iterations); "
          f"final evaluation on {tasks.shape[0]} tasks:")
    for e, r in enumerate(final):
        print(f"  episode {e + 1}{' (before adaptation)' if e == 0 else ' (adapted)'}: {float(r):9.3f}")
    write_outputs(setup, history, logger, frames)
    log_metrics(logger, {"final/fps": fps, **{f"final/episode_{e + 1}": float(r) for e, r in enumerate(final)}},
                max(frames, 1))
    finish_logger(logger)
    return {"history": history, "final": history[-1], "frames": frames, "wall": wall, "iterations": it,
            "out_dir": setup.out_dir}


def write_outputs(setup: Setup, history: list, logger, frames: int) -> None:
    """``eval.csv``, ``policy.pt`` and, with ``plot``, ``curves.png`` in the run directory."""
    cfg, out_dir = setup.cfg, setup.out_dir
    header = list(dict.fromkeys(k for row in history for k in row))
    write_csv_atomic(out_dir / "eval.csv", header, [[row.get(h, "") for h in header] for row in history])
    save_checkpoint(out_dir / "policy.pt", {"config": OmegaConf.to_container(cfg, resolve=True),
                                            "actor": setup.actor.state_dict(), "frames": frames})
    if cfg.plot:
        periodic = history[:-1] or history  # the final row is on other tasks (eval.final_tasks): not a curve point
        fig = curves_figure(periodic, {}, cfg.env.episodes,
                            title=f"{setup.name}: {cfg.eval.tasks} fixed tasks (episode 1: before adaptation)")
        save_figure_atomic(fig, out_dir / "curves.png", dpi=110, bbox_inches="tight")
        log_image(logger, "eval/curves", out_dir / "curves.png", max(frames, 1))


@hydra.main(config_path=".", config_name="config", version_base=None)
@recipe_main
def main(cfg) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
