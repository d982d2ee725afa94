"""Count-based exploration bonuses: BEB (Kolter & Ng 2009) and MBIE-EB (Strehl & Littman 2008)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset

from brl_torchrl.encoding import check_indices, discrete_size, to_index
from brl_torchrl.posteriors.dirichlet import _positive_size

from brl_torchrl.transforms.utils import data_index, reset_where, segment_cumsum, stepped_rows_only, trial_starts
from .dirichlet import DirichletBelief

__all__ = ["BONUS_KINDS", "exploration_bonus", "ExplorationBonus"]

BONUS_KINDS = ("beb", "mbie_eb")


def exploration_bonus(counts: torch.Tensor, beta: float, kind: str = "beb") -> torch.Tensor:
    """``β / (1 + n)`` (BEB) or ``β / √max(n, 1)`` (MBIE-EB) for visit counts ``n``."""
    if kind == "beb":
        return beta / (1.0 + counts)
    if kind == "mbie_eb":
        return beta / counts.clamp_min(1.0).sqrt()
    raise ValueError(f"bonus kind must be one of {BONUS_KINDS}, got {kind!r}")


def check_beta(beta) -> float:
    if not isinstance(beta, (int, float)) or isinstance(beta, bool) or not 0 <= beta < float("inf"):
        raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
    return float(beta)


class ExplorationBonus(Transform):
    """Adds a count-based exploration bonus to the reward: ``r + β/(1+n(s,a))`` (BEB) or
    ``r + β/√n(s,a)`` (MBIE-EB), with ``n(s,a)`` counting the visits of ``(s, a)`` including the
    current one. The extrinsic reward is kept under ``extrinsic_reward_key``.

    Counts come from a :class:`DirichletBelief` placed before this transform (``belief=``; ``n(s,a)``
    is then the number of observations of the parameter group of ``(s, a)``, i.e. the visits of
    ``(s, a)`` for an untied model) or are kept by the transform itself in
    ``bonus_counts [*B, S, A]``, reset at trial start only (on a plain env, wrap it in
    :class:`~brl_torchrl.transforms.TrialEnv` to keep the counts across the env's episodes).

    On stored data (``forward``, e.g. as a replay-buffer transform) it relabels trajectories
    ``[*B, T]`` (time last): the counts restart where a trial starts
    (:func:`~brl_torchrl.transforms.trial_starts`), ``bonus_counts`` is written at the root (before the
    step) and under ``"next"`` (after it), and the bonus is added to ``("next", extrinsic_reward)``
    when the data has it (relabelling is idempotent), else to ``("next", reward)``. With ``belief=``
    run the belief's ``forward`` first (e.g. ``Compose(belief, bonus)``). Without an env give
    ``num_states``/``num_actions`` (or ``belief=``).

    Papers: Kolter & Ng (2009), "Near-Bayesian exploration in polynomial time";
    Strehl & Littman (2008), "An analysis of model-based interval estimation for MDPs".

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.beliefs import ExplorationBonus
        >>> env = TransformedEnv(TabularBAMDPEnv(chain(), 2, seed=0), ExplorationBonus(beta=1.0))
        >>> td = env.rollout(3)
        >>> bool(((td["next", "reward"] - td["next", "extrinsic_reward"]) > 0).all())
        True
    """

    #: it adds its bonus to ``reward_key``: a belief of the env's reward must come before it
    rewrites_reward = True

    def __init__(
        self,
        beta: float,
        kind: str = "beb",
        *,
        belief: DirichletBelief | None = None,
        observation_key="observation",
        action_key="action",
        reward_key="reward",
        extrinsic_reward_key="extrinsic_reward",
        counts_key="bonus_counts",
        num_states: int | None = None,
        num_actions: int | None = None,
    ):
        super().__init__(in_keys=[reward_key], out_keys=[reward_key, extrinsic_reward_key])
        self.beta = check_beta(beta)
        if kind not in BONUS_KINDS:
            raise ValueError(f"kind must be one of {BONUS_KINDS}, got {kind!r}")
        if belief is not None and not isinstance(belief, DirichletBelief):
            raise TypeError(f"belief must be a DirichletBelief, got {type(belief).__name__}")
        self.kind = kind
        self.belief = [belief]  # a list: do not register the belief as a sub-module
        self.observation_key, self.action_key = observation_key, action_key
        self.reward_key, self.extrinsic_reward_key = reward_key, extrinsic_reward_key
        self.counts_key = counts_key
        self._sizes = None
        self._obs_spec = self._act_spec = None
        if belief is not None and belief.built:
            self._data_sizes = (belief.num_states, belief.num_actions)
        elif num_states is not None and num_actions is not None:
            _positive_size("ExplorationBonus: num_states", num_states)
            _positive_size("ExplorationBonus: num_actions", num_actions)
            self._data_sizes = (num_states, num_actions)
        else:
            self._data_sizes = None

    def _check_env(self):
        parent = self.parent
        if parent is None:
            return
        self._obs_spec = parent.full_observation_spec[self.observation_key]
        self._act_spec = parent.full_action_spec[self.action_key]
        S = discrete_size(self._obs_spec, "ExplorationBonus: observation", self.observation_key)
        A = discrete_size(self._act_spec, "ExplorationBonus: action", self.action_key)
        self._sizes = (S, A)
        belief = self.belief[0]
        if belief is not None and belief.counts_key not in parent.full_observation_spec.keys():
            raise ValueError("ExplorationBonus(belief=...): put the DirichletBelief before the bonus "
                             "in the transform chain")

    def set_container(self, container) -> None:
        super().set_container(container)
        self._check_env()

    def _own_counts(self) -> bool:
        return self.belief[0] is None

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self._sizes is None:
            self._check_env()
        if self._own_counts():
            observation_spec[self.counts_key] = Unbounded(
                (*observation_spec.shape, *self._sizes), device=observation_spec.device)
        return observation_spec

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        reward_spec[self.extrinsic_reward_key] = reward_spec[self.reward_key].clone()
        return reward_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        if self._sizes is None:
            self._check_env()
        if self._own_counts():
            state_spec = input_spec["full_state_spec"]
            if state_spec is None:
                state_spec = Composite(shape=input_spec.shape, device=input_spec.device)
            state_spec[self.counts_key] = Unbounded((*input_spec.shape, *self._sizes),
                                                    device=input_spec.device)
            input_spec["full_state_spec"] = state_spec
        return input_spec

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self._own_counts():
            batch = tensordict_reset.batch_size
            old = tensordict.get(self.counts_key, None) if tensordict is not None else None
            if old is None:
                new = torch.zeros(*batch, *self._sizes, device=tensordict_reset.device)
            else:
                reset = _get_reset("_reset", tensordict)
                new = reset_where(reset, old, torch.zeros(()))
            tensordict_reset.set(self.counts_key, new)
        return tensordict_reset

    @stepped_rows_only
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        s = to_index(tensordict.get(self.observation_key), self._obs_spec).reshape(-1)
        a = to_index(tensordict.get(self.action_key), self._act_spec).reshape(-1)
        rows = torch.arange(s.numel(), device=s.device)
        belief = self.belief[0]
        if belief is None:
            counts = tensordict.get(self.counts_key)
            batch = counts.shape[:-2]
            flat = counts.reshape(s.numel(), -1).clone()
            flat[rows, s * self._sizes[1] + a] += 1
            n = flat[rows, s * self._sizes[1] + a]
            next_tensordict.set(self.counts_key, flat.reshape(*batch, *self._sizes))
        else:
            totals = belief.posterior.group_totals(next_tensordict.get(belief.counts_key))
            n = totals.reshape(s.numel(), -1)[rows, s * belief.num_actions + a]
        reward = next_tensordict.get(self.reward_key)
        bonus = exploration_bonus(n, self.beta, self.kind).reshape(reward.shape).to(reward.dtype)
        next_tensordict.set(self.extrinsic_reward_key, reward)
        next_tensordict.set(self.reward_key, reward + bonus)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel stored trajectories ``[*B, T]`` with the bonus (see the class docstring)."""
        td = tensordict
        bd = td.batch_dims
        start = trial_starts(td)
        belief = self.belief[0]
        sizes = self._sizes or self._data_sizes
        if sizes is None and belief is not None and belief.built:
            sizes = (belief.num_states, belief.num_actions)
        if sizes is None:
            raise RuntimeError("ExplorationBonus.forward: give num_states/num_actions (or belief=), or attach "
                               "the transform to an env first")
        S, A = sizes
        s = data_index(td.get(self.observation_key), self._obs_spec, bd)
        a = data_index(td.get(self.action_key), self._act_spec, bd)
        check_indices("ExplorationBonus.forward", s, S, "states")
        check_indices("ExplorationBonus.forward", a, A, "actions")
        sa = (s * A + a).unsqueeze(-1)
        nxt = td.get("next")
        if belief is None:
            delta = torch.nn.functional.one_hot(s * A + a, S * A).to(torch.float32)
            before, after = segment_cumsum(delta, start.to(delta.device))
            td.set(self.counts_key, before.reshape(*s.shape, S, A))
            nxt.set(self.counts_key, after.reshape(*s.shape, S, A))
            n = after.gather(-1, sa).squeeze(-1)
        else:
            counts = nxt.get(belief.counts_key, None)
            if counts is None:
                raise KeyError(f"ExplorationBonus.forward(belief=...): the data has no ('next', "
                               f"{belief.counts_key!r}); run the belief's forward first (Compose(belief, bonus))")
            totals = belief.posterior.group_totals(counts).flatten(-2)
            n = totals.gather(-1, sa).squeeze(-1)
        reward = nxt.get(self.extrinsic_reward_key, None)
        if reward is None:
            reward = nxt.get(self.reward_key)
        bonus = exploration_bonus(n, self.beta, self.kind).reshape(reward.shape).to(reward.dtype)
        nxt.set(self.extrinsic_reward_key, reward)
        nxt.set(self.reward_key, reward + bonus)
        return td
