"""The Dirichlet belief transform: tabular transition counts (and reward statistics) carried in the
tensordict; the posterior maths lives in :class:`~brl_torchrl.posteriors.DirichletPosterior`."""
from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms.utils import _get_reset

from brl_torchrl.encoding import default_next_observation_key, discrete_size, from_index, to_index
from brl_torchrl.posteriors import REWARD_MODELS, DirichletPosterior, TransitionTying, check_reward_prior

from brl_torchrl.transforms.utils import (EnvCheckedTransform, add_state_specs, data_index, next_key,
                                          refuse_reward_rewritten_before, reset_where, segment_cumsum, stack_time,
                                          stepped_rows_only, trial_starts)

__all__ = ["TransitionTying", "DirichletBelief", "REWARD_MODELS", "BELIEF_OUTPUTS", "DenseBeliefWarning",
           "DENSE_WARNING_BYTES"]

BELIEF_OUTPUTS = ("counts", "mean", "features")

#: per-frame size of the carried statistics above which :class:`DirichletBelief` warns
DENSE_WARNING_BYTES = 1 << 20


class DenseBeliefWarning(UserWarning):
    """The dense statistics of a :class:`DirichletBelief` are large per frame (every frame of a
    rollout, a collector batch or a replay buffer stores them)."""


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
    On a plain env wrap it in :class:`~brl_torchrl.transforms.TrialEnv` to keep the posterior across
    the env's episodes.

    On stored data (``forward``, e.g. as a replay-buffer transform) it recomputes the statistics of a
    tensordict of trajectories ``[*B, T]`` (time last) holding ``observation``, ``action``,
    ``("next", final_observation | observation)`` (and ``("next", reward)`` with a reward model): a
    trial starts at ``t = 0``, wherever ``is_init`` is True and after each ``("next", "done")`` (see
    :func:`~brl_torchrl.transforms.trial_starts`); the keys are written at the root (before the step's
    update) and under ``"next"`` (after it), as a rollout stores them.

    Dense statistics cost ``4 (G K + S A r)`` bytes per frame; above ``DENSE_WARNING_BYTES`` (1 MB) a
    :class:`DenseBeliefWarning` suggests a tied/factored prior and excluding the keys from replay
    buffers.

    The maths (posterior parameters, mean and sampled models, reward tables) is the transform's
    :attr:`posterior`, a :class:`~brl_torchrl.posteriors.DirichletPosterior` built once (from the
    arguments, or from the env's specs when sizes are omitted); planners and policies call it.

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
            Categorical indices or one-hot (of any dtype).
        terminal: ``[S]`` absorbing states of the domain (planners' simulations stop there).
        posterior: a ready :class:`~brl_torchrl.posteriors.DirichletPosterior` (replaces the sizes,
            tying, prior counts and reward model arguments).

    Paper: Dearden, Friedman & Andre (1999); Poupart et al. (2006) for tying.

    Examples:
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
        terminal: torch.Tensor | None = None,
        posterior: DirichletPosterior | None = None,
    ):
        super().__init__(in_keys=[observation_key, action_key], out_keys=[counts_key])
        outputs = tuple(outputs)
        bad = [o for o in outputs if o not in BELIEF_OUTPUTS]
        if bad or not outputs:
            raise ValueError(f"outputs must be a non-empty subset of {BELIEF_OUTPUTS}, got {outputs}")
        for name, v in (("num_states", num_states), ("num_actions", num_actions)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if posterior is not None and not isinstance(posterior, DirichletPosterior):
            raise TypeError(f"posterior must be a DirichletPosterior, got {type(posterior).__name__}")
        if tying is not None:
            if num_states is not None and num_states != tying.num_states:
                raise ValueError(f"num_states={num_states} but the tying map has {tying.num_states}")
            if num_actions is not None and num_actions != tying.num_actions:
                raise ValueError(f"num_actions={num_actions} but the tying map has {tying.num_actions}")
            num_states, num_actions = tying.num_states, tying.num_actions
        if posterior is not None:
            num_states, num_actions = posterior.num_states, posterior.num_actions
            reward_model, reward_prior = posterior.reward_model, posterior.reward_prior
        self.num_states, self.num_actions = num_states, num_actions
        # what the posterior is built from once the sizes are known (at once, or from the env's specs)
        self._posterior_args = dict(tying=tying, prior_counts=prior_counts, reward_model=reward_model,
                                    reward_prior=check_reward_prior(reward_model, reward_prior), terminal=terminal)
        DirichletPosterior._check_counts_value(prior_counts)
        self.reward_model = reward_model
        self.outputs = outputs
        self.observation_key, self.action_key, self.reward_key = observation_key, action_key, reward_key
        self._next_obs_key_arg = next_observation_key
        self.counts_key, self.reward_stats_key = counts_key, reward_stats_key
        self.mean_key, self.features_key = mean_key, features_key
        #: the env's observation and action specs (their encodings), known once attached
        self.observation_encoding = self.action_encoding = None
        self.posterior: DirichletPosterior | None = posterior
        if posterior is None and num_states is not None and num_actions is not None:
            self._build()

    @classmethod
    def from_prior(cls, prior, **kwargs) -> "DirichletBelief":
        """The belief matching a :class:`~brl_torchrl.priors.DirichletMDPPrior`: its tying structure,
        pseudo-counts, terminal states and reward model (see :meth:`DirichletPosterior.from_prior`)."""
        post_kw = {k: kwargs.pop(k) for k in ("reward_model", "reward_prior") if k in kwargs}
        return cls(posterior=DirichletPosterior.from_prior(prior, **post_kw), **kwargs)

    def _build(self):
        a = self._posterior_args
        self.posterior = DirichletPosterior(a["tying"], a["prior_counts"], num_states=self.num_states,
                                            num_actions=self.num_actions, reward_model=a["reward_model"],
                                            reward_prior=a["reward_prior"], terminal=a["terminal"])
        self._warn_size()

    def frame_bytes(self) -> int:
        """Bytes of the carried statistics (and dense outputs) per frame (one sub-env, one step)."""
        p = self.posterior
        n = p.num_groups * p.num_outcomes + self.num_states * self.num_actions * p.reward_stats_size
        if "mean" in self.outputs:
            n += self.num_states * self.num_actions * self.num_states
        if "features" in self.outputs:
            n += p.feature_dim()
        return 4 * n

    def _warn_size(self) -> None:
        size = self.frame_bytes()
        if size <= DENSE_WARNING_BYTES:
            return
        p = self.posterior
        keys = [self.counts_key] + ([self.reward_stats_key] if self.reward_model != "none" else [])
        if "mean" in self.outputs:
            keys.append(self.mean_key)
        mb = size / 2**20
        import warnings

        warnings.warn(
            f"DirichletBelief: {mb:.1f} MB of dense statistics per frame ({self.counts_key} "
            f"[{p.num_groups}, {p.num_outcomes}] for {self.num_states} states x {self.num_actions} actions"
            + (f", {self.reward_stats_key} [{self.num_states}, {self.num_actions}, {p.reward_stats_size}]"
               if self.reward_model != "none" else "")
            + f"), stored at the root and under 'next' of every frame: {2 * 50 * mb:.0f} MB per 50-frame "
            f"batch. Use a tied or factored prior (e.g. "
            f"DirichletBelief.from_prior(brl_envs.domains.taxi(prior='factored'))) "
            f"and keep the statistics out of replay buffers (ExcludeTransform("
            + ", ".join(repr(k) for k in keys) + ")).",
            DenseBeliefWarning, stacklevel=3,
        )

    @property
    def built(self) -> bool:
        """Whether the posterior exists (sizes given, or the transform attached to an env)."""
        return self.posterior is not None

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
        if self.built and (S, A) != (self.num_states, self.num_actions):
            raise ValueError(
                f"DirichletBelief was built for {self.num_states} states x {self.num_actions} "
                f"actions but the env has {S} x {A}"
            )
        self.observation_encoding, self.action_encoding = obs_spec, act_spec
        nk = self._next_obs_key_arg
        if nk is None:
            nk = default_next_observation_key(parent, self.observation_key)
        self.next_observation_key = nk
        if self.reward_model != "none" and self.reward_key not in parent.full_reward_spec.keys():
            raise ValueError(f"DirichletBelief: reward_model={self.reward_model!r} needs a "
                             f"{self.reward_key!r} reward")
        if self.reward_model != "none":
            refuse_reward_rewritten_before(f"DirichletBelief(reward_model={self.reward_model!r})", parent,
                                           self.reward_key)
        if not self.built:
            self.num_states, self.num_actions = S, A
            self._build()

    # --------------------------------------------------------------- encodings
    def state_index(self, value: torch.Tensor) -> torch.Tensor:
        """State indices of observations in the env's encoding (index or one-hot)."""
        return to_index(value, self.observation_encoding)

    def action_index(self, value: torch.Tensor) -> torch.Tensor:
        return to_index(value, self.action_encoding)

    def encode_action(self, action: torch.Tensor, batch: torch.Size, device=None) -> torch.Tensor:
        """Action indices ``[n]`` in the env's action encoding (index or one-hot) for ``batch``."""
        return from_index(action, self.action_encoding, batch, device)

    # --------------------------------------------------------------- specs
    def _stats_shape(self):
        return (self.num_states, self.num_actions, self.posterior.reward_stats_size)

    def _new_specs(self, batch, device) -> Composite:
        G, K = self.posterior.num_groups, self.posterior.num_outcomes
        specs = {self.counts_key: Unbounded((*batch, G, K), device=device)}
        if self.reward_model != "none":
            specs[self.reward_stats_key] = Unbounded((*batch, *self._stats_shape()), device=device)
        return Composite(specs, shape=batch, device=device)

    def _output_specs(self, batch, device) -> Composite:
        out = Composite(shape=batch, device=device)
        if "mean" in self.outputs:
            out[self.mean_key] = Unbounded((*batch, self.num_states, self.num_actions, self.num_states),
                                           device=device)
        if "features" in self.outputs:
            out[self.features_key] = Unbounded((*batch, self.posterior.feature_dim()), device=device)
        return out

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        if parent is not None and self.observation_encoding is None:
            self._check_env(parent)
        batch, device = observation_spec.shape, observation_spec.device
        observation_spec.update(self._new_specs(batch, device))
        observation_spec.update(self._output_specs(batch, device))
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        parent = self.parent
        if parent is not None and self.observation_encoding is None:
            self._check_env(parent)
        return add_state_specs(input_spec, self._new_specs(input_spec.shape, input_spec.device))

    # --------------------------------------------------------------- TorchRL hooks
    def _write_outputs(self, td: TensorDictBase, counts, stats) -> None:
        if "mean" in self.outputs:
            td.set(self.mean_key, self.posterior.dense_mean(counts).to(torch.float32))
        if "features" in self.outputs:
            td.set(self.features_key, self.posterior.features(counts, stats).to(torch.float32))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        device = tensordict_reset.device or self.posterior.prior_alpha.device
        reset = _get_reset("_reset", tensordict) if tensordict is not None else None
        values = {}
        keys = [(self.counts_key, (self.posterior.num_groups, self.posterior.num_outcomes))]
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

    @stepped_rows_only
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        s = self.state_index(tensordict.get(self.observation_key)).reshape(-1)
        a = self.action_index(tensordict.get(self.action_key)).reshape(-1)
        s2 = self.state_index(next_tensordict.get(self.next_observation_key)).reshape(-1)
        try:
            counts = self.posterior.update_counts(tensordict.get(self.counts_key), s, a, s2)
        except ValueError as err:
            raise ValueError(f"DirichletBelief: {err}") from None
        next_tensordict.set(self.counts_key, counts)
        stats = None
        if self.reward_model != "none":
            r = next_tensordict.get(self.reward_key).to(torch.float32)
            stats = self.posterior.update_reward_stats(tensordict.get(self.reward_stats_key), s, a, r)
            next_tensordict.set(self.reward_stats_key, stats)
        self._write_outputs(next_tensordict, counts, stats)
        return next_tensordict

    # --------------------------------------------------------------- stored data
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Recompute the statistics of stored trajectories ``[*B, T]`` (see the class docstring):
        counts by per-trial cumulative sums, reward statistics step by step (bitwise equal to the
        online updates)."""
        if not self.built:
            raise RuntimeError("DirichletBelief.forward: give num_states/num_actions (or a posterior), or "
                               "attach the transform to an env first")
        td = tensordict
        bd = td.batch_dims
        start = trial_starts(td)
        p = self.posterior
        G, K = p.num_groups, p.num_outcomes
        nk = getattr(self, "next_observation_key", None) or next_key(td, self._next_obs_key_arg,
                                                                     self.observation_key)
        s = data_index(td.get(self.observation_key), self.observation_encoding, bd)
        a = data_index(td.get(self.action_key), self.action_encoding, bd)
        s2 = data_index(td.get(("next", nk)), self.observation_encoding, bd)
        batch = s.shape
        try:
            k = p.outcome(s.reshape(-1), a.reshape(-1), s2.reshape(-1))
        except ValueError as err:
            raise ValueError(f"DirichletBelief: {err}") from None
        flat = p.group[s.reshape(-1), a.reshape(-1)] * K + k
        delta = torch.nn.functional.one_hot(flat, G * K).to(torch.float32).reshape(*batch, G, K)
        before, after = segment_cumsum(delta, start.to(delta.device))
        nxt = td.get("next")
        td.set(self.counts_key, before)
        nxt.set(self.counts_key, after)
        stats_before = stats_after = None
        if self.reward_model != "none":
            r = nxt.get(self.reward_key).to(torch.float32)
            fresh = torch.zeros(*batch[:-1], *self._stats_shape(), device=r.device)
            cur, pre, post = fresh, [], []
            for t in range(batch[-1]):
                cur = reset_where(start[..., t], cur, fresh)
                pre.append(cur)
                cur = p.update_reward_stats(cur, s[..., t].reshape(-1), a[..., t].reshape(-1), r[..., t, :])
                post.append(cur)
            stats_before, stats_after = stack_time(pre, td), stack_time(post, td)
            td.set(self.reward_stats_key, stats_before)
            nxt.set(self.reward_stats_key, stats_after)
        self._write_outputs(td, before, stats_before)
        self._write_outputs(nxt, after, stats_after)
        return td
