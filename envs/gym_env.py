"""Gymnasium versions of the tabular domains: ``gym.make("brl/Chain-v0")`` after ``import brl_envs``
(or ``gym.make("brl_envs:brl/Chain-v0")`` without the import).

One env is one sub-env of :class:`~brl_envs.TabularBAMDPEnv`: same dynamics, same trial semantics
(``terminated``/``truncated`` end the trial; ``info["inner_done"]`` flags an inner episode end and
``info["final_obs"]`` holds the state reached before the in-step reset, as gymnasium 1.x names it).

Gymnasium conventions: the ids keep gymnasium's env checker on; ids whose trial has a fixed
length (``episodes_per_trial × horizon``) register it as ``max_episode_steps``; ``info`` holds
numpy values only, with the same keys at reset (neutral values) as at step; the grid and chain
domains render as text (``render_mode="ansi"``) or as an image (``"rgb_array"``).
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from .domains import DOMAINS
from .priors import GoalPrior
from .render import RENDERABLE_DOMAINS, ansi_picture, layout_for, rgb_picture
from .tabular_env import TabularBAMDPEnv

__all__ = ["BRLTabularEnv", "GYM_IDS", "register_envs", "trial_length"]

#: gymnasium id -> (domain name, default env kwargs)
GYM_IDS = {
    "brl/Chain-v0": ("chain", {}),
    "brl/DoubleLoop-v0": ("double_loop", {}),
    "brl/Grid5-v0": ("grid5", {}),
    "brl/Grid10-v0": ("grid10", {}),
    "brl/DeardenMaze-v0": ("dearden_maze", {}),
    "brl/RiverSwim-v0": ("riverswim", {}),
    "brl/RussellNorvig4x3-v0": ("russell_norvig", {"horizon": 100}),
    "brl/Taxi-v0": ("taxi", {"horizon": 200}),
    "brl/BernoulliBandit-v0": ("bernoulli_bandit", {"horizon": 100}),
    "brl/GeneralisedChain-v0": ("generalised_chain", {}),
    "brl/GeneralisedDoubleLoop-v0": ("generalised_double_loop", {}),
    "brl/BBRLGrid-v0": ("bbrl_grid", {}),
    "brl/RandomDirichletMDP-v0": ("random_dirichlet_mdp", {}),
    "brl/VariBADGridworld-v0": ("varibad_gridworld",
                                {"horizon": 15, "episodes_per_trial": 4, "observation_mode": "coords"}),
}

_RENDER_MODES = ["ansi", "rgb_array"]


def trial_length(env_id: str) -> int | None:
    """The registered trial length of an id (``episodes_per_trial × horizon``), or ``None`` for a
    continuing task (no horizon). Inner episodes that end early at a terminal state only shorten
    a trial, so this is also its upper bound."""
    _, kwargs = GYM_IDS[env_id]
    horizon = kwargs.get("horizon")
    return None if horizon is None else kwargs.get("episodes_per_trial", 1) * horizon


class BRLTabularEnv(gym.Env):
    """A single tabular BAMDP as a gymnasium env.

    Args:
        domain: a name from ``brl_envs.domains.DOMAINS``.
        domain_kwargs: arguments of the domain builder (e.g. ``{"prior": "tied"}`` for Chain).
        episodes_per_trial, horizon, tasks, observation_mode, expose_task: as in
            :class:`~brl_envs.TabularBAMDPEnv`. ``horizon=None`` gives a continuing task; wrap it
            in ``gymnasium.wrappers.TimeLimit`` (``max_episode_steps`` of ``gym.make``) to bound it.
            The registered ``max_episode_steps`` is the registered trial length: pass
            ``max_episode_steps`` too when ``gym.make`` overrides ``horizon``/``episodes_per_trial``.
        render_mode: ``None``, or ``"ansi"`` / ``"rgb_array"`` for the grid and chain domains
            (``env.metadata["render_modes"]`` lists what a domain supports).

    ``info`` (at reset and at every step, numpy values): ``inner_done`` (``np.bool_``, an inner
    episode ended in this step), ``final_obs`` (the state reached, before the in-step reset),
    ``episode`` (``np.int64``, the inner episode index) and ``task`` if ``expose_task``.

    Examples:
        >>> import gymnasium as gym, brl_envs
        >>> env = gym.make("brl/Chain-v0", max_episode_steps=1000, render_mode="ansi")
        >>> obs, info = env.reset(seed=0)
        >>> obs
        0
        >>> print(env.render(), end="")
        A . . . G
        episode 0
        >>> info["final_obs"], info["inner_done"]
        (np.int64(0), np.False_)
    """

    metadata = {"render_modes": list(_RENDER_MODES), "render_fps": 4}

    def __init__(self, domain: str = "chain", domain_kwargs: dict | None = None, *,
                 episodes_per_trial: int = 1, horizon: int | None = None, tasks: str = "auto",
                 observation_mode: str = "index", expose_task: bool = False,
                 render_mode: str | None = None):
        if domain not in DOMAINS:
            raise ValueError(f"unknown domain {domain!r}; choose one of {sorted(DOMAINS)}")
        prior = DOMAINS[domain](**(domain_kwargs or {}))
        self._layout = layout_for(domain, prior) if domain in RENDERABLE_DOMAINS else None
        modes = list(_RENDER_MODES) if self._layout is not None else []
        self.metadata = {"render_modes": modes, "render_fps": self.metadata["render_fps"]}
        if render_mode is not None and render_mode not in modes:
            allowed = ", ".join(repr(m) for m in [None, *modes])
            raise ValueError(f"render_mode={render_mode!r} is not supported by domain {domain!r}; "
                             f"allowed: {allowed}")
        self.render_mode = render_mode
        self._env = TabularBAMDPEnv(
            prior, 1, episodes_per_trial=episodes_per_trial, horizon=horizon, tasks=tasks,
            observation_mode=observation_mode, expose_task=expose_task, seed=0,
        )
        self.domain = domain
        self.prior = prior
        self._mode = observation_mode
        self._expose_task = expose_task
        S = prior.num_states
        if observation_mode == "index":
            self.observation_space = spaces.Discrete(S)
        elif observation_mode == "one_hot":
            self.observation_space = spaces.Box(0.0, 1.0, (S,), np.float32)
        else:
            c = prior.coords.numpy()
            self.observation_space = spaces.Box(c.min(0), c.max(0), (2,), np.float32)
        self.action_space = spaces.Discrete(prior.num_actions)
        self._last_obs = None
        self._last_info: dict = {}

    # ------------------------------------------------------------------ conversions
    def _obs(self, value: torch.Tensor):
        v = value[0]
        if self._mode == "index":
            return int(v)
        return v.numpy().astype(np.float32)

    def _info_obs(self, value: torch.Tensor):
        v = value[0]
        if self._mode == "index":
            return np.int64(v)
        return v.numpy().astype(np.float32)

    def _info(self, td) -> dict:
        info = {
            "inner_done": np.bool_(bool(td["inner_done"][0, 0])),
            "final_obs": self._info_obs(td["final_observation"]),
            "episode": np.int64(td["episode"][0]),
        }
        if self._expose_task:
            info["task"] = td["task"][0].numpy().astype(np.float32)
        return info

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._env.set_seed(int(self.np_random.integers(0, 2**62)), static_seed=True)
        td = self._env.reset()
        obs = self._obs(td["observation"])
        self._last_obs, self._last_info = obs, self._info(td)
        return obs, dict(self._last_info)

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        td = self._env.step(TensorDict({"action": torch.tensor([int(action)])}, batch_size=[1]))
        nxt = td["next"]
        obs = self._obs(nxt["observation"])
        self._last_obs, self._last_info = obs, self._info(nxt)
        return (
            obs,
            float(nxt["reward"][0, 0]),
            bool(nxt["terminated"][0, 0]),
            bool(nxt["truncated"][0, 0]),
            dict(self._last_info),
        )

    def render(self):
        """``"ansi"``: the board as a string (``A`` the agent, ``#`` walls, ``G``/``+``/``-``/
        ``T``/``$`` goal, terminal and flag cells); ``"rgb_array"``: the board as a ``uint8``
        ``[H, W, 3]`` image; ``None``: nothing."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode to gym.make")
            return None
        if self._last_obs is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        agent = self._agent_cell(self._last_obs)
        extra = self._goal_marks()
        if self.render_mode == "ansi":
            footer = f"episode {int(self._last_info['episode'])}"
            return ansi_picture(self._layout, agent, extra, footer=footer)
        return rgb_picture(self._layout, agent, extra)

    def _agent_cell(self, obs) -> tuple[int, int]:
        if self._mode == "coords":
            return self._layout.cell_of_coords(obs)
        state = int(obs) if self._mode == "index" else int(np.argmax(obs))
        return self._layout.cell_of_state(state)

    def _goal_marks(self) -> dict:
        # A goal prior's current task parameter is the goal state (privileged; drawn only).
        if not isinstance(self.prior, GoalPrior):
            return {}
        goal = int(self._env.current_tasks()[0, 0])
        return {self._layout.cell_of_state(goal): "G"}


def register_envs() -> None:
    """Register every ``brl/...`` id with gymnasium (idempotent); gymnasium's env checker stays
    on, and ids with a fixed trial length register it as ``max_episode_steps``."""
    for env_id, (domain, kwargs) in GYM_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="brl_envs.gym_env:BRLTabularEnv",
            kwargs={"domain": domain, **kwargs},
            max_episode_steps=trial_length(env_id),
        )
    from .mujoco_meta import MUJOCO_GYM_IDS, META_TASKS

    for env_id, task in MUJOCO_GYM_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="brl_envs.mujoco_meta:MujocoMetaGymEnv", kwargs={"task": task},
                         max_episode_steps=META_TASKS[task].horizon)
