"""Gymnasium versions of the tabular domains: ``gym.make("brl/Chain-v0")`` after ``import brl_envs``
(or ``gym.make("brl_envs:brl/Chain-v0")`` without the import).

One env is one sub-env of :class:`~brl_envs.TabularBAMDPEnv`: same dynamics, same trial semantics
(``terminated``/``truncated`` end the trial; ``info["inner_done"]`` flags an inner episode end and
``info["final_observation"]`` holds the state reached before the in-step reset).
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDict

from .domains import DOMAINS
from .tabular_env import TabularBAMDPEnv

__all__ = ["BRLTabularEnv", "GYM_IDS", "register_envs"]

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


class BRLTabularEnv(gym.Env):
    """A single tabular BAMDP as a gymnasium env.

    Args:
        domain: a name from ``brl_envs.domains.DOMAINS``.
        domain_kwargs: arguments of the domain builder (e.g. ``{"prior": "tied"}`` for Chain).
        episodes_per_trial, horizon, tasks, observation_mode, expose_task: as in
            :class:`~brl_envs.TabularBAMDPEnv`. ``horizon=None`` gives a continuing task; wrap it
            in ``gymnasium.wrappers.TimeLimit`` (``max_episode_steps`` of ``gym.make``) to bound it.

    Example:
        >>> import gymnasium as gym, brl_envs
        >>> env = gym.make("brl/Chain-v0", max_episode_steps=1000)
        >>> obs, info = env.reset(seed=0)
        >>> obs
        0
    """

    metadata = {"render_modes": []}

    def __init__(self, domain: str = "chain", domain_kwargs: dict | None = None, *,
                 episodes_per_trial: int = 1, horizon: int | None = None, tasks: str = "auto",
                 observation_mode: str = "index", expose_task: bool = False):
        if domain not in DOMAINS:
            raise ValueError(f"unknown domain {domain!r}; choose one of {sorted(DOMAINS)}")
        prior = DOMAINS[domain](**(domain_kwargs or {}))
        self._env = TabularBAMDPEnv(
            prior, 1, episodes_per_trial=episodes_per_trial, horizon=horizon, tasks=tasks,
            observation_mode=observation_mode, expose_task=expose_task, seed=0,
        )
        self.prior = prior
        S = prior.num_states
        if observation_mode == "index":
            self.observation_space = spaces.Discrete(S)
        elif observation_mode == "one_hot":
            self.observation_space = spaces.Box(0.0, 1.0, (S,), np.float32)
        else:
            c = prior.coords.numpy()
            self.observation_space = spaces.Box(c.min(0), c.max(0), (2,), np.float32)
        self.action_space = spaces.Discrete(prior.num_actions)

    def _obs(self, value: torch.Tensor):
        v = value[0]
        if self._env.observation_mode == "index":
            return int(v)
        return v.numpy().astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._env._set_seed(int(self.np_random.integers(0, 2**62)))
        td = self._env._reset(None)
        info = {"episode": 0}
        if self._env.expose_task:
            info["task"] = td["task"][0].numpy()
        return self._obs(td["observation"]), info

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        td = self._env._step(TensorDict({"action": torch.tensor([int(action)])}, batch_size=[1]))
        info = {
            "inner_done": bool(td["inner_done"][0, 0]),
            "final_observation": self._obs(td["final_observation"]),
            "episode": int(td["episode"][0]),
        }
        if self._env.expose_task:
            info["task"] = td["task"][0].numpy()
        return (
            self._obs(td["observation"]),
            float(td["reward"][0, 0]),
            bool(td["terminated"][0, 0]),
            bool(td["truncated"][0, 0]),
            info,
        )


def register_envs() -> None:
    """Register every ``brl/...`` id with gymnasium (idempotent)."""
    for env_id, (domain, kwargs) in GYM_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="brl_envs.gym_env:BRLTabularEnv",
            kwargs={"domain": domain, **kwargs},
            disable_env_checker=True,
        )
