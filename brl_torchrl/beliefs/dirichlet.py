"""Dirichlet beliefs over tabular transition models, with parameter tying and reward posteriors."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite, OneHot, Unbounded
from torchrl.envs.transforms.utils import _get_reset

from ._state import EnvCheckedTransform, add_state_specs, reset_where

__all__ = ["TransitionTying", "DirichletBelief", "REWARD_MODELS", "BELIEF_OUTPUTS", "discrete_size"]

REWARD_MODELS = ("none", "beta", "normal_gamma")
BELIEF_OUTPUTS = ("counts", "mean", "features")


def discrete_size(spec, what: str, key) -> int:
    """Number of values of a discrete (Categorical / OneHot) spec, or a clear error."""
    if isinstance(spec, Categorical):
        return int(spec.space.n)
    if isinstance(spec, OneHot):
        return int(spec.space.n)
    raise ValueError(
        f"{what}: the {key!r} spec must be discrete (Categorical or OneHot) with a known number "
        f"of values, got {type(spec).__name__} (dtype {getattr(spec, 'dtype', None)}, shape "
        f"{tuple(getattr(spec, 'shape', ()))}); continuous {what.split(':')[0]} inputs cannot be "
        f"counted -- discretise them first"
    )


def _as_index(value: torch.Tensor, spec) -> torch.Tensor:
    """Index of a Categorical or one-hot value (callers flatten the batch dims)."""
    if isinstance(spec, OneHot):
        return value.long().argmax(-1)
    return value.long()


@dataclass
class TransitionTying:
    """Parameter tying of Dirichlet transition models (Poupart et al. 2006).

    ``group[s, a]`` is the Dirichlet parameter group of ``(s, a)`` and ``successors[s, a, k]`` the
    next state that outcome ``k`` of that group leads to from ``(s, a)`` (``-1``: the outcome is
    impossible from ``(s, a)``). An observed ``(s, a, s')`` increments the count of outcome ``k``
    of group ``group[s, a]`` where ``successors[s, a, k] = s'``.

    ``TransitionTying.full(S, A)`` is the untied model: one group per ``(s, a)``, outcomes = all
    next states.
    """

    group: torch.Tensor
    successors: torch.Tensor

    def __post_init__(self):
        self.group = torch.as_tensor(self.group).long()
        self.successors = torch.as_tensor(self.successors).long()
        if self.successors.ndim != 3:
            raise ValueError(f"tying: successors must be [S, A, K], got {tuple(self.successors.shape)}")
        S, A, K = self.successors.shape
        if self.group.shape != (S, A):
            raise ValueError(f"tying: group must be [S, A] = [{S}, {A}], got {tuple(self.group.shape)}")
        missing = self.group < 0
        if missing.any():
            s, a = torch.nonzero(missing)[0].tolist()
            raise ValueError(
                f"tying: (s={s}, a={a}) has no parameter group; the tying map must cover every "
                f"transition (group ids in [0, G))"
            )
        if ((self.successors < -1) | (self.successors >= S)).any():
            raise ValueError(f"tying: successors must be states in [0, {S}) or -1 (impossible)")
        none = (self.successors < 0).all(-1)
        if none.any():
            s, a = torch.nonzero(none)[0].tolist()
            raise ValueError(f"tying: (s={s}, a={a}) has no possible next state")
        # an outcome must lead to one state only: the same s' twice in a row would be ambiguous
        srt = self.successors.sort(-1).values
        dup = (srt[..., 1:] == srt[..., :-1]) & (srt[..., 1:] >= 0)
        if dup.any():
            s, a, _ = torch.nonzero(dup)[0].tolist()
            raise ValueError(f"tying: (s={s}, a={a}) lists the same next state for two outcomes")

    @property
    def num_states(self) -> int:
        return self.successors.shape[0]

    @property
    def num_actions(self) -> int:
        return self.successors.shape[1]

    @property
    def num_outcomes(self) -> int:
        return self.successors.shape[2]

    @property
    def num_groups(self) -> int:
        return int(self.group.max()) + 1

    @property
    def valid(self) -> torch.Tensor:
        """``[S, A, K]``: outcome ``k`` is possible from ``(s, a)``."""
        return self.successors >= 0

    def group_valid(self) -> torch.Tensor:
        """``[G, K]``: outcome ``k`` of group ``g`` is possible from some member ``(s, a)``."""
        out = torch.zeros(self.num_groups, self.num_outcomes, dtype=torch.bool)
        out.index_put_((self.group.reshape(-1),), self.valid.reshape(-1, self.num_outcomes),
                       accumulate=True)
        return out

    def outcome_index(self) -> torch.Tensor:
        """``[S, A, S]``: the outcome ``k`` of ``(s, a) → s'``, or -1 when the map does not allow it."""
        S, A, K = self.successors.shape
        table = torch.full((S, A, S), -1, dtype=torch.long)
        s_idx, a_idx, k_idx = torch.nonzero(self.valid, as_tuple=True)
        table[s_idx, a_idx, self.successors[s_idx, a_idx, k_idx]] = k_idx
        return table

    @classmethod
    def full(cls, num_states: int, num_actions: int) -> "TransitionTying":
        S, A = num_states, num_actions
        return cls(torch.arange(S * A).view(S, A), torch.arange(S).expand(S, A, S).clone())

    @classmethod
    def from_prior(cls, prior) -> tuple["TransitionTying", torch.Tensor]:
        """The tying structure and prior pseudo-counts ``[G, K]`` of a
        :class:`~brl_envs.DirichletMDPPrior`. Outcomes with pseudo-count 0 become impossible, and
        known ``(s, a)`` pairs (group -1) get a single-outcome group of their own."""
        succ = prior.successors.clone()
        group = prior.group.clone()
        alpha = prior.alpha.clone()
        K = succ.shape[-1]
        extra = []
        for s, a in torch.nonzero(group < 0).tolist():
            row = prior.known_probs[s, a] > 0
            group[s, a] = alpha.shape[0] + len(extra)
            extra.append(row.to(alpha.dtype))
            succ[s, a] = torch.where(row, succ[s, a], -1)
        if extra:
            alpha = torch.cat([alpha, torch.stack(extra)], 0)
        possible = alpha[group] > 0
        succ = torch.where(possible, succ, -1)
        alpha = torch.where(alpha > 0, alpha, torch.zeros(()).to(alpha))
        return cls(group, succ), alpha.reshape(-1, K)


class DirichletBelief(EnvCheckedTransform):
    """Per-sub-env Dirichlet posterior over transitions, optionally with a reward posterior.

    Transitions: ``θ_g ~ Dirichlet(α_g + n_g)`` for each tied parameter group ``g`` (untied:
    one group per ``(s, a)``), where ``n_g[k]`` counts the observed ``(s, a, s')`` mapped to outcome
    ``k`` of ``g``. Rewards (``reward_model``): ``"none"`` (known rewards), ``"beta"`` (Bernoulli
    rewards, ``Beta(a0 + Σr, b0 + Σ(1-r))`` per ``(s, a)``), or ``"normal_gamma"`` (Gaussian rewards
    with a Normal-Gamma ``(μ0, λ0, a0, b0)`` prior per ``(s, a)``).

    The statistics are carried in the tensordict (``transition_counts [*B, G, K]`` and
    ``reward_stats [*B, S, A, 2|3]``), declared in the observation and state specs, updated in
    ``_step`` from ``(s_t, a_t, r_{t+1}, s_{t+1})`` and zeroed for a sub-env only when it is reset,
    i.e. at trial start (the env's inner-episode ends are not resets). ``s_{t+1}`` is read from
    ``final_observation`` when the env provides it (the state reached before an in-step reset).

    Outputs (``outputs``): ``"counts"`` (the statistics themselves), ``"mean"``
    (``transition_mean [*B, S, A, S]``, the posterior-mean model), ``"features"``
    (``belief [*B, D]``: posterior-mean group parameters, ``1/(1+n_g)`` per group, and with a reward
    model the posterior-mean reward and ``1/(1+n(s,a))``).

    Args:
        num_states, num_actions: sizes; inferred from the env's specs when omitted.
        prior_counts: Dirichlet pseudo-counts, a positive float (symmetric) or a ``[G, K]`` tensor.
        tying: a :class:`TransitionTying` (default: untied).
        reward_model: one of ``REWARD_MODELS``; ``reward_prior`` gives ``(a0, b0)`` for ``"beta"`` and
            ``(μ0, λ0, a0, b0)`` for ``"normal_gamma"``.
        outputs: a subset of ``BELIEF_OUTPUTS``.
        observation_key, action_key, reward_key: input keys; observations and actions may be
            Categorical indices or one-hot.

    Paper: Dearden, Friedman & Andre (1999); Poupart et al. (2006) for tying.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.beliefs import DirichletBelief
        >>> prior = chain(prior="tied")
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 4, horizon=10, seed=0),
        ...                      DirichletBelief.from_prior(prior))
        >>> td = env.rollout(10)
        >>> td["next", "transition_counts"][:, -1].sum((-1, -2))  # one count per step
        tensor([10., 10., 10., 10.])
    """

    def __init__(
        self,
        num_states: int | None = None,
        num_actions: int | None = None,
        *,
        prior_counts: float | torch.Tensor = 1.0,
        tying: TransitionTying | None = None,
        reward_model: str = "none",
        reward_prior: Sequence[float] | None = None,
        outputs: Sequence[str] = ("counts",),
        observation_key="observation",
        action_key="action",
        reward_key="reward",
        next_observation_key=None,
        counts_key="transition_counts",
        reward_stats_key="reward_stats",
        mean_key="transition_mean",
        features_key="belief",
    ):
        super().__init__(in_keys=[observation_key, action_key], out_keys=[counts_key])
        if reward_model not in REWARD_MODELS:
            raise ValueError(f"reward_model must be one of {REWARD_MODELS}, got {reward_model!r}")
        outputs = tuple(outputs)
        bad = [o for o in outputs if o not in BELIEF_OUTPUTS]
        if bad or not outputs:
            raise ValueError(f"outputs must be a non-empty subset of {BELIEF_OUTPUTS}, got {outputs}")
        for name, v in (("num_states", num_states), ("num_actions", num_actions)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if tying is not None:
            if num_states is not None and num_states != tying.num_states:
                raise ValueError(f"num_states={num_states} but the tying map has {tying.num_states}")
            if num_actions is not None and num_actions != tying.num_actions:
                raise ValueError(f"num_actions={num_actions} but the tying map has {tying.num_actions}")
            num_states, num_actions = tying.num_states, tying.num_actions
        self.num_states, self.num_actions = num_states, num_actions
        self._tying_arg = tying
        self._prior_arg = prior_counts
        self._check_prior_counts(prior_counts)
        self.reward_model = reward_model
        self.reward_prior = self._reward_prior(reward_model, reward_prior)
        self.outputs = outputs
        self.observation_key, self.action_key, self.reward_key = observation_key, action_key, reward_key
        self._next_obs_key_arg = next_observation_key
        self.counts_key, self.reward_stats_key = counts_key, reward_stats_key
        self.mean_key, self.features_key = mean_key, features_key
        self._built = False
        if num_states is not None and num_actions is not None:
            self._build()

    # --------------------------------------------------------------- construction helpers
    @classmethod
    def from_prior(cls, prior, **kwargs) -> "DirichletBelief":
        """The belief matching a :class:`~brl_envs.DirichletMDPPrior`: its tying structure and
        pseudo-counts, and its reward model (Beta / Normal-Gamma priors carried over)."""
        tying, alpha = TransitionTying.from_prior(prior)
        if getattr(prior, "belief_alpha", None) is not None:  # e.g. BBRL's inaccurate prior
            tying = TransitionTying.full(prior.num_states, prior.num_actions)
            alpha = prior.belief_alpha.reshape(-1, prior.num_states)
        rp = prior.reward_prior
        if rp is not None and "reward_model" not in kwargs:
            if rp.noise == "bernoulli":
                kwargs["reward_model"] = "beta"
                kwargs.setdefault("reward_prior", (float(rp.alpha.mean()), float(rp.beta.mean())))
            else:
                kwargs["reward_model"] = "normal_gamma"
                kwargs.setdefault("reward_prior", (float(rp.mu0), float(rp.lam), float(rp.a), float(rp.b)))
        return cls(tying=tying, prior_counts=alpha, **kwargs)

    @staticmethod
    def _check_prior_counts(prior_counts):
        p = torch.as_tensor(prior_counts, dtype=torch.float64)
        if torch.isnan(p).any() or torch.isinf(p).any():
            raise ValueError("prior_counts must be finite")
        if p.ndim == 0 and p <= 0:
            raise ValueError(f"prior_counts must be > 0 (Dirichlet pseudo-counts), got {float(p)}")
        if (p < 0).any():
            raise ValueError("prior_counts must be > 0: found a negative pseudo-count")

    @staticmethod
    def _reward_prior(model, prior):
        if model == "none":
            return None
        default = {"beta": (1.0, 1.0), "normal_gamma": (0.0, 1.0, 1.0, 1.0)}[model]
        prior = tuple(float(x) for x in (prior if prior is not None else default))
        if len(prior) != len(default):
            names = "(a0, b0)" if model == "beta" else "(mu0, lambda0, a0, b0)"
            raise ValueError(f"reward_prior for {model!r} must be {names}, got {prior}")
        positive = prior if model == "beta" else prior[1:]
        if any(x <= 0 for x in positive):
            raise ValueError(f"reward_prior {prior}: the pseudo-counts / scales must be > 0")
        return prior

    def _build(self):
        S, A = self.num_states, self.num_actions
        tying = self._tying_arg or TransitionTying.full(S, A)
        G, K = tying.num_groups, tying.num_outcomes
        p = torch.as_tensor(self._prior_arg, dtype=torch.float32)
        gvalid = tying.group_valid()
        if p.ndim == 0:
            alpha = torch.where(gvalid, p, torch.zeros(()))
        else:
            if p.shape != (G, K):
                raise ValueError(f"prior_counts must be a float or a [G, K] = [{G}, {K}] tensor, "
                                 f"got shape {tuple(p.shape)}")
            bad = gvalid & (p <= 0)
            if bad.any():
                g, k = torch.nonzero(bad)[0].tolist()
                raise ValueError(f"prior_counts must be > 0 for every possible outcome; group {g}, "
                                 f"outcome {k} has {p[g, k].item()}")
            alpha = torch.where(gvalid, p, torch.zeros(()))
        self.tying = tying
        self.register_buffer("prior_alpha", alpha)
        self.register_buffer("_group", tying.group.clone())
        self.register_buffer("_outcome", tying.outcome_index())
        self.register_buffer("_succ", torch.where(tying.valid, tying.successors,
                                                  torch.arange(S).view(S, 1, 1)))
        self.register_buffer("_valid", tying.valid.clone())
        self._built = True

    # --------------------------------------------------------------- env checks
    def _check_env(self, parent) -> None:
        obs_spec = parent.full_observation_spec.get(self.observation_key, None)
        if obs_spec is None:
            raise ValueError(f"DirichletBelief: the env has no {self.observation_key!r} observation")
        act_spec = parent.full_action_spec.get(self.action_key, None)
        if act_spec is None:
            raise ValueError(f"DirichletBelief: the env has no {self.action_key!r} action")
        S = discrete_size(obs_spec, "DirichletBelief: observation", self.observation_key)
        A = discrete_size(act_spec, "DirichletBelief: action", self.action_key)
        if self._built and (S, A) != (self.num_states, self.num_actions):
            raise ValueError(
                f"DirichletBelief was built for {self.num_states} states x {self.num_actions} "
                f"actions but the env has {S} x {A}"
            )
        self._obs_spec, self._act_spec = obs_spec, act_spec
        nk = self._next_obs_key_arg
        if nk is None:
            nk = "final_observation" if "final_observation" in parent.full_observation_spec.keys() \
                else self.observation_key
        self.next_observation_key = nk
        if self.reward_model != "none" and self.reward_key not in parent.full_reward_spec.keys():
            raise ValueError(f"DirichletBelief: reward_model={self.reward_model!r} needs a "
                             f"{self.reward_key!r} reward")
        if not self._built:
            self.num_states, self.num_actions = S, A
            self._build()

    # --------------------------------------------------------------- posterior maths
    @property
    def num_groups(self) -> int:
        return self.prior_alpha.shape[0]

    @property
    def num_outcomes(self) -> int:
        return self.prior_alpha.shape[1]

    @property
    def successors(self) -> torch.Tensor:
        """``[S, A, K]`` next states of each outcome (impossible outcomes point at ``s``)."""
        return self._succ

    def posterior_alpha(self, counts: torch.Tensor) -> torch.Tensor:
        """``α + n`` per group, ``[*B, G, K]`` (0 for impossible outcomes)."""
        return (self.prior_alpha + counts) * (self.prior_alpha > 0)

    def group_totals(self, counts: torch.Tensor) -> torch.Tensor:
        """Observed transitions per ``(s, a)``'s group, ``[*B, S, A]`` (the ``n(s, a)`` of bonuses)."""
        return counts.sum(-1)[..., self._group]

    def model_probs(self, alpha: torch.Tensor) -> torch.Tensor:
        """Per-``(s, a)`` next-state probabilities ``[*B, S, A, K]`` over :attr:`successors`
        from group parameters ``alpha [*B, G, K]`` (normalised over the possible outcomes)."""
        per_sa = alpha[..., self._group, :] * self._valid
        return per_sa / per_sa.sum(-1, keepdim=True).clamp_min(1e-30)

    def mean_probs(self, counts: torch.Tensor) -> torch.Tensor:
        return self.model_probs(self.posterior_alpha(counts))

    def sample_probs(self, counts: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """One transition model per batch element drawn from the posterior, ``[*B, S, A, K]``."""
        alpha = self.posterior_alpha(counts).to(torch.float64)
        g = torch._standard_gamma(alpha.clamp_min(1e-30), generator=generator) * (alpha > 0)
        total = g.sum(-1, keepdim=True)
        theta = torch.where(total > 0, g / total.clamp_min(1e-300), alpha / alpha.sum(-1, keepdim=True))
        return self.model_probs(theta)

    def dense_mean(self, counts: torch.Tensor) -> torch.Tensor:
        """Posterior-mean model as a dense ``[*B, S, A, S]`` tensor."""
        probs = self.mean_probs(counts)
        out = torch.zeros(*probs.shape[:-1], self.num_states, dtype=probs.dtype, device=probs.device)
        return out.scatter_add_(-1, self._succ.expand(probs.shape), probs)

    def reward_mean(self, stats: torch.Tensor) -> torch.Tensor:
        """Posterior mean of the mean reward of each ``(s, a)``, ``[*B, S, A]``."""
        if self.reward_model == "beta":
            a0, b0 = self.reward_prior
            return (a0 + stats[..., 0]) / (a0 + b0 + stats[..., 0] + stats[..., 1])
        mu0, lam0, _, _ = self.reward_prior
        n, total = stats[..., 0], stats[..., 1]
        return (lam0 * mu0 + total) / (lam0 + n)

    def reward_counts(self, stats: torch.Tensor) -> torch.Tensor:
        """Observations of the reward of each ``(s, a)``, ``[*B, S, A]``."""
        if self.reward_model == "beta":
            return stats[..., 0] + stats[..., 1]
        return stats[..., 0]

    def sample_rewards(self, stats: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Mean rewards drawn from the reward posterior, ``[*B, S, A]``."""
        stats = stats.to(torch.float64)
        if self.reward_model == "beta":
            a0, b0 = self.reward_prior
            x = torch._standard_gamma(a0 + stats[..., 0], generator=generator)
            y = torch._standard_gamma(b0 + stats[..., 1], generator=generator)
            return x / (x + y).clamp_min(1e-300)
        mu0, lam0, a0, b0 = self.reward_prior
        n, total, sq = stats.unbind(-1)
        mean = total / n.clamp_min(1)
        ss = (sq - n * mean**2).clamp_min(0)
        lam = lam0 + n
        mu = (lam0 * mu0 + total) / lam
        a = a0 + n / 2
        b = b0 + 0.5 * ss + lam0 * n * (mean - mu0) ** 2 / (2 * lam)
        tau = torch._standard_gamma(a, generator=generator) / b
        z = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        return mu + z / torch.sqrt(lam * tau.clamp_min(1e-300))

    def state_index(self, value: torch.Tensor) -> torch.Tensor:
        return _as_index(value, self._obs_spec)

    def action_index(self, value: torch.Tensor) -> torch.Tensor:
        return _as_index(value, self._act_spec)

    def reward_table(self, rewards) -> torch.Tensor:
        """Known rewards as a float64 ``[S, A, K]`` table on :attr:`successors` (``[S, A]`` is
        broadcast over outcomes), or a clear error."""
        S, A, K = self._succ.shape
        rewards = torch.as_tensor(rewards, dtype=torch.float64)
        if rewards.shape == (S, A):
            rewards = rewards.unsqueeze(-1).expand(S, A, K)
        if rewards.shape != (S, A, K):
            raise ValueError(f"rewards must be [S, A] or [S, A, K] = [{S}, {A}, {K}], got {tuple(rewards.shape)}")
        return rewards.contiguous()

    def encode_action(self, action: torch.Tensor, batch: torch.Size, device=None) -> torch.Tensor:
        """Action indices ``[n]`` in the env's action encoding (index or one-hot) for ``batch``."""
        spec = self._act_spec
        if isinstance(spec, OneHot):
            out = torch.nn.functional.one_hot(action, self.num_actions).to(spec.dtype).reshape(*batch, -1)
        else:
            out = action.reshape(batch)
        return out.to(device) if device is not None else out

    # --------------------------------------------------------------- specs
    def _stats_shape(self):
        return (self.num_states, self.num_actions, 2 if self.reward_model == "beta" else 3)

    def _new_specs(self, batch, device) -> Composite:
        specs = {self.counts_key: Unbounded((*batch, self.num_groups, self.num_outcomes), device=device)}
        if self.reward_model != "none":
            specs[self.reward_stats_key] = Unbounded((*batch, *self._stats_shape()), device=device)
        return Composite(specs, shape=batch, device=device)

    def _output_specs(self, batch, device) -> Composite:
        out = Composite(shape=batch, device=device)
        if "mean" in self.outputs:
            out[self.mean_key] = Unbounded((*batch, self.num_states, self.num_actions, self.num_states),
                                           device=device)
        if "features" in self.outputs:
            out[self.features_key] = Unbounded((*batch, self.feature_dim), device=device)
        return out

    @property
    def feature_dim(self) -> int:
        d = self.num_groups * self.num_outcomes + self.num_groups
        if self.reward_model != "none":
            d += 2 * self.num_states * self.num_actions
        return d

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        if parent is not None and not hasattr(self, "_obs_spec"):
            self._check_env(parent)
        batch, device = observation_spec.shape, observation_spec.device
        observation_spec.update(self._new_specs(batch, device))
        observation_spec.update(self._output_specs(batch, device))
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        parent = self.parent
        if parent is not None and not hasattr(self, "_obs_spec"):
            self._check_env(parent)
        return add_state_specs(input_spec, self._new_specs(input_spec.shape, input_spec.device))

    # --------------------------------------------------------------- TorchRL hooks
    def _write_outputs(self, td: TensorDictBase, counts, stats) -> None:
        if "mean" in self.outputs:
            td.set(self.mean_key, self.dense_mean(counts).to(torch.float32))
        if "features" in self.outputs:
            alpha = self.posterior_alpha(counts)
            mean = alpha / alpha.sum(-1, keepdim=True).clamp_min(1e-30)
            feats = [mean.flatten(-2), 1.0 / (1.0 + counts.sum(-1))]
            if stats is not None:
                feats += [self.reward_mean(stats).flatten(-2),
                          1.0 / (1.0 + self.reward_counts(stats)).flatten(-2)]
            td.set(self.features_key, torch.cat(feats, -1).to(torch.float32))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        device = tensordict_reset.device or self.prior_alpha.device
        reset = _get_reset("_reset", tensordict) if tensordict is not None else None
        values = {}
        keys = [(self.counts_key, (self.num_groups, self.num_outcomes))]
        if self.reward_model != "none":
            keys.append((self.reward_stats_key, self._stats_shape()))
        for key, shape in keys:
            old = tensordict.get(key, None) if tensordict is not None else None
            if old is None or reset is None:
                new = torch.zeros(*batch, *shape, device=device)
            else:
                new = reset_where(reset, old, torch.zeros((), device=old.device))
            tensordict_reset.set(key, new)
            values[key] = new
        self._write_outputs(tensordict_reset, values[self.counts_key], values.get(self.reward_stats_key))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        s = self.state_index(tensordict.get(self.observation_key))
        a = self.action_index(tensordict.get(self.action_key))
        s2 = self.state_index(next_tensordict.get(self.next_observation_key))
        counts = tensordict.get(self.counts_key)
        batch = counts.shape[:-2]
        G, K = self.num_groups, self.num_outcomes
        s, a, s2 = s.reshape(-1), a.reshape(-1), s2.reshape(-1)
        k = self._outcome[s, a, s2]
        if bool((k < 0).any()):
            i = int(torch.nonzero(k < 0)[0])
            raise ValueError(
                f"DirichletBelief: observed transition (s={int(s[i])}, a={int(a[i])}, "
                f"s'={int(s2[i])}) is impossible under the tying map"
            )
        flat = counts.reshape(-1, G * K).clone()
        n = flat.shape[0]
        flat[torch.arange(n, device=flat.device), self._group[s, a] * K + k] += 1
        new_counts = flat.reshape(*batch, G, K)
        next_tensordict.set(self.counts_key, new_counts)
        stats = None
        if self.reward_model != "none":
            r = next_tensordict.get(self.reward_key).reshape(-1).to(torch.float32)
            stats = tensordict.get(self.reward_stats_key).reshape(n, -1, self._stats_shape()[-1]).clone()
            rows = torch.arange(n, device=stats.device)
            sa = s * self.num_actions + a
            if self.reward_model == "beta":
                upd = torch.stack([r, 1 - r], -1)
            else:
                upd = torch.stack([torch.ones_like(r), r, r * r], -1)
            stats[rows, sa] += upd
            stats = stats.reshape(*batch, *self._stats_shape())
            next_tensordict.set(self.reward_stats_key, stats)
        self._write_outputs(next_tensordict, new_counts, stats)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "DirichletBelief is an env transform: it needs (s, a, s') pairs from env.step"
        )
