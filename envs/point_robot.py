"""Point robots on the goal semicircle: torch-native batched TorchRL envs with trial semantics.

A 2-D point starts at the origin and moves by ``s ← s + 0.1·clip(a, −1, 1)``; its task is a goal ``g``
on the unit semicircle (angle in ``[0, π]``), unseen by the agent. The dense reward is ``−‖s′ − g‖``; the
sparse reward is zero outside the goal radius 0.2 and, inside it, ``1 − ‖s′ − g‖`` (variBAD, PEARL) or
exactly 1 (BOReL). Three variants, as their reference implementations define them:

========== ======= ======== ============================= ===================================
variant    horizon episodes sparse reward inside r = 0.2  goals
========== ======= ======== ============================= ===================================
varibad    100     3        ``1 − ‖s′ − g‖``              angle ~ U[0, π] per trial
borel      60      2        ``1``                         angle ~ U[0, π] per trial
pearl      20      3        ``1 − ‖s′ − g‖``              100 evenly spaced: 80 train, 20 test
========== ======= ======== ============================= ===================================

All three take actions in ``[−1, 1]²`` (clipped) and step by a tenth of them: the BOReL and PEARL
references act in ``[−0.1, 0.1]²`` directly, which is the same move for the rescaled action.
(Dorfman, Shenfeld & Tamar 2021; Zintgraf et al. 2020; Rakelly et al. 2019.)

Trial semantics as :class:`~brl_envs.TabularBAMDPEnv`: a trial is ``k`` inner episodes of ``H`` steps on
one goal; at an inner episode's end the point returns to its start *inside the same step* and
``inner_done`` is set; ``done`` / ``truncated`` mark the trial's end (nothing terminates early).
"""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .partial_steps import partial_step_mask, skip_rows
from .tabular_env import _env_ids, _positive_int

__all__ = ["PointRobotEnv", "POINT_ROBOT_VARIANTS", "point_robot_reward", "semicircle_goals"]

#: variant -> (horizon, episodes per trial, sparse reward inside the radius: "distance" or "one", goal set)
POINT_ROBOT_VARIANTS = {
    "varibad": {"horizon": 100, "episodes_per_trial": 3, "sparse_inside": "distance", "goal_set": None},
    "borel": {"horizon": 60, "episodes_per_trial": 2, "sparse_inside": "one", "goal_set": None},
    "pearl": {"horizon": 20, "episodes_per_trial": 3, "sparse_inside": "distance", "goal_set": 100},
}
GOAL_RADIUS = 0.2
STEP_SCALE = 0.1
#: BOReL's data-collection start region: uniform over [−1.5, 1.5] × [−0.5, 1.5]
UNIFORM_START_LOW = (-1.5, -0.5)
UNIFORM_START_HIGH = (1.5, 1.5)
REWARDS = ("sparse", "dense")
STARTS = ("origin", "uniform")
SPLITS = ("train", "test", "all")


def semicircle_goals(n: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """``n`` goals evenly spaced on the unit semicircle, angles ``linspace(0, π, n)``: ``[n, 2]``.

    Examples:
        >>> semicircle_goals(3).abs().round(decimals=3).tolist()   # angles 0, π/2, π
        [[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]
    """
    angles = torch.linspace(0.0, math.pi, n, dtype=torch.float64)
    return torch.stack([angles.cos(), angles.sin()], -1).to(dtype=dtype, device=device)


def point_robot_reward(goal: torch.Tensor, next_state: torch.Tensor, *, reward: str = "sparse",
                       sparse_inside: str = "distance", goal_radius: float = GOAL_RADIUS) -> torch.Tensor:
    """The point robot's reward of reaching ``next_state`` ``[..., 2]`` with goal ``goal`` ``[..., 2]``:
    dense ``−‖s′ − g‖``; sparse ``1[‖s′ − g‖ ≤ r]·(1 − ‖s′ − g‖)`` (``sparse_inside="distance"``) or
    ``1[‖s′ − g‖ ≤ r]`` (``"one"``). Returns ``[..., 1]``; it is what :meth:`PointRobotEnv.step` returns.

    Examples:
        >>> g = torch.tensor([[1.0, 0.0]])
        >>> round(point_robot_reward(g, torch.tensor([[0.9, 0.0]])).item(), 4)
        0.9
        >>> point_robot_reward(g, torch.tensor([[0.0, 0.0]]), reward="dense").tolist()
        [[-1.0]]
    """
    if reward not in REWARDS:
        raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
    dist = torch.linalg.vector_norm(next_state - goal, dim=-1, keepdim=True)
    if reward == "dense":
        return -dist
    inside = dist <= goal_radius
    if sparse_inside == "one":
        return inside.to(next_state.dtype)
    if sparse_inside != "distance":
        raise ValueError(f"sparse_inside must be 'distance' or 'one', got {sparse_inside!r}")
    return torch.where(inside, 1.0 - dist, torch.zeros_like(dist))


class PointRobotEnv(EnvBase):
    """Batched point robot on the goal semicircle (see the module docstring for the three variants).

    Args:
        num_envs: sub-envs ``N`` (batch size ``[N]``), one goal each.
        variant: ``"varibad"``, ``"borel"`` or ``"pearl"``: horizon, episodes per trial, the sparse
            reward's value inside the goal radius and the goal set (table above).
        reward: ``"sparse"`` (the task's reward) or ``"dense"``; the dense one is written under
            ``"dense_reward"`` in either case (PEARL trains its critic on it).
        horizon, episodes_per_trial: override the variant's ``H`` and ``k``.
        goals: ``[G, 2]`` a fixed goal list to draw each trial's goal from (uniformly); default: the
            variant's (``"pearl"``: its 100 evenly spaced goals; the others: angle ``U[0, π]``).
        split: with a goal list, ``"train"`` (80 % of the goals), ``"test"`` (every fifth goal: 20 %,
            spread over the semicircle) or ``"all"``.
        start: ``"origin"`` (every inner episode starts at (0, 0)) or ``"uniform"`` (uniform over
            ``[−1.5, 1.5] × [−0.5, 1.5]``, BOReL's data-collection starts).
        expose_task: add the privileged ``"task"`` observation (the goal), for oracles only.
        goal_radius: the sparse reward's radius around the goal (0.2 in all three references).
        device, seed: where tensors live; the seed of the env's own generator.

    Each trial draws its goal when it starts; :meth:`set_tasks` (after a reset) puts sub-envs on given
    goals instead, e.g. to evaluate every test goal once. Keys written at each step (under ``"next"``):
    ``observation`` (the position), ``final_observation`` (the position reached, before an inner
    episode's in-step reset), ``inner_done``, ``episode``, ``reward``, ``dense_reward`` (an observation
    entry; zero at reset), ``done`` / ``terminated`` / ``truncated`` (end of the trial), and ``task`` if
    exposed. :meth:`reward_function` recomputes ``reward`` from
    ``(task, s, a, s′)`` (e.g. to relabel logged data with another goal).

    Examples:
        >>> from brl_envs import PointRobotEnv
        >>> env = PointRobotEnv(num_envs=4, variant="varibad", seed=0)
        >>> td = env.rollout(300)          # one whole trial: 3 episodes of 100 steps
        >>> td.shape, bool(td["next", "done"][:, -1].all()), int(td["next", "inner_done"].sum())
        (torch.Size([4, 300]), True, 12)
    """

    #: TorchRL's partial-step mask ("_step") is honoured: a skipped sub-env does not move
    honours_partial_steps = True

    batch_locked = True

    def __init__(self, num_envs: int = 1, *, variant: str = "varibad", reward: str = "sparse",
                 horizon: int | None = None, episodes_per_trial: int | None = None,
                 goals: torch.Tensor | None = None, split: str = "train", start: str = "origin",
                 expose_task: bool = False, goal_radius: float = GOAL_RADIUS, device=None,
                 seed: int | None = None):
        if variant not in POINT_ROBOT_VARIANTS:
            raise ValueError(f"variant must be one of {tuple(POINT_ROBOT_VARIANTS)}, got {variant!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        if start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {start!r}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if isinstance(goal_radius, bool) or not isinstance(goal_radius, (int, float)) or not goal_radius > 0 \
                or not math.isfinite(goal_radius):
            raise ValueError(f"goal_radius must be a finite number > 0, got {goal_radius!r}")
        self.goal_radius = float(goal_radius)
        spec = POINT_ROBOT_VARIANTS[variant]
        num_envs = _positive_int("num_envs", num_envs)
        self.variant, self.reward_kind, self.start, self.expose_task = variant, reward, start, expose_task
        self.horizon = _positive_int("horizon", spec["horizon"] if horizon is None else horizon)
        self.episodes_per_trial = _positive_int(
            "episodes_per_trial", spec["episodes_per_trial"] if episodes_per_trial is None else episodes_per_trial)
        self.sparse_inside = spec["sparse_inside"]
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        dev = self.device
        if goals is None and spec["goal_set"] is not None:
            goals = semicircle_goals(spec["goal_set"])
        self.goal_list = None
        if goals is not None:
            goals = torch.as_tensor(goals, dtype=torch.float32)
            if goals.ndim != 2 or goals.shape[-1] != 2 or goals.shape[0] < 1:
                raise ValueError(f"goals must be a [G, 2] tensor of goal positions, got shape "
                                 f"{tuple(goals.shape)}")
            if not bool(torch.isfinite(goals).all()):
                raise ValueError("goals must be finite")
            test = torch.arange(goals.shape[0]) % 5 == 4
            keep = {"train": ~test, "test": test, "all": torch.ones_like(test)}[split]
            if not bool(keep.any()):
                raise ValueError(f"split={split!r} of {goals.shape[0]} goal(s) is empty (every fifth goal is a "
                                 f"test goal)")
            self.goal_list = goals[keep].to(dev)
        self.split = split if self.goal_list is not None else None
        self._gen = torch.Generator(device=dev)
        self._state = torch.zeros(num_envs, 2, device=dev)
        self._goal = torch.zeros(num_envs, 2, device=dev)
        self._t = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self._episode = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self._low = torch.tensor(UNIFORM_START_LOW, device=dev)
        self._high = torch.tensor(UNIFORM_START_HIGH, device=dev)
        self._make_specs()
        self._set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_specs(self):
        N, dev = self.batch_size[0], self.device
        flag = Categorical(2, shape=(N, 1), dtype=torch.bool, device=dev)
        obs = Composite(
            observation=Unbounded(shape=(N, 2), dtype=torch.float32, device=dev),
            final_observation=Unbounded(shape=(N, 2), dtype=torch.float32, device=dev),
            inner_done=flag.clone(),
            episode=Categorical(self.episodes_per_trial, shape=(N,), dtype=torch.long, device=dev),
            shape=(N,), device=dev,
        )
        # the dense reward rides along as an observation entry: one reward key keeps TorchRL's
        # collectors and losses unambiguous
        obs["dense_reward"] = Unbounded(shape=(N, 1), dtype=torch.float32, device=dev)
        if self.expose_task:
            obs["task"] = Unbounded(shape=(N, 2), dtype=torch.float32, device=dev)
        self.observation_spec = obs
        self.action_spec = Bounded(-1.0, 1.0, shape=(N, 2), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(N, 1), dtype=torch.float32, device=dev)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(),
                                   shape=(N,), device=dev)

    # ------------------------------------------------------------------ tasks
    def sample_goals(self, n: int) -> torch.Tensor:
        """``n`` goals from the env's task distribution (its goal list, or angle ``U[0, π]``): ``[n, 2]``."""
        if self.goal_list is not None:
            idx = torch.randint(self.goal_list.shape[0], (n,), generator=self._gen, device=self.device)
            return self.goal_list[idx]
        angle = math.pi * torch.rand(n, generator=self._gen, device=self.device)
        return torch.stack([angle.cos(), angle.sin()], -1)

    def set_tasks(self, goals: torch.Tensor, env_ids: torch.Tensor | None = None) -> None:
        """Put the sub-envs ``env_ids`` (default: all) on ``goals`` ``[n, 2]`` until their next trial starts
        (call it after a reset; the observation ``task`` shows the new goal from the next step on)."""
        ids = _env_ids(env_ids, self.batch_size[0], self.device)
        goals = self._check_goals(goals, ids.numel())
        self._goal[ids] = goals

    def _check_goals(self, goals, n: int) -> torch.Tensor:
        goals = torch.as_tensor(goals, dtype=torch.float32, device=self.device)
        if goals.shape != (n, 2):
            raise ValueError(f"task: expected goals of shape ({n}, 2), got {tuple(goals.shape)}")
        if not bool(torch.isfinite(goals).all()):
            raise ValueError("task: goals must be finite")
        return goals

    def current_tasks(self) -> torch.Tensor:
        """The sub-envs' goals ``[N, 2]`` (privileged)."""
        return self._goal.clone()

    def reward_function(self, task: torch.Tensor, state: torch.Tensor, action: torch.Tensor,
                        next_state: torch.Tensor, reward: str | None = None) -> torch.Tensor:
        """The reward of ``(s, a, s′)`` under goal ``task`` (all batched, ``[..., 2]``): what :meth:`step`
        returns (``reward=None``: this env's kind; ``"dense"`` / ``"sparse"``). ``[..., 1]``."""
        return point_robot_reward(task, next_state, reward=reward or self.reward_kind,
                                  sparse_inside=self.sparse_inside, goal_radius=self.goal_radius)

    def rng_state(self) -> dict:
        return {"gen": self._gen.get_state()}

    def set_rng_state(self, state: dict) -> None:
        if "gen" not in state:
            raise ValueError("rng state lacks 'gen'; expected the dict of PointRobotEnv.rng_state()")
        self._gen.set_state(state["gen"])

    # ------------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._gen.manual_seed(seed)

    def _starts(self, n: int) -> torch.Tensor:
        if self.start == "origin":
            return torch.zeros(n, 2, device=self.device)
        u = torch.rand(n, 2, generator=self._gen, device=self.device)
        return self._low + u * (self._high - self._low)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        N, dev = self.batch_size[0], self.device
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        idx = torch.arange(N, device=dev) if mask is None else mask.reshape(N).nonzero().squeeze(-1)
        n = idx.numel()
        if n:
            self._goal[idx] = self.sample_goals(n)
            self._state[idx] = self._starts(n)
            self._t[idx] = 0
            self._episode[idx] = 0
        false = torch.zeros(N, 1, dtype=torch.bool, device=dev)
        out = {"observation": self._state.clone(), "final_observation": self._state.clone(),
               "inner_done": false.clone(), "episode": self._episode.clone(),
               "dense_reward": torch.zeros(N, 1, device=dev),
               "done": false.clone(), "terminated": false.clone(), "truncated": false}
        if self.expose_task:
            out["task"] = self._goal.clone()
        return TensorDict(out, batch_size=self.batch_size, device=dev)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        N = self.batch_size[0]
        action = tensordict.get("action")
        if action.shape[-1] != 2 or not bool(torch.isfinite(action).all()):
            raise ValueError(f"PointRobotEnv: actions must be finite [N, 2] moves, got shape {tuple(action.shape)}"
                             + ("" if action.shape[-1] != 2 else " with non-finite entries"))
        s_next = self._state + STEP_SCALE * action.reshape(N, 2).to(self._state.dtype).clamp(-1.0, 1.0)
        active = partial_step_mask(tensordict, N, self.device)
        if active is not None:  # a skipped sub-env stays where it is
            s_next = torch.where(active.unsqueeze(-1), s_next, self._state)
        reward = point_robot_reward(self._goal, s_next, reward=self.reward_kind, sparse_inside=self.sparse_inside,
                                    goal_radius=self.goal_radius)
        dense = point_robot_reward(self._goal, s_next, reward="dense")
        t = self._t + (1 if active is None else active.long())
        inner_end = t >= self.horizon
        if active is not None:
            inner_end = inner_end & active
        last = self._episode == self.episodes_per_trial - 1
        trial_end = inner_end & last
        restart = inner_end & ~last
        # (no host sync: the restart positions are drawn for every sub-env and kept where restarting)
        state = torch.where(restart.unsqueeze(-1), self._starts(N), s_next)
        self._state = state
        self._t = torch.where(inner_end, 0, t)
        self._episode = self._episode + restart.long()
        out = {"observation": state.clone(), "final_observation": s_next, "inner_done": inner_end.unsqueeze(-1),
               "episode": self._episode.clone(), "reward": reward, "dense_reward": dense,
               "done": trial_end.unsqueeze(-1), "terminated": torch.zeros_like(trial_end).unsqueeze(-1),
               "truncated": trial_end.unsqueeze(-1)}
        if self.expose_task:
            out["task"] = self._goal.clone()
        if active is not None:
            skip_rows(out, tensordict, active)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)
