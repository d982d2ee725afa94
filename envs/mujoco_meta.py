"""MuJoCo meta-tasks: task families over gymnasium 1.x's v5 models, stepped through the ``mujoco`` bindings.

A task family (:class:`MetaTask`) defines what the reference implementations of variBAD, BOReL and PEARL
define for it: the model, the control step, the task distribution, the observation, and the reward and
termination as functions of ``(task, s, a, s′)``, batched over torch tensors. Two envs use the same
definitions:

- :class:`MujocoMetaEnv`: a TorchRL env of ``N`` sub-envs with their own tasks, all stepped together by
  MuJoCo's multi-threaded ``mujoco.rollout`` (one call per step, no Python loop over sub-envs), with the
  trial semantics of the other brl envs (``k`` inner episodes of ``H`` steps on one task, in-step inner
  resets flagged by ``inner_done``, trial-level ``done``);
- :class:`MujocoMetaGymEnv`: one gymnasium env (ids ``brl/HalfCheetahVel-v0``, ...), task given to
  ``reset(options={"task": ...})`` or drawn from the env's seeded generator.

Task families: :class:`HalfCheetahVel` (Finn et al. 2017; variBAD, BOReL, PEARL) and
:class:`HalfCheetahDir`.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["MetaTask", "HalfCheetahVel", "HalfCheetahDir", "META_TASKS", "MujocoMetaEnv", "MujocoMetaGymEnv",
           "make_meta_task", "MUJOCO_GYM_IDS"]

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _asset(name: str) -> Path:
    import gymnasium.envs.mujoco as gm

    path = Path(os.path.dirname(gm.__file__)) / "assets" / name
    if not path.is_file():
        raise FileNotFoundError(f"MuJoCo model {name!r} not found at {path} (gymnasium[mujoco] installs it)")
    return path


class MetaTask:
    """One task family. Subclasses set the class attributes and implement the batched maths.

    Attributes:
        xml: the gymnasium asset's file name; ``frame_skip``: MuJoCo steps per control step.
        horizon, episodes_per_trial: the references' inner episode length and episodes per trial.
        task_dim, obs_dim: sizes of a task vector and of an observation.
        reset_noise: qpos ``+ U(−c, c)``, qvel ``+ c·N(0, 1)`` at every (inner) episode start.
    """

    name = "meta_task"
    xml = ""
    frame_skip = 5
    horizon = 200
    episodes_per_trial = 2
    task_dim = 1
    obs_dim = 0
    reset_noise = 0.1

    def model(self) -> mujoco.MjModel:
        """The compiled gymnasium asset (the family reads what its observation needs from it)."""
        return mujoco.MjModel.from_xml_path(str(_asset(self.xml)))

    def sample_tasks(self, n: int, generator: torch.Generator) -> torch.Tensor:
        raise NotImplementedError

    def check_tasks(self, tasks: torch.Tensor) -> torch.Tensor:
        """``tasks`` as float32 ``[n, task_dim]``, refused (``ValueError``) outside the family's support."""
        tasks = torch.as_tensor(tasks, dtype=torch.float32)
        if tasks.ndim == 1 and self.task_dim == 1:
            tasks = tasks.unsqueeze(-1)
        if tasks.ndim != 2 or tasks.shape[-1] != self.task_dim:
            raise ValueError(f"{self.name}: a task is a vector of {self.task_dim} number(s); got tasks of shape "
                             f"{tuple(tasks.shape)}")
        if not bool(torch.isfinite(tasks).all()):
            raise ValueError(f"{self.name}: tasks must be finite")
        return tasks

    def observe(self, qpos: torch.Tensor, qvel: torch.Tensor) -> torch.Tensor:
        """The observation ``[..., obs_dim]`` of physics states ``qpos [..., nq]``, ``qvel [..., nv]``."""
        raise NotImplementedError

    def reward(self, task: torch.Tensor, obs: torch.Tensor, action: torch.Tensor,
               next_obs: torch.Tensor) -> torch.Tensor:
        """``[..., 1]`` reward of ``(s, a, s′)`` under ``task`` (batched): what ``step()`` returns."""
        raise NotImplementedError

    def terminated(self, next_obs: torch.Tensor) -> torch.Tensor:
        """``[..., 1]`` bool: the inner episode ends early in ``s′`` (none of the cheetah tasks do)."""
        return torch.zeros(*next_obs.shape[:-1], 1, dtype=torch.bool, device=next_obs.device)


class _HalfCheetah(MetaTask):
    """HalfCheetah-v5's model, frame skip 5 (control step 0.05 s), 200-step episodes, 2 per trial.

    Differences from gymnasium's ``HalfCheetah-v5``, as the references define the meta-tasks: the
    observation appends the torso's position (``qpos[1:]``, ``qvel``, torso ``xpos``: 20-D; v5 has 17-D
    without it); the control cost weight is 0.05 (v5: 0.1); the forward term is the task's (below). The
    forward velocity is ``(x′ − x) / dt`` with ``x`` the torso's x position (``qpos[0]``), as in v5, so the
    reward is a function of ``(task, s, a, s′)`` on observations alone. The torso's position is that of
    the state reached (``(qpos[0], 0, 0.7 + qpos[1])``: the torso sits on the root's slide joints); the
    references read MuJoCo's ``xpos``, which ``mj_step`` leaves at the last substep's start (0.01 s
    earlier) — their observation lags there by one substep, their reward (from ``qpos``) does not.
    """

    xml = "half_cheetah.xml"
    frame_skip = 5
    obs_dim = 20
    ctrl_cost = 0.05
    dt = 0.05  # frame_skip x the model's 0.01 s timestep (checked when an env is built)
    torso_z = 0.7  # the torso body's height above the root slide joints (checked when an env is built)

    def model(self):
        model = super().model()
        if not math.isclose(float(model.body("torso").pos[2]), self.torso_z) or model.nq != 9:
            raise ValueError(f"{self.name}: {self.xml} is not the HalfCheetah model this task expects")
        return model

    def observe(self, qpos, qvel):
        torso = torch.stack([qpos[..., 0], torch.zeros_like(qpos[..., 0]), qpos[..., 1] + self.torso_z], -1)
        return torch.cat([qpos[..., 1:], qvel, torso], -1)

    def velocity(self, obs, next_obs):
        return (next_obs[..., 17:18] - obs[..., 17:18]) / self.dt

    def control_cost(self, action):
        return self.ctrl_cost * action.square().sum(-1, keepdim=True)


class HalfCheetahVel(_HalfCheetah):
    """HalfCheetahVel: run at a target velocity ``v* ~ U[0, 3]``; ``r = −|v_x − v*| − 0.05‖a‖²``, no
    termination (Finn et al. 2017; variBAD's and BOReL's cheetah-vel). Task: ``[v*]``.
    """

    name = "cheetah_vel"
    low, high = 0.0, 3.0

    def sample_tasks(self, n, generator):
        return self.low + (self.high - self.low) * torch.rand(n, 1, generator=generator)

    def check_tasks(self, tasks):
        tasks = super().check_tasks(tasks)
        if bool((tasks < 0).any()):
            raise ValueError(f"{self.name}: a target velocity must be >= 0 (the references draw U[0, 3]), got "
                             f"{tasks.min().item():g}")
        return tasks

    def reward(self, task, obs, action, next_obs):
        return -(self.velocity(obs, next_obs) - task).abs() - self.control_cost(action)


class HalfCheetahDir(_HalfCheetah):
    """HalfCheetahDir: run forward (``d = +1``) or backward (``d = −1``), each with probability 1/2;
    ``r = d·v_x − 0.05‖a‖²``, no termination (Finn et al. 2017). Task: ``[d]``."""

    name = "cheetah_dir"

    def sample_tasks(self, n, generator):
        return torch.randint(0, 2, (n, 1), generator=generator).float() * 2 - 1

    def check_tasks(self, tasks):
        tasks = super().check_tasks(tasks)
        if not bool(((tasks == 1) | (tasks == -1)).all()):
            raise ValueError(f"{self.name}: a direction is +1 or -1, got {tasks.flatten()[:8].tolist()}")
        return tasks

    def reward(self, task, obs, action, next_obs):
        return task * self.velocity(obs, next_obs) - self.control_cost(action)


META_TASKS = {cls.name: cls for cls in (HalfCheetahVel, HalfCheetahDir)}
#: gymnasium id -> task family name
MUJOCO_GYM_IDS = {"brl/HalfCheetahVel-v0": "cheetah_vel", "brl/HalfCheetahDir-v0": "cheetah_dir"}


def make_meta_task(name: str | MetaTask) -> MetaTask:
    """A task family by name (``META_TASKS``) or as given."""
    if isinstance(name, MetaTask):
        return name
    if name not in META_TASKS:
        raise ValueError(f"unknown MuJoCo meta-task {name!r}; available: {', '.join(META_TASKS)}")
    return META_TASKS[name]()


class _Physics:
    """Layout of MuJoCo's full physics state (time, qpos, qvel, act, ...) for one model, and fresh starts."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.size = mujoco.mj_stateSize(model, _STATE)
        data = mujoco.MjData(model)
        self.init_qpos, self.init_qvel = data.qpos.copy(), data.qvel.copy()
        # find qpos / qvel in the state vector by writing marked values and reading the state back
        data.qpos[:] = np.arange(1, model.nq + 1) * 1e3
        data.qvel[:] = -np.arange(1, model.nv + 1) * 1e3
        state = np.empty(self.size)
        mujoco.mj_getState(model, data, state, _STATE)
        self.qpos = int(np.flatnonzero(state == 1e3)[0])
        self.qvel = int(np.flatnonzero(state == -1e3)[0])
        if not (np.array_equal(state[self.qpos:self.qpos + model.nq], data.qpos)
                and np.array_equal(state[self.qvel:self.qvel + model.nv], data.qvel)):  # pragma: no cover
            raise RuntimeError("unexpected MuJoCo state layout")
        mujoco.mj_resetData(model, data)
        self.blank = np.empty(self.size)
        mujoco.mj_getState(model, data, self.blank, _STATE)

    def starts(self, n: int, noise: float, rng: np.random.Generator) -> np.ndarray:
        m = self.model
        state = np.repeat(self.blank[None], n, 0)
        state[:, self.qpos:self.qpos + m.nq] = self.init_qpos + rng.uniform(-noise, noise, (n, m.nq))
        state[:, self.qvel:self.qvel + m.nv] = self.init_qvel + noise * rng.standard_normal((n, m.nv))
        return state

    def split(self, state: np.ndarray):
        m = self.model
        return state[..., self.qpos:self.qpos + m.nq], state[..., self.qvel:self.qvel + m.nv]



class MujocoMetaEnv(EnvBase):
    """``N`` MuJoCo sub-envs of one task family, each on its own task, stepped together by
    ``mujoco.rollout`` on ``num_threads`` threads; a TorchRL env with trial semantics.

    Args:
        task: a :class:`MetaTask` or its name (``"cheetah_vel"``, ``"cheetah_dir"``).
        num_envs: sub-envs ``N``.
        horizon, episodes_per_trial: override the family's ``H`` (200) and ``k`` (2).
        task_list: ``[G, task_dim]`` a fixed task list to draw each trial's task from uniformly
            (BOReL's and PEARL's train / test tasks); default: the family's distribution.
        expose_task: add the privileged ``"task"`` observation, for oracles only.
        num_threads: MuJoCo's rollout threads (default: ``min(N, cpu count)``).
        device: where the tensordicts live (the physics runs on the CPU); ``seed``: the env's generator.

    Keys written at each step (under ``"next"``): ``observation``, ``final_observation`` (the state
    reached, before an inner episode's in-step reset), ``inner_done``, ``episode``, ``reward``,
    ``done`` / ``terminated`` / ``truncated`` (end of the trial), and ``task`` if exposed.
    :meth:`reward_function` recomputes ``reward`` from ``(task, s, a, s′)``.

    Each step starts MuJoCo's solver without the previous step's warm start (``mujoco.rollout`` starts
    from the given physics state); the results differ from a continuously stepped ``MjData`` only within
    the constraint solver's tolerance.

    Examples:
        >>> from brl_envs import MujocoMetaEnv
        >>> env = MujocoMetaEnv("cheetah_vel", num_envs=4, horizon=10, seed=0)
        >>> td = env.rollout(20)    # one trial: 2 episodes of 10 steps
        >>> td["next", "observation"].shape, int(td["next", "inner_done"].sum())
        (torch.Size([4, 20, 20]), 8)
        >>> env.close()
    """

    batch_locked = True

    def __init__(self, task: str | MetaTask = "cheetah_vel", num_envs: int = 1, *, horizon: int | None = None,
                 episodes_per_trial: int | None = None, task_list: torch.Tensor | None = None,
                 expose_task: bool = False, num_threads: int | None = None, device=None,
                 seed: int | None = None):
        self.task = make_meta_task(task)
        for name, value in (("num_envs", num_envs), ("horizon", horizon), ("episodes_per_trial", episodes_per_trial),
                            ("num_threads", num_threads)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value <= 0):
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.horizon = horizon or self.task.horizon
        self.episodes_per_trial = episodes_per_trial or self.task.episodes_per_trial
        self.expose_task = expose_task
        self.task_list = None if task_list is None else self.task.check_tasks(task_list)
        model = self.task.model()
        if not math.isclose(model.opt.timestep * self.task.frame_skip, getattr(self.task, "dt", math.nan)) \
                and hasattr(self.task, "dt"):
            raise ValueError(f"{self.task.name}: model timestep {model.opt.timestep} x frame skip "
                             f"{self.task.frame_skip} != dt {self.task.dt}")
        self._physics = _Physics(model)
        self._models = [model] * num_envs
        n_threads = num_threads or max(1, min(num_envs, os.cpu_count() or 1))
        self._datas = [mujoco.MjData(model) for _ in range(n_threads)]
        from mujoco import rollout

        self._runner = rollout.Rollout(nthread=n_threads if n_threads > 1 else 0)
        self._gen = torch.Generator()
        self._rng = np.random.default_rng(0)
        N = num_envs
        self._state = np.repeat(self._physics.blank[None], N, 0)
        self._obs = torch.zeros(N, self.task.obs_dim)
        self._tasks = torch.zeros(N, self.task.task_dim)
        self._t = torch.zeros(N, dtype=torch.long)
        self._episode = torch.zeros(N, dtype=torch.long)
        self._control = np.zeros((N, self.task.frame_skip, model.nu))
        self._make_specs(model)
        self._set_seed(seed)

    def _make_specs(self, model):
        N, dev = self.batch_size[0], self.device
        flag = Categorical(2, shape=(N, 1), dtype=torch.bool, device=dev)
        obs = Composite(
            observation=Unbounded(shape=(N, self.task.obs_dim), dtype=torch.float32, device=dev),
            final_observation=Unbounded(shape=(N, self.task.obs_dim), dtype=torch.float32, device=dev),
            inner_done=flag.clone(),
            episode=Categorical(self.episodes_per_trial, shape=(N,), dtype=torch.long, device=dev),
            shape=(N,), device=dev,
        )
        if self.expose_task:
            obs["task"] = Unbounded(shape=(N, self.task.task_dim), dtype=torch.float32, device=dev)
        self.observation_spec = obs
        low = torch.as_tensor(model.actuator_ctrlrange[:, 0], dtype=torch.float32)
        high = torch.as_tensor(model.actuator_ctrlrange[:, 1], dtype=torch.float32)
        self.action_spec = Bounded(low.expand(N, -1), high.expand(N, -1), shape=(N, model.nu),
                                   dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(N, 1), dtype=torch.float32, device=dev)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(),
                                   shape=(N,), device=dev)

    # ------------------------------------------------------------------ tasks
    def sample_tasks(self, n: int) -> torch.Tensor:
        """``n`` tasks from the env's task list (uniformly) or the family's distribution."""
        if self.task_list is not None:
            return self.task_list[torch.randint(self.task_list.shape[0], (n,), generator=self._gen)]
        return self.task.sample_tasks(n, self._gen)

    def set_tasks(self, tasks: torch.Tensor, env_ids: torch.Tensor | None = None) -> None:
        """Put the sub-envs ``env_ids`` (default: all) on ``tasks`` until their next trial starts."""
        ids = torch.arange(self.batch_size[0]) if env_ids is None else torch.as_tensor(env_ids).long().reshape(-1)
        tasks = self.task.check_tasks(torch.as_tensor(tasks).cpu())
        if tasks.shape[0] != ids.numel():
            raise ValueError(f"set_tasks: {ids.numel()} sub-envs but {tasks.shape[0]} tasks")
        self._tasks[ids] = tasks

    def current_tasks(self) -> torch.Tensor:
        """The sub-envs' tasks ``[N, task_dim]`` (privileged)."""
        return self._tasks.to(self.device)

    def reward_function(self, task, obs, action, next_obs) -> torch.Tensor:
        """``[..., 1]``: the reward of ``(s, a, s′)`` under ``task``, what :meth:`step` returns."""
        return self.task.reward(task, obs, action, next_obs)

    # ------------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._gen.manual_seed(seed)
        self._rng = np.random.default_rng(seed)

    def _fresh(self, n: int) -> tuple[np.ndarray, torch.Tensor]:
        state = self._physics.starts(n, self.task.reset_noise, self._rng)
        qpos, qvel = self._physics.split(state)
        return state, self.task.observe(torch.from_numpy(qpos), torch.from_numpy(qvel)).float()

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        N = self.batch_size[0]
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        idx = torch.arange(N) if mask is None else mask.reshape(N).cpu().nonzero().squeeze(-1)
        n = idx.numel()
        if n:
            self._tasks[idx] = self.sample_tasks(n)
            state, obs = self._fresh(n)
            self._state[idx.numpy()] = state
            self._obs[idx] = obs
            self._t[idx] = 0
            self._episode[idx] = 0
        false = torch.zeros(N, 1, dtype=torch.bool)
        out = {"observation": self._obs.clone(), "final_observation": self._obs.clone(),
               "inner_done": false.clone(), "episode": self._episode.clone(),
               "done": false.clone(), "terminated": false.clone(), "truncated": false}
        if self.expose_task:
            out["task"] = self._tasks.clone()
        return TensorDict(out, batch_size=self.batch_size).to(self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        N = self.batch_size[0]
        action = tensordict.get("action").detach().to("cpu", torch.float32)
        if action.shape != (N, self._control.shape[-1]) or not bool(torch.isfinite(action).all()):
            raise ValueError(f"MujocoMetaEnv: actions must be finite [{N}, {self._control.shape[-1]}], got "
                             f"shape {tuple(action.shape)}")
        self._control[:] = action.numpy()[:, None, :]
        states, _ = self._runner.rollout(self._models, self._datas, self._state, self._control)
        s_next = states[:, -1]
        qpos, qvel = self._physics.split(s_next)
        next_obs = self.task.observe(torch.from_numpy(qpos), torch.from_numpy(qvel)).float()
        reward = self.task.reward(self._tasks, self._obs, action, next_obs)
        term = self.task.terminated(next_obs).squeeze(-1)
        t = self._t + 1
        inner_end = term | (t >= self.horizon)
        last = self._episode == self.episodes_per_trial - 1
        trial_end = inner_end & last
        restart = inner_end & ~last
        obs = next_obs.clone()
        self._state = s_next.copy()
        if bool(restart.any()):  # new starts for the sub-envs whose inner episode ended (rare)
            ids = restart.nonzero().squeeze(-1)
            state, fresh = self._fresh(ids.numel())
            self._state[ids.numpy()] = state
            obs[ids] = fresh
        self._obs = obs
        self._t = torch.where(inner_end, 0, t)
        self._episode = self._episode + restart.long()
        out = {"observation": obs.clone(), "final_observation": next_obs, "inner_done": inner_end.unsqueeze(-1),
               "episode": self._episode.clone(), "reward": reward,
               "done": trial_end.unsqueeze(-1), "terminated": (trial_end & term).unsqueeze(-1),
               "truncated": (trial_end & ~term).unsqueeze(-1)}
        if self.expose_task:
            out["task"] = self._tasks.clone()
        return TensorDict(out, batch_size=self.batch_size).to(self.device)

    def close(self, *, raise_if_closed: bool = True):
        runner = getattr(self, "_runner", None)
        if runner is not None:
            runner.close()
            self._runner = None
        return super().close(raise_if_closed=raise_if_closed) if "raise_if_closed" in \
            EnvBase.close.__code__.co_varnames else super().close()


class MujocoMetaGymEnv(gym.Env):
    """One MuJoCo meta-task as a gymnasium env (ids ``brl/HalfCheetahVel-v0``, ``brl/HalfCheetahDir-v0``).

    An episode here is one inner episode of the family (200 steps, ``truncated`` at its end; nothing
    terminates early for the cheetah tasks). The task is ``reset(options={"task": ...})``'s, else the
    previous one (``options={"resample": True}`` or the first reset draws one from the env's seeded
    generator, or from ``task_list``); ``info["task"]`` holds it. Same dynamics, observation and reward
    as :class:`MujocoMetaEnv` (a continuously stepped ``MjData``).

    Examples:
        >>> import gymnasium as gym, brl_envs
        >>> env = gym.make("brl/HalfCheetahVel-v0")
        >>> obs, info = env.reset(seed=0, options={"task": [1.5]})
        >>> obs.shape, info["task"].tolist()
        ((20,), [1.5])
    """

    metadata = {"render_modes": []}

    def __init__(self, task: str | MetaTask = "cheetah_vel", horizon: int | None = None,
                 task_list=None):
        self.task = make_meta_task(task)
        self.horizon = horizon or self.task.horizon
        self.model = self.task.model()
        self.data = mujoco.MjData(self.model)
        self._physics = _Physics(self.model)
        self.task_list = None if task_list is None else self.task.check_tasks(task_list)
        low = self.model.actuator_ctrlrange[:, 0].astype(np.float32)
        high = self.model.actuator_ctrlrange[:, 1].astype(np.float32)
        self.action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), dtype=np.float64)
        self._task = None
        self._t = 0

    def _observe(self) -> torch.Tensor:
        return self.task.observe(torch.from_numpy(self.data.qpos.copy()), torch.from_numpy(self.data.qvel.copy()))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"task", "resample"}
        if unknown:
            raise ValueError(f"reset options: unknown {sorted(unknown)}; allowed: task, resample")
        if options.get("task") is not None:
            self._task = self.task.check_tasks(torch.as_tensor(options["task"], dtype=torch.float32).reshape(1, -1))
        elif self._task is None or options.get("resample"):
            gen = torch.Generator().manual_seed(int(self.np_random.integers(2**62)))
            if self.task_list is not None:
                self._task = self.task_list[torch.randint(self.task_list.shape[0], (1,), generator=gen)]
            else:
                self._task = self.task.sample_tasks(1, gen)
        state = self._physics.starts(1, self.task.reset_noise, self.np_random)[0]
        mujoco.mj_resetData(self.model, self.data)  # also the solver's warm start: a seeded reset repeats
        mujoco.mj_setState(self.model, self.data, state, _STATE)
        self._t = 0
        self._obs = self._observe()
        return self._obs.numpy().astype(np.float64), {"task": self._task[0].numpy().astype(np.float64)}

    def step(self, action):
        if self._task is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(self.model.nu)
        if not np.isfinite(action).all():
            raise ValueError(f"action must be finite, got {action.tolist()}")
        self.data.ctrl[:] = action
        mujoco.mj_step(self.model, self.data, nstep=self.task.frame_skip)
        obs = self._observe()
        a = torch.from_numpy(action).float().reshape(1, -1)
        reward = float(self.task.reward(self._task, self._obs.reshape(1, -1).float(), a,
                                        obs.reshape(1, -1).float()))
        terminated = bool(self.task.terminated(obs.reshape(1, -1)).item())
        self._t += 1
        self._obs = obs
        truncated = self._t >= self.horizon and not terminated
        return obs.numpy().astype(np.float64), reward, terminated, truncated, \
            {"task": self._task[0].numpy().astype(np.float64)}
