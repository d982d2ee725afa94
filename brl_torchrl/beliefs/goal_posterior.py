"""Exact posterior over the goal cell of a goal-search domain (:class:`~brl_torchrl.priors.GoalPrior`)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot
from torchrl.envs.transforms.utils import _get_reset

from brl_torchrl.encoding import default_next_observation_key, one_hot_argmax
from brl_torchrl.priors import GoalPrior

from brl_torchrl.transforms.utils import (EnvCheckedTransform, add_state_specs, next_key,
                                          refuse_reward_rewritten_before, reset_where, stack_time,
                                          stepped_rows_only, trial_starts)

__all__ = ["GoalPosterior", "GOAL_OBSERVATION_MODES", "goal_prior_probs"]

GOAL_OBSERVATION_MODES = ("index", "one_hot", "coords")


def goal_prior_probs(prior, what: str = "prior") -> torch.Tensor:
    """The goal distribution of a :class:`~brl_torchrl.priors.GoalPrior` over all ``S`` cells, float32 ``[S]``
    (``goal_cells`` drawn uniformly, zero elsewhere), or a clear error for any other prior."""
    if not isinstance(prior, GoalPrior):
        raise TypeError(f"{what} must be a GoalPrior (a goal-search domain such as "
                        f"brl_envs.domains.varibad_gridworld()), got {type(prior).__name__}")
    counts = torch.bincount(prior.goal_cells, minlength=prior.num_states).to(torch.float32)
    return counts / counts.sum()


def goal_observation_mode(spec, prior, key, what: str) -> str:
    """``"index"`` / ``"one_hot"`` / ``"coords"`` from an observation spec, or a clear error."""
    if isinstance(spec, Categorical):
        return "index"
    if isinstance(spec, OneHot):
        return "one_hot"
    if spec is not None and spec.dtype.is_floating_point and spec.shape[-1:] == (2,) \
            and prior.coords is not None:
        return "coords"
    raise ValueError(
        f"{what}: cannot read cells from the {key!r} observation spec ({type(spec).__name__}, "
        f"dtype {getattr(spec, 'dtype', None)}, shape {tuple(getattr(spec, 'shape', ()))}); allowed: "
        f"a Categorical state index, a OneHot state or float (x, y) coordinates of a grid prior "
        f"(observation_mode in {GOAL_OBSERVATION_MODES})"
    )


def cells_from_observation(value: torch.Tensor, mode: str, coords: torch.Tensor | None) -> torch.Tensor:
    """Cell indices ``[*B]`` of observations in ``mode`` (coordinates: the nearest row of ``coords``)."""
    if mode == "index":
        return value.long()
    if mode == "one_hot":
        return one_hot_argmax(value)
    flat = value.reshape(-1, 1, value.shape[-1]).to(coords.dtype)
    return (flat - coords.unsqueeze(0)).abs().sum(-1).argmin(-1).reshape(value.shape[:-1])


class GoalPosterior(EnvCheckedTransform):
    """Per-sub-env exact posterior over the goal cell of a goal-search domain.

    With ``b_0(g) = p(g)`` (uniform over ``prior.goal_cells``), reaching cell ``c`` with reward ``r``
    gives ``b'(g) = δ_{g=c}`` if ``r = r_goal`` and ``b'(g) ∝ b(g) 1[g ≠ c]`` otherwise. The posterior
    is carried in the tensordict (``goal_posterior``, float32 ``[*B, S]`` over all cells, zero off the
    candidates), declared in the observation and state specs, written at reset and every step, and
    reset to the prior only for the sub-envs whose trial starts (the env's inner-episode ends are not
    resets). The cell reached is read from ``final_observation`` when the env has it (the state reached
    before an in-step inner-episode reset). Observations may be state indices, one-hot states or grid
    coordinates (mapped to cells by ``prior.coords``); the reward is read as "goal" when it is closer
    to ``prior.goal_reward`` than to ``prior.step_reward``.

    On stored data (``forward``, e.g. as a replay-buffer transform) it recomputes the posterior along
    trajectories ``[*B, T]`` (time last) from ``("next", final_observation | observation)`` and
    ``("next", reward)``, restarting from the prior where a trial starts
    (:func:`~brl_torchrl.transforms.trial_starts`), and writes it at the root (before the step) and
    under ``"next"`` (after it). Without an env the observation mode is read from the data (an index
    per step, a one-hot of ``S`` cells, or ``(x, y)`` coordinates) unless ``observation_mode`` is given.

    Args:
        prior: the env's :class:`~brl_envs.GoalPrior`.
        observation_mode: one of ``GOAL_OBSERVATION_MODES``; inferred from the env's spec when omitted.
        observation_key, next_observation_key, reward_key, posterior_key: keys (``next_observation_key``
            defaults to ``final_observation`` when the env provides it, else ``observation_key``).

    Paper: Zintgraf et al. (2020), variBAD (the belief of its gridworld is this posterior).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import varibad_gridworld
        >>> from brl_torchrl.beliefs.goal_posterior import GoalPosterior
        >>> prior = varibad_gridworld()
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 2, episodes_per_trial=4, horizon=15, tasks="prior",
        ...                                      seed=0), GoalPosterior(prior))
        >>> td = env.reset()
        >>> (td["goal_posterior"] > 0).sum(-1)  # 21 candidate goals
        tensor([21, 21])
    """

    def __init__(
        self,
        prior,
        *,
        observation_mode: str | None = None,
        observation_key="observation",
        next_observation_key=None,
        reward_key="reward",
        posterior_key="goal_posterior",
    ):
        probs = goal_prior_probs(prior, "GoalPosterior: prior")
        if observation_mode is not None and observation_mode not in GOAL_OBSERVATION_MODES:
            raise ValueError(f"GoalPosterior: observation_mode must be one of {GOAL_OBSERVATION_MODES} or None "
                             f"(inferred from the env), got {observation_mode!r}")
        if observation_mode == "coords" and prior.coords is None:
            raise ValueError(f"GoalPosterior: observation_mode='coords' needs a grid prior with coordinates; "
                             f"{prior.name} has none")
        super().__init__(in_keys=[observation_key, reward_key], out_keys=[posterior_key])
        self.prior = prior
        self.num_states = prior.num_states
        self.goal_reward, self.step_reward = float(prior.goal_reward), float(prior.step_reward)
        self._mode_arg = observation_mode
        self.observation_mode = observation_mode
        self.observation_key, self.reward_key, self.posterior_key = observation_key, reward_key, posterior_key
        self._next_obs_key_arg = next_observation_key
        self.next_observation_key = next_observation_key or observation_key
        self.register_buffer("prior_probs", probs)
        coords = prior.coords if prior.coords is not None else torch.zeros(0, 2)
        self.register_buffer("coords", torch.as_tensor(coords, dtype=torch.float32))
        self._checked = False

    # --------------------------------------------------------------- env checks
    def _check_env(self, parent) -> None:
        obs_specs = parent.full_observation_spec
        spec = obs_specs.get(self.observation_key, None)
        if spec is None:
            raise ValueError(f"GoalPosterior: the env has no {self.observation_key!r} observation "
                             f"(observation_key); it has {list(obs_specs.keys())}")
        mode = goal_observation_mode(spec, self.prior, self.observation_key, "GoalPosterior")
        if self._mode_arg is not None and self._mode_arg != mode:
            raise ValueError(f"GoalPosterior: observation_mode={self._mode_arg!r} but the env's "
                             f"{self.observation_key!r} spec is {mode!r}")
        n_spec = spec.space.n if mode in ("index", "one_hot") else None
        if n_spec is not None and int(n_spec) != self.num_states:
            raise ValueError(f"GoalPosterior: the prior has {self.num_states} cells but the env's "
                             f"{self.observation_key!r} spec has {int(n_spec)} states")
        if self.reward_key not in parent.full_reward_spec.keys():
            raise ValueError(f"GoalPosterior: the env has no {self.reward_key!r} reward (reward_key)")
        refuse_reward_rewritten_before("GoalPosterior", parent, self.reward_key)
        nk = self._next_obs_key_arg
        if nk is None:
            nk = default_next_observation_key(parent, self.observation_key)
        elif nk not in obs_specs.keys():
            raise ValueError(f"GoalPosterior: the env has no {nk!r} observation (next_observation_key)")
        self.next_observation_key = nk
        self.observation_mode = mode
        self._checked = True

    # --------------------------------------------------------------- posterior maths
    def cells(self, value: torch.Tensor) -> torch.Tensor:
        """Cell indices ``[*B]`` of observations of the env."""
        return cells_from_observation(value, self.observation_mode, self.coords)

    def update(self, posterior: torch.Tensor, cell: torch.Tensor, reward: torch.Tensor) -> torch.Tensor:
        """``b'`` from ``b [n, S]`` after reaching ``cell [n]`` with ``reward [n]``."""
        found = (reward - self.goal_reward).abs() < (reward - self.step_reward).abs()
        hit = torch.nn.functional.one_hot(cell, self.num_states).bool()
        support = (posterior > 0) & ~hit
        support = torch.where(found.unsqueeze(-1), hit, support)
        weights = self.prior_probs.to(posterior.device) * support
        total = weights.sum(-1, keepdim=True)
        bad = total.squeeze(-1) <= 0
        if bool(bad.any()):
            i = int(torch.nonzero(bad)[0])
            what = "the goal found" if bool(found[i]) else "no goal left"
            raise ValueError(f"GoalPosterior: sub-env {i} reached cell {int(cell[i])} with reward "
                             f"{float(reward[i])}: {what} is impossible under the prior (is the env's prior "
                             f"the transform's?)")
        return weights / total

    # --------------------------------------------------------------- specs
    def _spec(self, batch, device) -> Composite:
        return Composite({self.posterior_key: Bounded(0.0, 1.0, shape=(*batch, self.num_states),
                                                      dtype=torch.float32, device=device)},
                         shape=batch, device=device)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        if parent is not None and not self._checked:
            self._check_env(parent)
        observation_spec.update(self._spec(observation_spec.shape, observation_spec.device))
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        parent = self.parent
        if parent is not None and not self._checked:
            self._check_env(parent)
        return add_state_specs(input_spec, self._spec(input_spec.shape, input_spec.device))

    # --------------------------------------------------------------- TorchRL hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        device = tensordict_reset.device or self.prior_probs.device
        fresh = self.prior_probs.to(device).expand(*batch, self.num_states)
        old = tensordict.get(self.posterior_key, None) if tensordict is not None else None
        reset = _get_reset("_reset", tensordict) if tensordict is not None else None
        if old is None or reset is None:
            new = fresh.clone()
        else:
            new = reset_where(reset, old, fresh)
        tensordict_reset.set(self.posterior_key, new)
        return tensordict_reset

    @stepped_rows_only
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        post = tensordict.get(self.posterior_key)
        batch = post.shape[:-1]
        cell = self.cells(next_tensordict.get(self.next_observation_key)).reshape(-1)
        reward = next_tensordict.get(self.reward_key).reshape(-1).to(torch.float32)
        new = self.update(post.reshape(-1, self.num_states), cell.to(post.device), reward.to(post.device))
        next_tensordict.set(self.posterior_key, new.reshape(*batch, self.num_states))
        return next_tensordict

    def _data_mode(self, value: torch.Tensor, batch_ndim: int) -> str:
        if self.observation_mode is not None:
            return self.observation_mode
        if value.ndim == batch_ndim:
            return "index"
        if value.shape[-1] == 2 and value.dtype.is_floating_point and self.coords.numel() \
                and self.num_states != 2:
            return "coords"
        return "one_hot"

    def data_cells(self, value: torch.Tensor, batch_ndim: int) -> torch.Tensor:
        """Cell indices of stored observations ``value`` whose leading ``batch_ndim`` dims are the batch (the
        observation mode of the env, or read from the data as ``forward`` does)."""
        return cells_from_observation(value, self._data_mode(value, batch_ndim), self.coords)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Recompute the goal posterior of stored trajectories ``[*B, T]`` (see the class docstring)."""
        td = tensordict
        start = trial_starts(td)
        nk = self.next_observation_key if self._checked else next_key(td, self._next_obs_key_arg,
                                                                      self.observation_key)
        value = td.get(("next", nk))
        cell = self.data_cells(value, td.batch_dims)
        reward = td.get(("next", self.reward_key)).to(torch.float32)
        batch = cell.shape
        fresh = self.prior_probs.to(reward.device).expand(*batch[:-1], self.num_states)
        cur, pre, post = fresh, [], []
        for t in range(batch[-1]):
            cur = reset_where(start[..., t], cur, fresh)
            pre.append(cur)
            new = self.update(cur.reshape(-1, self.num_states), cell[..., t].reshape(-1).to(cur.device),
                              reward[..., t, :].reshape(-1))
            cur = new.reshape(*batch[:-1], self.num_states)
            post.append(cur)
        td.set(self.posterior_key, stack_time(pre, td))
        td.set(("next", self.posterior_key), stack_time(post, td))
        return td
