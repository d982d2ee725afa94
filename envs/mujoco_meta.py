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

Task families: :class:`HalfCheetahVel` (Finn et al. 2017; variBAD, BOReL, PEARL), :class:`HalfCheetahDir`,
:class:`AntDir` (forward / backward) and :class:`AntDirReference` (variBAD's ±1-radian headings),
:class:`AntGoal` (PEARL), :class:`AntSemicircle` / :class:`AntSemicircleSparse` (BOReL).
"""
from __future__ import annotations

import copy
import math
import os
import warnings
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from .partial_steps import partial_step_mask, skip_rows
from .tabular_env import _env_ids, _positive_int

__all__ = ["MetaTask", "HalfCheetahVel", "HalfCheetahDir", "META_TASKS", "MujocoMetaEnv", "MujocoMetaGymEnv",
           "make_meta_task", "MUJOCO_GYM_IDS"]

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
_CTRL = mujoco.mjtState.mjSTATE_CTRL.value


def _asset(name: str) -> Path:
    import gymnasium.envs.mujoco as gm

    path = Path(os.path.dirname(gm.__file__)) / "assets" / name
    if not path.is_file():
        raise FileNotFoundError(f"MuJoCo model {name!r} not found at {path} (gymnasium[mujoco] installs it)")
    return path


def _sum_last(x: torch.Tensor) -> torch.Tensor:
    """``x[..., :1] + x[..., 1:2] + …``: a sum over the last dim (kept) added left to right in float32, the
    order :func:`_sum_last_np` adds in (``torch.sum`` and ``numpy.sum`` each pick their own order for a few
    elements, so their float32 results differ in the last bit), for the rewards the env steps in numpy."""
    total = x[..., 0:1]
    for j in range(1, x.shape[-1]):
        total = total + x[..., j:j + 1]
    return total


def _sum_last_np(x: np.ndarray) -> np.ndarray:
    """:func:`_sum_last` in numpy: a cumulative sum is a left-to-right float32 fold (torch's CPU cumsum
    accumulates in float64, hence the explicit fold on the torch side)."""
    return np.cumsum(x, axis=-1)[..., -1:]


class MetaTask:
    """One task family. Subclasses set the class attributes and implement the batched maths.

    Attributes:
        xml: the gymnasium asset's file name; ``frame_skip``: MuJoCo steps per control step.
        horizon, episodes_per_trial: the references' inner episode length and episodes per trial.
        task_dim, obs_dim: sizes of a task vector and of an observation.
        reset_noise: qpos ``+ U(−c, c)``, qvel ``+ c·N(0, 1)`` (``velocity_noise="normal"``: HalfCheetah,
            Ant) or ``+ U(−c, c)`` (``"uniform"``: Hopper, Walker2d) at every (inner) episode start, as
            gymnasium's v5 envs and the references draw them.
    """

    name = "meta_task"
    xml = ""
    frame_skip = 5
    horizon = 200
    episodes_per_trial = 2
    task_dim = 1
    obs_dim = 0
    reset_noise = 0.1
    velocity_noise = "normal"
    #: the task distribution's parameters a family takes at construction (class attributes hold defaults)
    parameters: tuple[str, ...] = ()

    def __init__(self, *, xml_file: str | os.PathLike | None = None, **parameters):
        """``xml_file``: a model file to load instead of gymnasium's asset (it must be the same robot);
        ``parameters``: the family's task-distribution parameters (``HalfCheetahVel(low=0.5, high=2.0)``),
        each checked here (``ValueError`` naming it)."""
        for key, value in parameters.items():
            if key not in self.parameters:
                allowed = ", ".join(self.parameters) or "none"
                raise ValueError(f"{self.name}: unknown task parameter {key!r}; this family takes: {allowed}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{self.name}: task parameter {key} must be a finite number, got {value!r}")
            setattr(self, key, float(value))
        self.check_parameters()
        self.xml_file = None
        if xml_file is not None:
            path = Path(xml_file)
            if not path.is_file():
                raise FileNotFoundError(f"{self.name}: xml_file {str(path)!r}: no such MuJoCo model file")
            self.xml_file = path

    def check_parameters(self) -> None:
        """Refuse (``ValueError``) task-distribution parameters outside what the family allows."""

    def model_file(self) -> Path:
        """The model file the family loads: ``xml_file``, else gymnasium's asset."""
        return self.xml_file or _asset(self.xml)

    def model(self) -> mujoco.MjModel:
        """The compiled model (gymnasium's asset, or ``xml_file``). MuJoCo's compiler warnings
        (HalfCheetah's deprecated ``settotalmass``) become Python ``RuntimeWarning``s instead of lines in a
        ``MUJOCO_LOG.TXT`` written into the working directory."""
        path = self.model_file()
        previous = mujoco.get_mju_user_warning()
        mujoco.set_mju_user_warning(lambda msg: warnings.warn(f"MuJoCo ({path.name}): {msg}", RuntimeWarning,
                                                              stacklevel=2))
        try:
            return mujoco.MjModel.from_xml_path(str(path))
        except ValueError as err:  # MuJoCo's XML parse / compile errors
            raise ValueError(f"{self.name}: the model file {str(path)!r} does not load: {err}") from None
        finally:
            mujoco.set_mju_user_warning(previous)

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

    def observe(self, qpos: torch.Tensor, qvel: torch.Tensor,
                cfrc_ext: torch.Tensor | None = None) -> torch.Tensor:
        """The observation ``[..., obs_dim]`` of physics states ``qpos [..., nq]``, ``qvel [..., nv]`` (and,
        for the families that need them, the contact forces ``cfrc_ext [..., nbody, 6]``)."""
        raise NotImplementedError

    #: size of the per-state quantities the reward needs beyond the observation (0: none); see :meth:`info`
    info_dim = 0
    #: the info needs MuJoCo's contact forces (``cfrc_ext``) at the state reached
    needs_contacts = False
    #: the task sets the physics: each sub-env steps its own copy of the model (see :meth:`apply`)
    per_env_physics = False

    def apply(self, model: mujoco.MjModel, base: mujoco.MjModel, task: torch.Tensor) -> None:
        """Write ``task``'s physics into ``model`` (families with ``per_env_physics``)."""

    def info(self, qpos: torch.Tensor, qvel: torch.Tensor, cfrc_ext: torch.Tensor | None) -> torch.Tensor:
        """``[..., info_dim]``: what the reward needs of a state beyond its observation (e.g. the torso's
        xy position when the observation leaves it out, the contact cost)."""
        return qpos.new_zeros(*qpos.shape[:-1], 0)

    def reward(self, task: torch.Tensor, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor,
               info: torch.Tensor | None = None, next_info: torch.Tensor | None = None) -> torch.Tensor:
        """``[..., 1]`` reward of ``(s, a, s′)`` under ``task`` (batched): what ``step()`` returns; ``info``
        / ``next_info``: :meth:`info` of ``s`` and ``s′`` for the families that need it."""
        raise NotImplementedError

    #: :meth:`reward`'s maths in numpy on float32 arrays ``(task, s, a, s′)`` (no info), for the families whose
    #: reward is elementwise arithmetic and small sums; the env steps with it only where it gives the torch
    #: reward's float32 values exactly (see :class:`_NumpyReward`). ``None``: the torch reward.
    reward_numpy = None

    def terminated(self, next_obs: torch.Tensor, next_info: torch.Tensor | None = None) -> torch.Tensor:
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
            raise ValueError(f"{self.name}: {self.xml_file or self.xml} is not the HalfCheetah model this task "
                             "expects")
        return model

    def observe(self, qpos, qvel, cfrc_ext=None):
        torso = torch.stack([qpos[..., 0], torch.zeros_like(qpos[..., 0]), qpos[..., 1] + self.torso_z], -1)
        return torch.cat([qpos[..., 1:], qvel, torso], -1)

    def velocity(self, obs, next_obs):
        return (next_obs[..., 17:18] - obs[..., 17:18]) / self.dt

    def control_cost(self, action):
        return self.ctrl_cost * _sum_last(action.square())

    def _velocity_np(self, obs, next_obs):
        return (next_obs[:, 17:18] - obs[:, 17:18]) / self.dt

    def _control_np(self, action):
        return self.ctrl_cost * _sum_last_np(np.square(action))


class HalfCheetahVel(_HalfCheetah):
    """HalfCheetahVel: run at a target velocity ``v* ~ U[0, 3]``; ``r = −|v_x − v*| − 0.05‖a‖²``, no
    termination (Finn et al. 2017; variBAD's and BOReL's cheetah-vel). Task: ``[v*]``.
    """

    name = "cheetah_vel"
    low, high = 0.0, 3.0
    parameters = ("low", "high")

    def check_parameters(self):
        if not 0.0 <= self.low < self.high:
            raise ValueError(f"{self.name}: the target velocity range needs 0 <= low < high, got "
                             f"low={self.low:g}, high={self.high:g}")

    def sample_tasks(self, n, generator):
        return self.low + (self.high - self.low) * torch.rand(n, 1, generator=generator)

    def check_tasks(self, tasks):
        tasks = super().check_tasks(tasks)
        if bool((tasks < 0).any()):
            raise ValueError(f"{self.name}: a target velocity must be >= 0 (the references draw U[0, 3]), got "
                             f"{tasks.min().item():g}")
        return tasks

    def reward(self, task, obs, action, next_obs, info=None, next_info=None):
        return -(self.velocity(obs, next_obs) - task).abs() - self.control_cost(action)

    def reward_numpy(self, task, obs, action, next_obs):
        return -np.abs(self._velocity_np(obs, next_obs) - task) - self._control_np(action)


class _Direction:
    """A task ``[±1]``, each sign with probability 1/2 (forward / backward)."""

    task_dim = 1

    def sample_tasks(self, n, generator):
        return torch.randint(0, 2, (n, 1), generator=generator).float() * 2 - 1

    def check_tasks(self, tasks):
        tasks = super().check_tasks(tasks)
        if not bool(((tasks == 1) | (tasks == -1)).all()):
            raise ValueError(f"{self.name}: a direction is +1 or -1, got {tasks.flatten()[:8].tolist()}")
        return tasks


class HalfCheetahDir(_Direction, _HalfCheetah):
    """HalfCheetahDir: run forward (``d = +1``) or backward (``d = −1``), each with probability 1/2;
    ``r = d·v_x − 0.05‖a‖²``, no termination (Finn et al. 2017). Task: ``[d]``."""

    name = "cheetah_dir"


    def reward(self, task, obs, action, next_obs, info=None, next_info=None):
        return task * self.velocity(obs, next_obs) - self.control_cost(action)

    def reward_numpy(self, task, obs, action, next_obs):
        return task * self._velocity_np(obs, next_obs) - self._control_np(action)


class _Ant(MetaTask):
    """Ant-v5's model (``ant.xml``), frame skip 5 (control step 0.05 s), 200-step episodes, 2 per trial;
    the torso rides a free joint, so its position is ``qpos[:3]``."""

    xml = "ant.xml"
    frame_skip = 5
    dt = 0.05

    def model(self):
        model = super().model()
        if model.nq != 15 or model.nu != 8:
            raise ValueError(f"{self.name}: {self.xml_file or self.xml} is not the Ant model this task expects")
        return model

    @staticmethod
    def contact_cost(cfrc_ext: torch.Tensor) -> torch.Tensor:
        """``0.5·10⁻³ ‖clip(cfrc_ext, −1, 1)‖²`` over every body's external contact force and torque."""
        return 0.5e-3 * cfrc_ext.clamp(-1.0, 1.0).square().flatten(-2).sum(-1, keepdim=True)


class AntSemicircle(_Ant):
    """BOReL's Ant semicircle: reach a goal ``g`` on the unit semicircle (angle ``U[0, π]``); dense reward
    ``−‖xy′ − g‖₁ − 0.1‖a‖²``, sparse ``1[‖xy′ − g‖ ≤ 0.2] − 0.1‖a‖²``; observation ``qpos, qvel``
    (29-D, xy included); no reset noise, no contact cost, no termination (Dorfman et al. 2021). Task ``g``.

    Differences from gymnasium's ``Ant-v5``: the observation keeps the xy position and leaves out the
    contact forces, the reward is the goal's (no healthy reward, no contact cost), nothing terminates,
    and episodes start exactly at the model's initial state."""

    name = "ant_semicircle"
    task_dim = 2
    obs_dim = 29
    reset_noise = 0.0
    sparse = False
    goal_radius = 0.2
    parameters = ("goal_radius",)

    def check_parameters(self):
        if not self.goal_radius > 0:
            raise ValueError(f"{self.name}: goal_radius must be > 0, got {self.goal_radius:g}")

    def sample_tasks(self, n, generator):
        angle = math.pi * torch.rand(n, generator=generator)
        return torch.stack([angle.cos(), angle.sin()], -1)

    def observe(self, qpos, qvel, cfrc_ext=None):
        return torch.cat([qpos, qvel], -1)

    def reward(self, task, obs, action, next_obs, info=None, next_info=None):
        ctrl = 0.1 * _sum_last(action.square())
        offset = next_obs[..., :2] - task
        if self.sparse:
            inside = torch.linalg.vector_norm(offset, dim=-1, keepdim=True) <= self.goal_radius
            return inside.to(ctrl.dtype) - ctrl
        return -_sum_last(offset.abs()) - ctrl

    def reward_numpy(self, task, obs, action, next_obs):
        ctrl = 0.1 * _sum_last_np(np.square(action))
        return -_sum_last_np(np.abs(next_obs[:, :2] - task)) - ctrl


class AntSemicircleSparse(AntSemicircle):
    __doc__ = AntSemicircle.__doc__
    name = "ant_semicircle_sparse"
    sparse = True
    # the goal test compares a norm with the radius: one ulp of difference between numpy's and torch's norm
    # at the boundary would flip the reward by 1, so the sparse reward is always torch's
    reward_numpy = None


class _AntLocomotion(_Ant):
    """Ant running in a direction: observation ``qpos[2:], qvel`` (27-D); the reward
    ``v_xy·d − 0.5‖a‖² − 0.5·10⁻³‖clip(cfrc_ext, ±1)‖² + 1`` with ``v_xy = (xy′ − xy)/dt`` of the torso;
    the inner episode ends unless the state is finite and ``0.2 ≤ torso z ≤ 1``.

    Differences from gymnasium's ``Ant-v5``: the forward term is along ``d`` (v5: x only), and the
    observation leaves out the contact forces (v5 appends them). The torso's xy (not observed) and the
    contact cost are the family's ``info`` (``[x, y, contact cost]``), which the TorchRL env writes beside
    the observation so that the reward stays a function of logged data; the contact forces are those of
    the state reached with the action applied (``mj_forward`` + ``mj_rnePostConstraint``: one MuJoCo call
    per sub-env per step, the only per-sub-env loop of the env)."""

    obs_dim = 27
    info_dim = 3
    needs_contacts = True

    def direction(self, task):
        raise NotImplementedError

    def observe(self, qpos, qvel, cfrc_ext=None):
        return torch.cat([qpos[..., 2:], qvel], -1)

    def info(self, qpos, qvel, cfrc_ext):
        cost = self.contact_cost(cfrc_ext) if cfrc_ext is not None else qpos.new_zeros(*qpos.shape[:-1], 1)
        return torch.cat([qpos[..., :2], cost.to(qpos.dtype)], -1)

    def reward(self, task, obs, action, next_obs, info=None, next_info=None):
        if info is None or next_info is None:
            raise ValueError(f"{self.name}: the reward needs the torso's xy and the contact cost (info)")
        velocity = (next_info[..., :2] - info[..., :2]) / self.dt
        forward = (velocity * self.direction(task)).sum(-1, keepdim=True)
        ctrl = 0.5 * action.square().sum(-1, keepdim=True)
        return forward - ctrl - next_info[..., 2:3] + 1.0

    def terminated(self, next_obs, next_info=None):
        z = next_obs[..., 0:1]
        finite = torch.isfinite(next_obs).all(-1, keepdim=True)
        return ~(finite & (z >= 0.2) & (z <= 1.0))


class AntDir(_Direction, _AntLocomotion):
    """AntDir, forward or backward: ``d = (±1, 0)``, each with probability 1/2. Task: ``[±1]``."""

    name = "ant_dir"
    task_dim = 1


    def direction(self, task):
        return torch.cat([task, torch.zeros_like(task)], -1)


class AntDirReference(AntDir):
    """AntDir as variBAD's reference implements it: ``g ∈ {−1, +1}`` drawn as for forward/backward but used
    as an *angle in radians*, ``d = (cos g, sin g)`` — headings of ±57.3°, not forward/backward. Kept under
    its own name to reproduce the reference's numbers. Task: ``[g]``."""

    name = "ant_dir_reference"

    def direction(self, task):
        return torch.cat([task.cos(), task.sin()], -1)


class AntGoal(_Ant):
    """AntGoal: reach a goal uniform over the disc of radius 3 (``r = 3√U``, angle ``U[0, 2π)``); reward
    ``−‖xy′ − g‖₁ − 0.1‖a‖² − 0.5·10⁻³‖clip(cfrc_ext, ±1)‖²``; no termination (PEARL's ``ant-goal``).
    Observation as PEARL's: ``qpos, qvel, clip(cfrc_ext, −1, 1)`` (15 + 14 + 14·6 = 113-D), so the reward
    is a function of observations (the contact forces are those of the state reached, with the action
    applied). Task ``g``.

    Differences from gymnasium's ``Ant-v5``: the reward is the goal's (no healthy reward, control weight
    0.1), nothing terminates, and the observation keeps the xy position."""

    name = "ant_goal"
    task_dim = 2
    obs_dim = 15 + 14 + 14 * 6
    needs_contacts = True
    radius = 3.0
    parameters = ("radius",)

    def check_parameters(self):
        if not self.radius > 0:
            raise ValueError(f"{self.name}: the goal disc's radius must be > 0, got {self.radius:g}")

    def observe(self, qpos, qvel, cfrc_ext=None):
        if cfrc_ext is None:
            raise ValueError(f"{self.name}: the observation needs the contact forces")
        return torch.cat([qpos, qvel, cfrc_ext.clamp(-1.0, 1.0).flatten(-2).to(qpos.dtype)], -1)

    def sample_tasks(self, n, generator):
        r = self.radius * torch.rand(n, generator=generator).sqrt()
        angle = 2 * math.pi * torch.rand(n, generator=generator)
        return torch.stack([r * angle.cos(), r * angle.sin()], -1)

    def check_tasks(self, tasks):
        tasks = super().check_tasks(tasks)
        if bool((torch.linalg.vector_norm(tasks, dim=-1) > self.radius + 1e-6).any()):
            raise ValueError(f"{self.name}: a goal lies within radius {self.radius} of the origin")
        return tasks

    def reward(self, task, obs, action, next_obs, info=None, next_info=None):
        ctrl = 0.1 * action.square().sum(-1, keepdim=True)
        contact = 0.5e-3 * next_obs[..., 29:].square().sum(-1, keepdim=True)  # already clipped
        return -(next_obs[..., :2] - task).abs().sum(-1, keepdim=True) - ctrl - contact


class _RandomParams(MetaTask):
    """A locomotion task whose *physics* is the task (Rothfuss et al. 2019's ``rand_param_envs``, PEARL):
    every element of ``body_mass``, ``body_inertia`` and ``geom_friction`` is scaled by ``1.5^u`` and of
    ``dof_damping`` by ``1.3^u``, ``u ~ U(−3, 3)`` independently; the task vector is the ``u``'s in that
    order. Reward ``(x′ − x)/dt + 1 − 10⁻³‖a‖²`` (run forward, stay alive); observation ``qpos[1:]``,
    ``clip(qvel, −10, 10)``; the torso's ``x`` (not observed) is the family's ``info``.

    Differences from gymnasium's v5 envs: the control step is 8 × 0.002 s = 0.016 s (the references' old
    models step 4 × 0.004 s; v5's frame skip 4 gives 0.008 s), the velocities in the observation are
    clipped to ±10, the healthy reward is given on every step (as in the references), and the reset noise
    is the references' 0.005 (uniform on positions and velocities, as there and in v5)."""

    frame_skip = 8
    dt = 0.016
    reset_noise = 5e-3
    velocity_noise = "uniform"
    info_dim = 1
    per_env_physics = True
    log_scale = 3.0
    fields = (("body_mass", 1.5), ("body_inertia", 1.5), ("dof_damping", 1.3), ("geom_friction", 1.5))
    parameters = ("log_scale",)

    def check_parameters(self):
        if not self.log_scale > 0:
            raise ValueError(f"{self.name}: log_scale (the physics scales are 1.5^u, u ~ U(-log_scale, "
                             f"log_scale)) must be > 0, got {self.log_scale:g}")

    def model(self):
        model = super().model()
        size = sum(getattr(model, f).size for f, _ in self.fields)
        if size != self.task_dim:
            raise ValueError(f"{self.name}: {self.xml_file or self.xml} has {size} physics parameters, the task "
                             f"{self.task_dim}")
        return model

    def sample_tasks(self, n, generator):
        return (2 * torch.rand(n, self.task_dim, generator=generator) - 1) * self.log_scale

    def check_tasks(self, tasks):
        tasks = super().check_tasks(tasks)
        if bool((tasks.abs() > self.log_scale + 1e-6).any()):
            raise ValueError(f"{self.name}: a task is the log-scale exponents u in [-{self.log_scale:g}, "
                             f"{self.log_scale:g}] of every physics parameter")
        return tasks

    def apply(self, model: mujoco.MjModel, base: mujoco.MjModel, task: torch.Tensor) -> None:
        """Write the physics of ``task`` (``[task_dim]``) into ``model``, scaling ``base``'s parameters."""
        u = task.double().numpy()
        start = 0
        for name, factor in self.fields:
            ref = getattr(base, name)
            getattr(model, name)[:] = ref * factor ** u[start:start + ref.size].reshape(ref.shape)
            start += ref.size

    def observe(self, qpos, qvel, cfrc_ext=None):
        return torch.cat([qpos[..., 1:], qvel.clamp(-10.0, 10.0)], -1)

    def info(self, qpos, qvel, cfrc_ext):
        return qpos[..., :1]

    def reward(self, task, obs, action, next_obs, info=None, next_info=None):
        if info is None or next_info is None:
            raise ValueError(f"{self.name}: the reward needs the torso's x position (info)")
        return (next_info - info) / self.dt + 1.0 - 1e-3 * action.square().sum(-1, keepdim=True)


class Walker2DRandParams(_RandomParams):
    """Walker2D with random physics (see the base); the inner episode ends unless ``0.8 < h < 2`` and
    ``|angle| < 1`` (torso height ``qpos[1]`` and angle ``qpos[2]``)."""

    name = "walker_rand_params"
    xml = "walker2d_v5.xml"
    obs_dim = 17
    task_dim = 8 + 8 * 3 + 9 + 8 * 3  # body_mass, body_inertia, dof_damping, geom_friction

    def terminated(self, next_obs, next_info=None):
        h, angle = next_obs[..., 0:1], next_obs[..., 1:2]
        return ~((h > 0.8) & (h < 2.0) & (angle > -1.0) & (angle < 1.0))


class HopperRandParams(_RandomParams):
    """Hopper with random physics (see the base); the inner episode ends unless the state is finite,
    ``|s[2:]| < 100``, ``h > 0.7`` and ``|angle| < 0.2`` (``s = (qpos, qvel)``; the unclipped velocities'
    bound is checked on the family's info, which also holds ``max |s[2:]|``)."""

    name = "hopper_rand_params"
    xml = "hopper.xml"
    obs_dim = 11
    task_dim = 5 + 5 * 3 + 6 + 5 * 3  # body_mass, body_inertia, dof_damping, geom_friction
    info_dim = 2

    def info(self, qpos, qvel, cfrc_ext):
        rest = torch.cat([qpos[..., 2:], qvel], -1).abs().amax(-1, keepdim=True)
        return torch.cat([qpos[..., :1], rest], -1)

    def reward(self, task, obs, action, next_obs, info=None, next_info=None):
        if info is None or next_info is None:
            raise ValueError(f"{self.name}: the reward needs the torso's x position (info)")
        return super().reward(task, obs, action, next_obs, info[..., :1], next_info[..., :1])

    def terminated(self, next_obs, next_info=None):
        h, angle = next_obs[..., 0:1], next_obs[..., 1:2]
        ok = torch.isfinite(next_obs).all(-1, keepdim=True) & (h > 0.7) & (angle.abs() < 0.2)
        if next_info is not None:
            ok = ok & torch.isfinite(next_info).all(-1, keepdim=True) & (next_info[..., 1:2] < 100)
        return ~ok


META_TASKS = {cls.name: cls for cls in (HalfCheetahVel, HalfCheetahDir, AntDir, AntDirReference, AntGoal,
                                        AntSemicircle, AntSemicircleSparse,
                                        Walker2DRandParams, HopperRandParams)}
#: gymnasium id -> task family name
MUJOCO_GYM_IDS = {"brl/HalfCheetahVel-v0": "cheetah_vel", "brl/HalfCheetahDir-v0": "cheetah_dir",
                  "brl/AntDir-v0": "ant_dir", "brl/AntDirReference-v0": "ant_dir_reference",
                  "brl/AntGoal-v0": "ant_goal", "brl/AntSemicircle-v0": "ant_semicircle",
                  "brl/AntSemicircleSparse-v0": "ant_semicircle_sparse",
                  "brl/Walker2DRandParams-v0": "walker_rand_params",
                  "brl/HopperRandParams-v0": "hopper_rand_params"}


def make_meta_task(name: str | MetaTask, **kwargs) -> MetaTask:
    """A task family by name (``META_TASKS``; ``kwargs``: its ``xml_file`` and task parameters) or as given.

    Examples:
        >>> make_meta_task("cheetah_vel", high=2.0).high
        2.0
    """
    if isinstance(name, MetaTask):
        if kwargs:
            raise ValueError(f"make_meta_task: options {sorted(kwargs)} given with a built {name.name} task")
        return name
    if name not in META_TASKS:
        raise ValueError(f"unknown MuJoCo meta-task {name!r}; available: {', '.join(META_TASKS)}")
    return META_TASKS[name](**kwargs)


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

    def starts(self, n: int, noise: float, rng: np.random.Generator, velocity: str = "normal") -> np.ndarray:
        """``n`` start states: qpos ``+ U(−noise, noise)``, qvel ``+ noise·N(0, 1)`` or, with
        ``velocity="uniform"``, ``+ U(−noise, noise)``."""
        m = self.model
        state = np.repeat(self.blank[None], n, 0)
        state[:, self.qpos:self.qpos + m.nq] = self.init_qpos + rng.uniform(-noise, noise, (n, m.nq))
        if velocity == "uniform":
            dv = rng.uniform(-noise, noise, (n, m.nv))
        else:
            dv = noise * rng.standard_normal((n, m.nv))
        state[:, self.qvel:self.qvel + m.nv] = self.init_qvel + dv
        return state

    def split(self, state: np.ndarray):
        m = self.model
        return state[..., self.qpos:self.qpos + m.nq], state[..., self.qvel:self.qvel + m.nv]

    def contact_forces(self, states: np.ndarray, controls: np.ndarray | None, data: mujoco.MjData) -> np.ndarray:
        """``cfrc_ext [n, nbody, 6]`` of ``states [n, size]`` with ``controls [n, nu]`` applied (zero: None):
        one ``mj_forward`` + ``mj_rnePostConstraint`` per state."""
        out = np.empty((states.shape[0], self.model.nbody, 6))
        for i, st in enumerate(states):
            mujoco.mj_setState(self.model, data, st, _STATE)
            data.ctrl[:] = 0.0 if controls is None else controls[i]
            mujoco.mj_forward(self.model, data)
            mujoco.mj_rnePostConstraint(self.model, data)
            out[i] = data.cfrc_ext
        return out

    def describe(self, task: MetaTask, states: np.ndarray, controls: np.ndarray | None,
                 data: mujoco.MjData) -> tuple[torch.Tensor, torch.Tensor]:
        """The family's observation and info of ``states`` (float32 ``[n, obs_dim]``, ``[n, info_dim]``)."""
        qpos, qvel = (torch.from_numpy(np.ascontiguousarray(x)) for x in self.split(states))
        cfrc = torch.from_numpy(self.contact_forces(states, controls, data)) if task.needs_contacts else None
        return task.observe(qpos, qvel, cfrc).float(), task.info(qpos, qvel, cfrc).float()


class _GatherReadout:
    """A family's observation and info read out of physics states by one numpy gather, for the families
    where every output is ``coef · (an entry of qpos or qvel) + offset`` or a constant (the cheetah tasks:
    ``qpos[1:]``, ``qvel``, the torso's position). :meth:`of` finds the gather by probing the family's torch
    maths and accepts it only if it gives exactly the same float32 values on random states; the families
    it does not fit (contact forces, nonlinear observations) keep :meth:`_Physics.describe`. A step of 16
    sub-envs pays a few microseconds here instead of a dozen torch ops."""

    def __init__(self, index: np.ndarray, coef: np.ndarray, offset: np.ndarray, obs_dim: int):
        self.index, self.coef, self.offset, self.obs_dim = index, coef, offset, obs_dim

    @classmethod
    def of(cls, task: MetaTask, physics: _Physics) -> _GatherReadout | None:
        if task.needs_contacts:
            return None
        m = physics.model
        nq, nv = m.nq, m.nv

        def torch_maths(states: np.ndarray) -> np.ndarray:
            qpos, qvel = (torch.from_numpy(np.ascontiguousarray(x)) for x in physics.split(states))
            return torch.cat([task.observe(qpos, qvel), task.info(qpos, qvel, None)], -1).numpy()

        # probe: the all-zero state, then a unit in each qpos / qvel entry
        where = np.r_[physics.qpos:physics.qpos + nq, physics.qvel:physics.qvel + nv]
        probes = np.zeros((1 + where.size, physics.size))
        probes[np.arange(1, 1 + where.size), where] = 1.0
        out = torch_maths(probes)
        offset, slope = out[0], out[1:] - out[0]
        uses = slope != 0
        if (uses.sum(0) > 1).any():  # an output mixing several entries: not a gather
            return None
        index = np.where(uses.any(0), where[uses.argmax(0)], 0)  # constants read entry 0 (time) × 0
        coef = slope[uses.argmax(0), np.arange(slope.shape[1])]
        readout = cls(index, coef, offset, task.obs_dim)
        # random states over many magnitudes, so that a clip or a saturation anywhere below 10^4 shows
        scales = np.repeat([1e-3, 1.0, 10.0, 100.0, 1e4], 16)[:, None]
        test = np.random.default_rng(0).normal(0.0, 1.0, (scales.size, physics.size)) * scales
        test[:, 0] = 0.0
        exact = torch.from_numpy(torch_maths(test)).float().numpy()
        return readout if np.array_equal(np.concatenate(readout(test), -1), exact) else None

    def __call__(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """float32 observation ``[n, obs_dim]`` and info ``[n, info_dim]`` of ``states [n, size]``."""
        out = states[:, self.index]
        out *= self.coef
        out += self.offset
        out = out.astype(np.float32)
        return np.ascontiguousarray(out[:, :self.obs_dim]), np.ascontiguousarray(out[:, self.obs_dim:])


class _NumpyReward:
    """A family's reward in numpy (its ``reward_numpy``) for the env's step, accepted only if it gives the
    family's torch reward exactly (float32, bit for bit) on random transitions of several batch sizes and of
    magnitudes 1e-3 to 1e4, so that :meth:`MujocoMetaEnv.reward_function` still equals what ``step()``
    returns. On 16 sub-envs it took about 35 µs on the 2-core development machine, the torch maths 80–125."""

    @staticmethod
    def of(task: MetaTask, num_envs: int, nu: int) -> Callable | None:
        fn = task.reward_numpy
        if fn is None or task.info_dim:
            return None
        rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
        for n in sorted({1, 3, 16, 64, num_envs}):
            scale = np.repeat([1e-3, 1.0, 10.0, 100.0, 1e4], -(-n // 5))[:n, None]
            obs, next_obs = (rng.normal(0.0, 1.0, (n, task.obs_dim)).astype(np.float32) * scale.astype(np.float32)
                             for _ in range(2))
            action = rng.uniform(-1.0, 1.0, (n, nu)).astype(np.float32) * scale.astype(np.float32)
            tasks = task.sample_tasks(n, gen).float()
            ours = fn(tasks.numpy(), obs, action, next_obs)
            exact = task.reward(tasks, torch.from_numpy(obs), torch.from_numpy(action),
                                torch.from_numpy(next_obs)).numpy()
            if ours.dtype != np.float32 or not np.array_equal(ours, exact):
                return None
        return fn


class MujocoMetaEnv(EnvBase):
    """``N`` MuJoCo sub-envs of one task family, each on its own task, stepped together by
    ``mujoco.rollout`` on ``num_threads`` threads; a TorchRL env with trial semantics. TorchRL's partial
    steps (a ``"_step"`` mask, as ``ConditionalSkip`` or a rollout going on past some sub-envs' ends writes
    it) leave the masked-out sub-envs as they are; their ``next`` entries are copies of their current ones.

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

    #: TorchRL's partial-step mask ("_step") is honoured: a skipped sub-env does not move
    honours_partial_steps = True

    batch_locked = True

    def __init__(self, task: str | MetaTask = "cheetah_vel", num_envs: int = 1, *, horizon: int | None = None,
                 episodes_per_trial: int | None = None, task_list: torch.Tensor | None = None,
                 expose_task: bool = False, num_threads: int | None = None, device=None,
                 seed: int | None = None):
        self.task = make_meta_task(task)
        _positive_int("num_envs", num_envs)
        for name, value in (("horizon", horizon), ("episodes_per_trial", episodes_per_trial),
                            ("num_threads", num_threads)):
            _positive_int(name, value, allow_none=True)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.horizon = horizon or self.task.horizon
        self.episodes_per_trial = episodes_per_trial or self.task.episodes_per_trial
        self.expose_task = expose_task
        self.task_list = None if task_list is None else self.task.check_tasks(task_list)
        model = self.task.model()
        dt = getattr(self.task, "dt", None)
        if dt is not None and not math.isclose(model.opt.timestep * self.task.frame_skip, dt):
            raise ValueError(f"{self.task.name}: model timestep {model.opt.timestep} x frame skip "
                             f"{self.task.frame_skip} != dt {self.task.dt}")
        self._physics = _Physics(model)
        # one model per sub-env when the task is the physics (written at each trial start), else shared
        self._base_model = model
        self._models = [copy.copy(model) for _ in range(num_envs)] if self.task.per_env_physics \
            else [model] * num_envs
        n_threads = num_threads or max(1, min(num_envs, os.cpu_count() or 1))
        self._datas = [mujoco.MjData(model) for _ in range(n_threads)]
        from mujoco import rollout

        self._runner = rollout.Rollout(nthread=n_threads if n_threads > 1 else 0)
        # one chunk of sub-envs per thread (MuJoCo's default, N / (10 threads), costs 10-25% more per step
        # at 16-64 sub-envs on 2 cores)
        self._chunk = max(1, -(-num_envs // n_threads))
        self._gen = torch.Generator()
        self._rng = np.random.default_rng(0)
        N = num_envs
        # the per-step bookkeeping is numpy (a small numpy op costs a fraction of a torch op); the reward is the
        # family's numpy twin where that equals its torch maths bit for bit, else the torch maths on tensors
        # sharing these arrays' memory
        self._readout = _GatherReadout.of(self.task, self._physics)
        self._np_reward = _NumpyReward.of(self.task, num_envs, model.nu)
        self._can_terminate = type(self.task).terminated is not MetaTask.terminated
        self._state = np.repeat(self._physics.blank[None], N, 0)
        self._obs = np.zeros((N, self.task.obs_dim), np.float32)
        self._info = np.zeros((N, self.task.info_dim), np.float32)
        self._tasks = torch.zeros(N, self.task.task_dim)
        self._t = np.zeros(N, np.int64)
        self._episode = np.zeros(N, np.int64)
        self._control = np.zeros((N, self.task.frame_skip, model.nu))
        # the rollout's outputs, allocated once: each step calls it without the wrapper's checks
        self._rollout_state = np.empty((N, self.task.frame_skip, self._physics.size))
        self._rollout_sensors = np.empty((N, self.task.frame_skip, model.nsensordata))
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
        if self.task.info_dim:  # what the reward needs beyond the observation, of s and (final) s'
            for key in ("reward_info", "final_reward_info"):
                obs[key] = Unbounded(shape=(N, self.task.info_dim), dtype=torch.float32, device=dev)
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
        ids = _env_ids(env_ids, self.batch_size[0], "cpu")
        tasks = self.task.check_tasks(torch.as_tensor(tasks).cpu())
        if tasks.shape[0] != ids.numel():
            raise ValueError(f"set_tasks: {ids.numel()} sub-envs but {tasks.shape[0]} tasks")
        self._tasks[ids] = tasks
        self._apply_physics(ids)

    def _apply_physics(self, ids: torch.Tensor) -> None:
        if self.task.per_env_physics:  # a loop over the sub-envs starting a trial: at resets only
            for i in ids.tolist():
                self.task.apply(self._models[i], self._base_model, self._tasks[i])

    def current_tasks(self) -> torch.Tensor:
        """The sub-envs' tasks ``[N, task_dim]`` (privileged; a copy)."""
        return self._tasks.to(self.device, copy=True)

    def reward_function(self, task, obs, action, next_obs, info=None, next_info=None) -> torch.Tensor:
        """``[..., 1]``: the reward of ``(s, a, s′)`` under ``task``, what :meth:`step` returns; the families
        with an ``info`` (AntDir) need ``info`` / ``next_info`` too (the ``reward_info`` of ``s`` and the
        ``final_reward_info`` of ``s′`` the env writes)."""
        return self.task.reward(task, obs, action, next_obs, info, next_info)

    def rng_state(self) -> dict:
        """The env's random state (task draws and start noise), for checkpoints."""
        return {"gen": self._gen.get_state(), "rng": copy.deepcopy(self._rng.bit_generator.state)}

    def set_rng_state(self, state: dict) -> None:
        if not isinstance(state, dict) or "gen" not in state or "rng" not in state:
            raise ValueError("rng state lacks 'gen' / 'rng'; expected the dict of MujocoMetaEnv.rng_state()")
        self._gen.set_state(state["gen"])
        self._rng.bit_generator.state = copy.deepcopy(state["rng"])

    # ------------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._gen.manual_seed(seed)
        self._rng = np.random.default_rng(seed)

    def _describe(self, states: np.ndarray, controls: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """float32 numpy observation and info of ``states``: the gather where it fits, else the torch maths."""
        if self._readout is not None:
            return self._readout(states)
        obs, info = self._physics.describe(self.task, states, controls, self._datas[0])
        return obs.numpy(), info.numpy()

    def _fresh(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        state = self._physics.starts(n, self.task.reset_noise, self._rng, self.task.velocity_noise)
        return (state, *self._describe(state, None))

    def _output(self, out: dict) -> TensorDictBase:
        out = {key: torch.from_numpy(val) if isinstance(val, np.ndarray) else val for key, val in out.items()}
        if self.expose_task:
            out["task"] = self._tasks.clone()
        # the env's own tensors of the spec's shapes on the CPU: built unchecked, as TorchRL's gym wrappers do
        td = TensorDict._new_unsafe(out, batch_size=self.batch_size)
        return td if self.device is None or self.device.type == "cpu" else td.to(self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        N = self.batch_size[0]
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        idx = torch.arange(N) if mask is None else mask.reshape(N).cpu().nonzero().squeeze(-1)
        n = idx.numel()
        if n:
            self._tasks[idx] = self.sample_tasks(n)
            self._apply_physics(idx)
            state, obs, info = self._fresh(n)
            rows = idx.numpy()
            self._state[rows] = state
            self._obs[rows] = obs
            self._info[rows] = info
            self._t[rows] = 0
            self._episode[rows] = 0
        false = np.zeros((N, 1), bool)
        out = {"observation": self._obs.copy(), "final_observation": self._obs.copy(), "inner_done": false,
               "episode": self._episode.copy(), "done": false.copy(), "terminated": false.copy(),
               "truncated": false.copy()}
        if self.task.info_dim:
            out["reward_info"], out["final_reward_info"] = self._info.copy(), self._info.copy()
        return self._output(out)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        N, nu = self.batch_size[0], self._control.shape[-1]
        action = tensordict.get("action")
        if action.requires_grad:
            action = action.detach()
        if action.device.type != "cpu" or action.dtype != torch.float32:
            action = action.to("cpu", torch.float32)
        a = action.numpy()
        if a.shape != (N, nu) or not np.isfinite(a).all():
            raise ValueError(f"MujocoMetaEnv: actions must be finite [{N}, {nu}], got shape {tuple(a.shape)}")
        self._control[:] = a[:, None, :]
        # TorchRL's partial steps (ConditionalSkip; rollouts going on after some sub-envs are done): the
        # sub-envs outside the "_step" mask stay as they are (all of them are stepped by the one rollout call,
        # and the skipped ones' results dropped)
        active = partial_step_mask(tensordict, N, "cpu")
        if active is not None:
            active = None if bool(active.all()) else active.numpy()
        # shapes, dtypes and C order are this env's own (fixed at construction), so the wrapper's checks
        # are skipped; the output buffer is reused, so the state reached is copied out of it
        self._runner.rollout(self._models, self._datas, self._state, self._control, control_spec=_CTRL,
                             skip_checks=True, nstep=self.task.frame_skip, state=self._rollout_state,
                             sensordata=self._rollout_sensors, chunk_size=self._chunk)
        # the bookkeeping arrays are updated in place (an attribute set on an nn.Module costs more than the
        # copy); the outputs below are copies, never views of them
        state = self._state
        if active is None:
            state[:] = self._rollout_state[:, -1]
        else:
            state[active] = self._rollout_state[active, -1]
        next_obs, next_info = self._describe(state, self._control[:, -1])
        tensor = torch.from_numpy
        if self._np_reward is not None:
            reward = tensor(self._np_reward(self._tasks.numpy(), self._obs, a, next_obs))
        else:
            reward = self.task.reward(self._tasks, tensor(self._obs), action, tensor(next_obs), tensor(self._info),
                                      tensor(next_info))
        if self._can_terminate:
            term = self.task.terminated(tensor(next_obs), tensor(next_info)).reshape(N).numpy()
        else:
            term = np.zeros(N, bool)
        t = self._t
        if active is None:
            t += 1
        else:
            t += active
        inner_end = term | (t >= self.horizon)
        if active is not None:
            inner_end &= active
        last = self._episode == self.episodes_per_trial - 1
        trial_end = inner_end & last
        restart = inner_end & ~last
        obs, info = self._obs, self._info
        obs[:], info[:] = next_obs, next_info
        if restart.any():  # new starts for the sub-envs whose inner episode ended
            ids = np.flatnonzero(restart)
            state[ids], obs[ids], info[ids] = self._fresh(ids.size)
        np.copyto(t, 0, where=inner_end)
        episode = self._episode
        episode += restart
        out = {"observation": obs.copy(), "final_observation": next_obs, "inner_done": inner_end[:, None],
               "episode": episode.copy(), "reward": reward, "done": trial_end[:, None],
               "terminated": (trial_end & term)[:, None], "truncated": (trial_end & ~term)[:, None]}
        if self.task.info_dim:
            out["reward_info"], out["final_reward_info"] = info.copy(), next_info
        if active is not None:
            out = skip_rows({key: torch.as_tensor(val) for key, val in out.items()}, tensordict,
                            torch.from_numpy(active))
        return self._output(out)

    def _step_proc_data(self, next_tensordict_out: TensorDictBase) -> TensorDictBase:
        # EnvBase's post-processing of a step reshapes the reward to its spec and fills in missing done keys:
        # _step already writes the reward [N, 1] and every done key of the spec, with the spec's shapes (a
        # test checks the parent changes nothing), so it is skipped unless type checks are asked for
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict_out)
        return next_tensordict_out

    def close(self, *, raise_if_closed: bool = True):
        runner = getattr(self, "_runner", None)
        if runner is not None:
            runner.close()
            self._runner = None
        return super().close(raise_if_closed=raise_if_closed)


class MujocoMetaGymEnv(gym.Env):
    """One MuJoCo meta-task as a gymnasium env (ids in ``MUJOCO_GYM_IDS``: ``brl/HalfCheetahVel-v0``,
    ``brl/AntDir-v0``, ...).

    An episode here is one inner episode of the family (200 steps, ``truncated`` at its end; AntDir
    terminates when the torso leaves ``0.2 ≤ z ≤ 1``). The task is ``reset(options={"task": ...})``'s, else the
    previous one (``options={"resample": True}`` or the first reset draws one from the env's seeded
    generator, or from ``task_list``); ``info["task"]`` holds it (and ``info["reward_info"]`` the family's
    info, for AntDir). Same dynamics, observation and reward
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
        self.horizon = _positive_int("horizon", horizon, allow_none=True) or self.task.horizon
        self.model = self.task.model()
        self._base_model = copy.copy(self.model)
        self.data = mujoco.MjData(self.model)
        self._scratch = mujoco.MjData(self.model)  # contact forces are computed here, not on the stepped data
        self._physics = _Physics(self.model)
        self.task_list = None if task_list is None else self.task.check_tasks(task_list)
        low = self.model.actuator_ctrlrange[:, 0].astype(np.float32)
        high = self.model.actuator_ctrlrange[:, 1].astype(np.float32)
        self.action_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), dtype=np.float64)
        self._task = None
        self._t = 0

    def _observe(self) -> tuple[torch.Tensor, torch.Tensor]:
        state = np.empty(self._physics.size)
        mujoco.mj_getState(self.model, self.data, state, _STATE)
        obs, info = self._physics.describe(self.task, state[None], self.data.ctrl.copy()[None], self._scratch)
        return obs[0], info[0]

    def _info(self) -> dict:
        out = {"task": self._task[0].numpy().astype(np.float64)}
        if self.task.info_dim:
            out["reward_info"] = self._reward_info.numpy().astype(np.float64)
        return out

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"task", "resample"}
        if unknown:
            raise ValueError(f"reset options: unknown {sorted(unknown)}; allowed: task, resample")
        # drawn at every reset, used or not: a seeded reset's start noise does not depend on the task's source
        task_seed = int(self.np_random.integers(2**62))
        if options.get("task") is not None:
            task = torch.as_tensor(options["task"], dtype=torch.float32).reshape(1, -1)
            self._task = self.task.check_tasks(task)
        elif self._task is None or options.get("resample"):
            gen = torch.Generator().manual_seed(task_seed)
            if self.task_list is not None:
                self._task = self.task_list[torch.randint(self.task_list.shape[0], (1,), generator=gen)]
            else:
                self._task = self.task.sample_tasks(1, gen)
        if self.task.per_env_physics:
            self.task.apply(self.model, self._base_model, self._task[0])
        state = self._physics.starts(1, self.task.reset_noise, self.np_random, self.task.velocity_noise)[0]
        mujoco.mj_resetData(self.model, self.data)  # also the solver's warm start: a seeded reset repeats
        mujoco.mj_setState(self.model, self.data, state, _STATE)
        self._t = 0
        self._obs, self._reward_info = self._observe()
        return self._obs.numpy().astype(np.float64), self._info()

    def step(self, action):
        if self._task is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, dtype=np.float64).reshape(self.model.nu)
        if not np.isfinite(action).all():
            raise ValueError(f"action must be finite, got {action.tolist()}")
        self.data.ctrl[:] = action
        mujoco.mj_step(self.model, self.data, nstep=self.task.frame_skip)
        obs, info = self._observe()
        a = torch.from_numpy(action).float().reshape(1, -1)
        reward = float(self.task.reward(self._task, self._obs[None], a, obs[None], self._reward_info[None],
                                        info[None]))
        terminated = bool(self.task.terminated(obs[None], info[None]).item())
        self._t += 1
        self._obs, self._reward_info = obs, info
        truncated = self._t >= self.horizon and not terminated
        return obs.numpy().astype(np.float64), reward, terminated, truncated, self._info()
