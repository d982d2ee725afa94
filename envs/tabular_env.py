"""A torch-native batched TorchRL environment for tabular BAMDPs, with trial semantics.

A *trial* (meta-episode) is ``k`` inner episodes of horizon ``H`` on one task. Each of the ``N``
sub-envs draws its task from the prior when its trial starts. When an inner episode ends (horizon
reached or terminal state entered) the env resets the state to the start distribution *inside the
same step* and sets ``inner_done``; ``done``/``terminated``/``truncated`` only signal the end of
the trial, so collectors reset a sub-env at trial ends and value bootstrapping runs across inner
episode ends (as in variBAD).
"""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from brl_torchrl.planning import SparseTabularMDP
from brl_torchrl.planning.solvers import _numba_wanted

from .partial_steps import partial_step_mask, skip_rows
from .priors import TabularPrior

__all__ = ["TabularBAMDPEnv", "OBSERVATION_MODES"]

OBSERVATION_MODES = ("index", "one_hot", "coords")
STARTS = ("prior", "uniform")
BACKENDS = ("auto", "torch", "numba")


def _compiled_step(backend: str, device: torch.device):
    """The compiled step kernel where ``backend`` wants it (``"auto"``: numba installed and the env on
    the CPU), else ``None`` (the torch step)."""
    if not _numba_wanted("TabularBAMDPEnv", backend, "cpu" if device is None else device):
        return None
    from ._tabular_numba import tabular_step

    return tabular_step


def _positive_int(name, value, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        allowed = "a positive integer" + (" or None" if allow_none else "")
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return value


def _env_ids(env_ids, num_envs: int, device) -> torch.Tensor:
    """``set_tasks``' sub-env indices as a long tensor on ``device`` (all of them for ``None``); each must be
    a distinct index ``0 ≤ i < num_envs`` (a negative one would wrap to another sub-env, a repeated one give
    one sub-env two tasks)."""
    if env_ids is None:
        return torch.arange(num_envs, device=device)
    ids = torch.as_tensor(env_ids)
    if ids.dtype.is_floating_point or ids.dtype.is_complex or ids.dtype == torch.bool:
        raise ValueError(f"set_tasks: env_ids must be integer indices, got dtype {ids.dtype}")
    ids = ids.long().reshape(-1).cpu()
    bad = ids[(ids < 0) | (ids >= num_envs)]
    if bad.numel():
        raise ValueError(f"set_tasks: env_ids must lie in 0..{num_envs - 1} (the env's sub-envs), got "
                         f"{bad.tolist()}")
    if ids.unique().numel() != ids.numel():
        raise ValueError(f"set_tasks: env_ids must be distinct, got {ids.tolist()}")
    return ids.to(device)


class TabularBAMDPEnv(EnvBase):
    """Batched Bayes-adaptive MDP env over a :class:`~brl_envs.priors.TabularPrior`.

    Args:
        prior: the task distribution (e.g. ``brl_envs.domains.chain()``).
        num_envs: number of sub-envs ``N`` (batch size ``[N]``), one task each.
        episodes_per_trial: ``k``, inner episodes per trial.
        horizon: ``H``, steps per inner episode; ``None`` means inner episodes end only at terminal
            states (a continuing run is ``k=1, H=T``).
        tasks: ``"prior"`` (draw each trial's task from the prior), ``"true"`` (the domain's real
            MDP, for every sub-env), or ``"auto"`` (``"true"`` when the prior has a true MDP).
        observation_mode: ``"index"`` (long state index), ``"one_hot"`` (float32) or ``"coords"``
            (float32 (x, y) of grid domains).
        action_encoding: ``"categorical"`` (long index) or ``"one_hot"``.
        expose_task: add the privileged ``"task"`` observation (the task's parameter vector), for
            oracles and belief-oracles only.
        start: where every inner episode starts: ``"prior"`` (the prior's initial distribution) or
            ``"uniform"`` (uniform over the non-terminal states: BOReL's random-start data collection).
        backend: ``"auto"`` (default: the compiled step of numba on the CPU where it is installed,
            else the torch step), ``"torch"`` (the tensor step, any device) or ``"numba"``. Both give
            the same trajectories for the same seed.
        device, seed: where tensors live; the seed of the env's own generators.

    Keys written at each step (under ``"next"``): ``observation``; ``final_observation`` (the state
    actually reached -- it differs from ``observation`` only when an inner episode just ended and
    the state was reset); ``inner_done`` (an inner episode ended in this step); ``episode`` (index
    of the current inner episode in the trial); ``reward``; ``done``/``terminated``/``truncated``
    (end of the trial); ``task`` if exposed.

    Examples:
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> env = TabularBAMDPEnv(chain(prior="tied"), num_envs=8, horizon=100, tasks="prior", seed=0)
        >>> env.rollout(5)["next", "reward"].shape
        torch.Size([8, 5, 1])
    """

    #: TorchRL's partial-step mask ("_step") is honoured: a skipped sub-env does not move
    honours_partial_steps = True

    batch_locked = True

    def __init__(
        self,
        prior: TabularPrior,
        num_envs: int = 1,
        *,
        episodes_per_trial: int = 1,
        horizon: int | None = None,
        tasks: str = "auto",
        observation_mode: str = "index",
        action_encoding: str = "categorical",
        expose_task: bool = False,
        start: str = "prior",
        backend: str = "auto",
        device=None,
        seed: int | None = None,
    ):
        if not isinstance(prior, TabularPrior):
            raise TypeError(f"prior must be a TabularPrior, got {type(prior).__name__}")
        num_envs = _positive_int("num_envs", num_envs)
        self.episodes_per_trial = _positive_int("episodes_per_trial", episodes_per_trial)
        self.horizon = _positive_int("horizon", horizon, allow_none=True)
        if observation_mode not in OBSERVATION_MODES:
            raise ValueError(f"observation_mode must be one of {OBSERVATION_MODES}, got {observation_mode!r}")
        if observation_mode == "coords" and prior.coords is None:
            raise ValueError(f"observation_mode='coords' needs a grid domain; {prior.name} has no coordinates")
        if action_encoding not in ("categorical", "one_hot"):
            raise ValueError(f"action_encoding must be 'categorical' or 'one_hot', got {action_encoding!r}")
        if start not in STARTS:
            raise ValueError(f"start must be one of {STARTS}, got {start!r}")
        if tasks not in ("auto", "prior", "true"):
            raise ValueError(f"tasks must be 'auto', 'prior' or 'true', got {tasks!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        true_task = prior.true_task() if tasks in ("auto", "true") else None
        if tasks == "true" and true_task is None:
            raise ValueError(f"tasks='true': {prior.name} has no true MDP; use tasks='prior'")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.prior = prior
        self.observation_mode = observation_mode
        self.action_encoding = action_encoding
        self.expose_task = expose_task
        self.start = start
        self.backend = backend
        self._compiled = _compiled_step(backend, self.device)
        self.fixed_task = true_task is not None or prior.is_point_mass
        S, A, K = prior.num_states, prior.num_actions, prior.num_successors
        self.num_states, self.num_actions, self.num_successors = S, A, K
        dev = self.device
        self._succ = prior.successors.to(dev).reshape(S * A, K)
        self._terminal = prior.terminal.to(dev)
        init = prior.initial.to(dev, torch.float32)
        if start == "uniform":  # every non-terminal state equally likely (BOReL's collection starts)
            init = (~prior.terminal.to(dev)).to(torch.float32)
            init = init / init.sum()
        self._init = init  # the start distribution the env draws from (task_mdp reports it)
        self._init_cdf = init.cumsum(0)
        self._init_state = int(init.argmax()) if bool((init == 1).any()) else None
        self._coords = prior.coords.to(dev, torch.float32) if prior.coords is not None else None
        self._eye = torch.eye(S, device=dev) if observation_mode == "one_hot" else None
        self._gen = torch.Generator(device=dev)
        self._cpu_gen = torch.Generator()
        num_tasks = 1 if self.fixed_task else num_envs
        self._task_index = torch.zeros(num_envs, dtype=torch.long, device=dev)
        if not self.fixed_task:
            self._task_index = torch.arange(num_envs, device=dev)
        self._cdf = torch.zeros(num_tasks * S * A, K, device=dev)
        self._rew = torch.zeros(num_tasks * S * A, K, device=dev)
        self._std = torch.zeros(num_tasks * S * A, K, device=dev) if prior.reward_noise == "gaussian" else None
        self._params = torch.zeros(num_tasks, prior.param_dim, device=dev)
        self._state = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self._t = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self._episode = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self._make_specs()
        self._set_seed(seed)
        if true_task is not None:
            self._write_tasks(true_task.unsqueeze(0), torch.zeros(1, dtype=torch.long, device=dev))
        elif prior.is_point_mass:
            self._write_tasks(prior.sample(1, self._cpu_gen), torch.zeros(1, dtype=torch.long, device=dev))

    # ------------------------------------------------------------------ specs
    def _obs_spec(self):
        N, S = self.batch_size[0], self.num_states
        dev = self.device
        if self.observation_mode == "index":
            return Categorical(S, shape=(N,), dtype=torch.long, device=dev)
        if self.observation_mode == "one_hot":
            return OneHot(S, shape=(N, S), dtype=torch.float32, device=dev)
        lo = self._coords.min(0).values.expand(N, 2)
        hi = self._coords.max(0).values.expand(N, 2)
        return Bounded(lo, hi, shape=(N, 2), dtype=torch.float32, device=dev)

    def _make_specs(self):
        N, dev = self.batch_size[0], self.device
        bool_spec = Categorical(2, shape=(N, 1), dtype=torch.bool, device=dev)
        obs = Composite(
            observation=self._obs_spec(),
            final_observation=self._obs_spec(),
            inner_done=bool_spec.clone(),
            episode=Categorical(self.episodes_per_trial, shape=(N,), dtype=torch.long, device=dev),
            shape=(N,),
            device=dev,
        )
        if self.expose_task:
            obs["task"] = Unbounded(shape=(N, self.prior.param_dim), dtype=torch.float32, device=dev)
        self.observation_spec = obs
        if self.action_encoding == "categorical":
            self.action_spec = Categorical(self.num_actions, shape=(N,), dtype=torch.long, device=dev)
        else:
            self.action_spec = OneHot(self.num_actions, shape=(N, self.num_actions), device=dev)
        self.reward_spec = Unbounded(shape=(N, 1), dtype=torch.float32, device=dev)
        self.done_spec = Composite(
            done=bool_spec.clone(), terminated=bool_spec.clone(), truncated=bool_spec.clone(),
            shape=(N,), device=dev,
        )

    # ------------------------------------------------------------------ tasks
    def _write_tasks(self, task: TensorDictBase, slots: torch.Tensor) -> None:
        S, A = self.num_states, self.num_actions
        dev = self.device
        n = slots.numel()
        rows = (slots.view(-1, 1) * (S * A) + torch.arange(S * A, device=dev)).reshape(-1)
        probs = task["probs"].to(dev, torch.float64).reshape(n * S * A, -1)
        cdf = probs.cumsum(-1)
        cdf = cdf / cdf[:, -1:].clamp_min(1e-300)
        self._cdf[rows] = cdf.to(torch.float32)
        self._rew[rows] = task["rewards"].to(dev, torch.float32).reshape(n * S * A, -1)
        if self._std is not None:
            self._std[rows] = task["reward_std"].to(dev, torch.float32).reshape(n * S * A, -1)
        self._params[slots] = task["params"].to(dev, torch.float32).reshape(n, -1)

    def set_tasks(self, task: TensorDictBase, env_ids: torch.Tensor | None = None) -> None:
        """Put the sub-envs ``env_ids`` (default: all) on the given tasks (``[n]`` TensorDict as
        drawn by ``prior.sample``, e.g. ``GoalPrior.task_for_goals``) until their next trial starts;
        call it after a reset, e.g. to evaluate on every goal exactly once. Needs ``tasks="prior"``."""
        if self.fixed_task:
            raise ValueError("set_tasks needs an env built with tasks='prior' (this one runs one fixed task)")
        ids = _env_ids(env_ids, self.batch_size[0], self.device)
        if task.batch_size != torch.Size([ids.numel()]):
            raise ValueError(f"set_tasks: {ids.numel()} sub-envs but tasks of batch size {tuple(task.batch_size)}")
        # the tasks enter here: check them once (the step reads the tables as they are written)
        from brl_torchrl.planning.mdp import _row_atol

        n, S, A, K = ids.numel(), self.num_states, self.num_actions, self.num_successors
        tables = ("probs", "rewards") + (("reward_std",) if self._std is not None else ())
        for key in (*tables, "params"):
            if key not in task.keys():
                raise ValueError(f"set_tasks: the tasks have no {key!r} entry (tasks as drawn by prior.sample)")
            want = (n, S, A, K) if key != "params" else (n, self._params.shape[-1])
            if tuple(task[key].shape) != want:
                dims = "[n, S, A, K]" if key != "params" else "[n, param_dim]"
                raise ValueError(f"set_tasks: task[{key!r}] must be {dims} = {list(want)} for this env's prior "
                                 f"{self.prior.name!r}, got {tuple(task[key].shape)}")
        probs = task["probs"]
        if not bool((torch.isfinite(probs) & (probs >= 0)).all()):
            raise ValueError("set_tasks: task['probs'] must be finite and >= 0 (next-state probabilities)")
        sums = probs.sum(-1)
        off = (sums - 1).abs() > _row_atol(probs.dtype)
        if bool(off.any()):
            i, s_, a_ = torch.nonzero(off)[0].tolist()
            raise ValueError(f"set_tasks: the next-state distribution of task {i} at (s={s_}, a={a_}) sums to "
                             f"{sums[i, s_, a_].item():.6g}, expected 1 (within {_row_atol(probs.dtype):g})")
        for key in tables[1:]:
            bad = ~torch.isfinite(task[key]) | ((task[key] < 0) if key == "reward_std" else False)
            if bool(bad.any()):
                i, s_, a_, k_ = torch.nonzero(bad)[0].tolist()
                what = "finite and >= 0" if key == "reward_std" else "finite"
                raise ValueError(f"set_tasks: task[{key!r}] must be {what}, got {task[key][i, s_, a_, k_].item()} "
                                 f"at task {i}, (s={s_}, a={a_}, k={k_})")
        if "goal" in task.keys():
            goal = task["goal"]
            bad = (goal < 0) | (goal >= S) | (goal != goal.round() if goal.is_floating_point() else False)
            if bool(bad.any()):
                raise ValueError(f"set_tasks: goal {goal[bad][0].item()} is not a state in [0, {S})")
        self._write_tasks(task, self._task_index[ids])

    def current_tasks(self) -> TensorDict:
        """The parameter vectors of the sub-envs' current tasks, ``[N, D]`` (privileged)."""
        return self._params[self._task_index]

    def rng_state(self) -> dict:
        """The states of the env's random generators (transitions, task draws), for exact resumes."""
        return {"gen": self._gen.get_state(), "cpu_gen": self._cpu_gen.get_state()}

    def set_rng_state(self, state: dict) -> None:
        """Restore generator states saved by :meth:`rng_state`."""
        missing = {"gen", "cpu_gen"} - set(state)
        if missing:
            raise ValueError(f"rng state lacks {sorted(missing)}; expected the dict of "
                             f"TabularBAMDPEnv.rng_state()")
        self._gen.set_state(state["gen"])
        self._cpu_gen.set_state(state["cpu_gen"])

    def task_mdp(self, discount: float | None = None) -> SparseTabularMDP:
        """The MDPs of the sub-envs' current tasks as one ``[N]``-batched
        :class:`~brl_torchrl.planning.SparseTabularMDP` (float64), with the start distribution the env
        draws from (``start="uniform"``: every non-terminal state). Privileged: for oracles, exact
        optima and regret, never for a non-oracle agent."""
        S, A, K = self.num_states, self.num_actions, self.num_successors
        cdf = self._cdf.view(-1, S, A, K)[self._task_index].to(torch.float64)
        probs = torch.diff(cdf, dim=-1, prepend=torch.zeros_like(cdf[..., :1]))
        rewards = self._rew.view(-1, S, A, K)[self._task_index].to(torch.float64)
        return SparseTabularMDP(
            self._succ.view(S, A, K), probs, rewards, initial=self._init.to(torch.float64),
            terminal=self._terminal, discount=self.prior.discount if discount is None else discount,
            validate=False,
        )

    def _initial_states(self, n: int) -> torch.Tensor:
        if self._init_state is not None:
            return torch.full((n,), self._init_state, dtype=torch.long, device=self.device)
        u = torch.rand(n, 1, generator=self._gen, device=self.device)
        return (u > self._init_cdf).sum(-1).clamp_max(self.num_states - 1)

    def _encode(self, state: torch.Tensor) -> torch.Tensor:
        if self.observation_mode == "index":
            return state
        if self.observation_mode == "one_hot":
            return self._eye[state]
        return self._coords[state]

    # ------------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._gen.manual_seed(seed)
        self._cpu_gen.manual_seed(seed + 1)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        N = self.batch_size[0]
        dev = self.device
        mask = None
        if tensordict is not None:
            mask = tensordict.get("_reset", None)
        if mask is None:
            idx = torch.arange(N, device=dev)
        else:
            idx = mask.reshape(N).nonzero().squeeze(-1)
        n = idx.numel()
        if n and not self.fixed_task:
            self._write_tasks(self.prior.sample(n, self._cpu_gen), idx)
        if n:  # new tensors: the last step returned the old ones, which a rollout keeps
            self._state, self._t, self._episode = self._state.clone(), self._t.clone(), self._episode.clone()
            self._state[idx] = self._initial_states(n)
            self._t[idx] = 0
            self._episode[idx] = 0
        obs = self._encode(self._state)
        false = torch.zeros(N, 1, dtype=torch.bool, device=dev)
        out = {
            "observation": obs,
            "final_observation": obs.clone(),
            "inner_done": false.clone(),
            "episode": self._episode.clone(),
            "done": false.clone(),
            "terminated": false.clone(),
            "truncated": false,
        }
        if self.expose_task:
            out["task"] = self.current_tasks()
        return TensorDict(out, batch_size=self.batch_size, device=dev)

    def _step_compiled(self, action: torch.Tensor) -> TensorDictBase:
        """:meth:`_step` without a partial-step mask, by the compiled kernel, on the same draws."""
        N, K = self.batch_size[0], self.num_successors
        empty = np.empty(0, np.float32)
        u = torch.rand(N, 1, generator=self._gen).numpy().reshape(N) if K > 1 else empty
        kind = {"none": 0, "bernoulli": 1, "gaussian": 2}[self.prior.reward_noise]
        noise = empty
        if kind == 1:
            noise = torch.rand(N, generator=self._gen).numpy()
        elif kind == 2:
            noise = torch.randn(N, generator=self._gen).numpy()
        fixed = self._init_state is not None
        start_u = empty if fixed else torch.rand(N, 1, generator=self._gen).numpy().reshape(N)
        std = self._std.numpy() if self._std is not None else np.empty((0, K), np.float32)
        s_next, state, reward, inner_end, trial_end, terminated, truncated, t, episode = (
            torch.from_numpy(x) for x in self._compiled(
                self._state.numpy(), action.long().numpy(), self._task_index.numpy(), self._t.numpy(),
                self._episode.numpy(), self._cdf.numpy(), self._succ.numpy(), self._rew.numpy(), std, u, noise,
                kind, start_u, self._init_cdf.numpy(), self._init_state if fixed else -1, self._terminal.numpy(),
                self.horizon or 0, self.episodes_per_trial, self.num_actions))
        self._state, self._t, self._episode = state, t, episode
        out = {
            "observation": self._encode(state),
            "final_observation": self._encode(s_next),
            "inner_done": inner_end.unsqueeze(-1),
            "episode": episode,
            "reward": reward.unsqueeze(-1),
            "done": trial_end.unsqueeze(-1),
            "terminated": terminated.unsqueeze(-1),
            "truncated": truncated.unsqueeze(-1),
        }
        if self.expose_task:
            out["task"] = self.current_tasks()
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        N, A, K = self.batch_size[0], self.num_actions, self.num_successors
        if self.action_encoding == "one_hot":
            hot = action.long()
            if hot.shape[-1] != A or bool(((action != 0) & (action != 1)).any()) or bool((hot.sum(-1) != 1).any()):
                raise ValueError(f"TabularBAMDPEnv: a one-hot action must have {A} entries with exactly one 1, "
                                 f"got {action.tolist() if action.numel() <= 64 else tuple(action.shape)}")
            action = hot.argmax(-1)
        elif action.is_floating_point() or action.dtype == torch.bool:
            raise ValueError(f"TabularBAMDPEnv: an index action must be an integer tensor (the action spec's "
                             f"{self.action_spec.dtype}), got {action.dtype}: a fractional action would be "
                             f"truncated")
        elif bool(((action < 0) | (action >= A)).any()):
            bad = action.reshape(-1)[((action < 0) | (action >= A)).reshape(-1)]
            raise ValueError(f"TabularBAMDPEnv: action must lie in [0, {A}) (the action spec), got "
                             f"{bad[:8].tolist()}")
        active = partial_step_mask(tensordict, N, self.device)
        if active is None and self._compiled is not None:
            return self._step_compiled(action.reshape(N))
        s = self._state
        sa = s * A + action.reshape(N)
        row = self._task_index * (self.num_states * A) + sa
        if K == 1:
            k = torch.zeros_like(s)
        else:
            u = torch.rand(N, 1, generator=self._gen, device=self.device)
            k = (u > self._cdf[row]).sum(-1).clamp_max(K - 1)
        flat = row * K + k
        s_next = self._succ.reshape(-1)[sa * K + k]
        if active is not None:  # a skipped sub-env stays where it is (its draws above are discarded)
            s_next = torch.where(active, s_next, s)
        reward = self._rew.reshape(-1)[flat]
        noise = self.prior.reward_noise
        if noise == "bernoulli":
            reward = (torch.rand(N, generator=self._gen, device=self.device) < reward).float()
        elif noise == "gaussian":
            eps = torch.randn(N, generator=self._gen, device=self.device)
            reward = reward + self._std.reshape(-1)[flat] * eps
        t = self._t + (1 if active is None else active.long())
        inner_term = self._terminal[s_next]
        inner_end = inner_term if self.horizon is None else inner_term | (t >= self.horizon)
        if active is not None:
            inner_end = inner_end & active
        last = self._episode == self.episodes_per_trial - 1
        trial_end = inner_end & last
        restart = inner_end & ~last
        state = torch.where(restart, self._initial_states(N), s_next)
        self._state = state
        self._t = torch.where(inner_end, 0, t)
        self._episode = self._episode + restart.long()
        obs = self._encode(state)
        out = {
            "observation": obs,
            "final_observation": self._encode(s_next),
            "inner_done": inner_end.unsqueeze(-1),
            "episode": self._episode,
            "reward": reward.unsqueeze(-1),
            "done": trial_end.unsqueeze(-1),
            "terminated": (trial_end & inner_term).unsqueeze(-1),
            "truncated": (trial_end & ~inner_term).unsqueeze(-1),
        }
        if self.expose_task:
            out["task"] = self.current_tasks()
        if active is not None:
            skip_rows(out, tensordict, active)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)
