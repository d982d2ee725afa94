"""The meta-RL recipes' task envs: the variBAD gridworld, the point robots and the MuJoCo meta-tasks.

One builder (:func:`make_env`) for the training, evaluation and picture envs of every family, the sizes the
agent's networks need (:func:`env_info`), and the start-up checks of an ``env`` config that the schema's
types cannot express (:func:`check_env_config`): which keys a family takes, its task parameters, its
model file.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.data import Bounded, Categorical, OneHot
from torchrl.envs import EnvBase, TransformedEnv

from brl_envs import META_TASKS, POINT_ROBOT_VARIANTS, MujocoMetaEnv, PointRobotEnv, TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_envs.mujoco_meta import MetaTask, make_meta_task

from brl_recipes.schema import ConfigError

__all__ = ["ENVS", "MUJOCO_ENVS", "TERMINATING", "EnvInfo", "check_env_config", "env_info", "make_base_env",
           "make_env", "make_prior", "set_env_tasks", "sample_env_tasks"]

MUJOCO_ENVS = tuple(META_TASKS)
ENVS = ("gridworld", "point_robot", *MUJOCO_ENVS)
#: families whose inner episodes can end early (the robot falls): their trials have up to k·H steps
TERMINATING = tuple(name for name, cls in META_TASKS.items() if cls.terminated is not MetaTask.terminated)
POINT_ROBOT_TASK_PARAMETERS = ("goal_radius",)


@dataclass(frozen=True)
class EnvInfo:
    """What the agent's networks need to know of an env family."""

    obs_dim: int
    action_dim: int  # number of actions (discrete) or the action vector's size (continuous)
    discrete: bool
    task_dim: int  # the privileged task's size (a goal cell index counts as 1)
    num_tasks: int | None  # discrete tasks (the gridworld's goal cells), else None
    action_spec: object  # the env's action spec (bounds for a continuous actor)


def make_prior(cfg):
    """The gridworld's goal prior (``None`` for the continuous families)."""
    return varibad_gridworld(size=cfg.env.size) if cfg.env.name == "gridworld" else None


def _task_kwargs(cfg) -> dict:
    return dict(cfg.env.task or {})


def make_base_env(cfg, num_envs: int, episodes: int, seed: int, device, *, split: str = "train") -> EnvBase:
    """The batched env of ``cfg.env`` (``num_envs`` sub-envs, trials of ``episodes`` episodes, the task
    exposed under ``"task"`` for oracles and decoders); ``split``: the point robot's goal list part
    (``"train"`` / ``"test"``) where its variant has one."""
    e = cfg.env
    if e.name == "gridworld":
        return TabularBAMDPEnv(make_prior(cfg), num_envs=num_envs, episodes_per_trial=episodes, horizon=e.horizon,
                               tasks="prior", observation_mode="coords", expose_task=True, device=device,
                               seed=seed)
    if e.name == "point_robot":
        return PointRobotEnv(num_envs, variant=e.variant, reward=e.reward, horizon=e.horizon,
                             episodes_per_trial=episodes, expose_task=True, split=split, device=device, seed=seed,
                             **_task_kwargs(cfg))
    task = make_meta_task(e.name, xml_file=e.xml_file, **_task_kwargs(cfg))
    return MujocoMetaEnv(task, num_envs, horizon=e.horizon, episodes_per_trial=episodes, expose_task=True,
                         num_threads=e.threads, device=device, seed=seed)


def make_env(cfg, num_envs: int, episodes: int, seed: int, device, agent=None, *, split: str = "train"
             ) -> TransformedEnv:
    """:func:`make_base_env` in a ``TransformedEnv``; with ``agent``, its belief / input transforms
    appended (``Agent.attach``). The one builder of the training, evaluation and picture envs."""
    env = TransformedEnv(make_base_env(cfg, num_envs, episodes, seed, device, split=split))
    return env if agent is None else agent.attach(env)


def env_info(cfg) -> EnvInfo:
    """The sizes of ``cfg.env`` read off a one-sub-env instance's specs."""
    base = make_base_env(cfg, 1, 1, 0, "cpu")
    try:
        obs = base.observation_spec["observation"].shape[-1]
        spec = base.action_spec
        discrete = isinstance(spec, (Categorical, OneHot))
        if discrete:
            actions = int(spec.space.n)
        else:
            if not isinstance(spec, Bounded):  # pragma: no cover - our continuous envs are bounded
                raise ConfigError(f"env.name={cfg.env.name!r}: continuous actions need a bounded action spec")
            actions = int(spec.shape[-1])
        if cfg.env.name == "gridworld":
            task_dim, num_tasks = 1, base.prior.num_states
        else:
            task_dim, num_tasks = int(base.observation_spec["task"].shape[-1]), None
        return EnvInfo(obs, actions, discrete, task_dim, num_tasks, spec[0] if not discrete else spec)
    finally:
        base.close()


def check_env_config(env: dict, agent: str, vae: dict) -> None:
    """The checks of a validated ``env`` config (``env``, ``agent`` and ``vae`` as plain dicts) that tie
    fields together; ``ConfigError`` naming the field. Builds the family's task (cheap: no model is
    compiled) to check its parameters and model file."""
    name = env["name"]
    task = dict(env.get("task") or {})
    if name == "gridworld":
        if env.get("size") is None:
            raise ConfigError("env.size=None: the gridworld needs its side (an integer >= 2)")
        for key in ("variant", "xml_file"):
            if env.get(key) is not None:
                raise ConfigError(f"env.{key}={env[key]!r}: the gridworld takes no {key} (it is for "
                                  f"{'the point robot' if key == 'variant' else 'the MuJoCo families'})")
        if task:
            raise ConfigError(f"env.task={task!r}: the gridworld's goal prior takes no task parameters")
    else:
        if env.get("size") is not None:
            raise ConfigError(f"env.size={env['size']!r}: only the gridworld has a size; set env.size=null for "
                              f"env.name={name!r}")
        if agent == "belief_oracle":
            raise ConfigError(f"agent=belief_oracle: the exact goal posterior exists for the gridworld only, not "
                              f"env.name={name!r}")
        if vae.get("reward_decoder") == "multihead" and agent == "varibad":
            raise ConfigError(f"vae.reward_decoder=multihead: one Bernoulli head per grid cell is for the "
                              f"gridworld; env.name={name!r} needs vae.reward_decoder=regression")
    if name != "point_robot" and env.get("reward") == "dense":
        raise ConfigError(f"env.reward=dense: only the point robot has a dense reward beside its sparse one; "
                          f"env.name={name!r} pays its own reward (leave env.reward at its default, sparse)")
    if name == "point_robot":
        if env.get("variant") is None:
            raise ConfigError(f"env.variant=None: the point robot needs one of {', '.join(POINT_ROBOT_VARIANTS)}")
        if env.get("xml_file") is not None:
            raise ConfigError("env.xml_file: the point robot is not a MuJoCo model")
        unknown = sorted(set(task) - set(POINT_ROBOT_TASK_PARAMETERS))
        if unknown:
            raise ConfigError(f"env.task.{unknown[0]}: unknown task parameter of the point robot; it takes: "
                              f"{', '.join(POINT_ROBOT_TASK_PARAMETERS)}")
        try:
            PointRobotEnv(1, variant=env["variant"], **task)
        except (TypeError, ValueError) as err:
            raise ConfigError(f"env.task: {err}") from None
    elif name in MUJOCO_ENVS:
        if env.get("variant") is not None:
            raise ConfigError(f"env.variant={env['variant']!r}: only the point robot has variants")
        try:
            make_meta_task(name, xml_file=env.get("xml_file"), **task)
        except FileNotFoundError as err:
            raise ConfigError(f"env.xml_file: {err}") from None
        except (TypeError, ValueError) as err:
            raise ConfigError(f"env.task: {err}") from None


def set_env_tasks(env: TransformedEnv, tasks: torch.Tensor) -> None:
    """Put the sub-envs of ``env`` (just reset) on ``tasks``: goal cells for the gridworld, task vectors
    (goals, velocities, ...) for the continuous families."""
    base = env.base_env
    if isinstance(base, TabularBAMDPEnv):
        base.set_tasks(base.prior.task_for_goals(tasks))
    else:
        base.set_tasks(tasks)


def sample_env_tasks(env: TransformedEnv, n: int) -> torch.Tensor:
    """``n`` tasks from the continuous env's task distribution (its own seeded generator)."""
    base = env.base_env
    return base.sample_goals(n) if isinstance(base, PointRobotEnv) else base.sample_tasks(n)
