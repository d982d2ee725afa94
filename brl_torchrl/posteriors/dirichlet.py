"""The conjugate posterior of tabular MDPs: tied Dirichlet transitions, Beta / Normal-Gamma rewards.

Pure maths, no env and no transform: :class:`DirichletPosterior` holds a prior's structure and
pseudo-counts and maps sufficient statistics (transition counts ``[*B, G, K]``, reward statistics
``[*B, S, A, 2|3]``) to posterior parameters, mean models, sampled models and reward tables. The
belief transform :class:`~brl_torchrl.beliefs.DirichletBelief` carries the statistics in the
tensordict; planners and policies call this object on them.
"""
from __future__ import annotations

import functools
import importlib.util
import math
from dataclasses import dataclass
from typing import Sequence

import torch

from brl_torchrl._structure import SuccessorSizes

from .sampling import sample_beta, sample_dirichlet, sample_normal_gamma

__all__ = ["TransitionTying", "DirichletPosterior", "REWARD_MODELS"]


@functools.cache
def _compiled_counts():
    """The compiled count update (numba) where numba is installed, else ``None`` (the tensor update)."""
    if importlib.util.find_spec("numba") is None:  # (posteriors sits below planning: no numba_available here)
        return None
    from ._counts_numba import add_transitions

    return add_transitions

REWARD_MODELS = ("none", "beta", "normal_gamma")


@dataclass
class TransitionTying(SuccessorSizes):
    """Parameter tying of Dirichlet transition models (Poupart et al. 2006).

    ``group[s, a]`` is the Dirichlet parameter group of ``(s, a)`` and ``successors[s, a, k]`` the
    next state that outcome ``k`` of that group leads to from ``(s, a)`` (``-1``: the outcome is
    impossible from ``(s, a)``). An observed ``(s, a, s')`` increments the count of outcome ``k``
    of group ``group[s, a]`` where ``successors[s, a, k] = s'``. This is the one convention of the
    library for tied structures: every ``(s, a)`` has a group (a known deterministic pair is a
    group with a single possible outcome).

    ``TransitionTying.full(S, A)`` is the untied model: one group per ``(s, a)``, outcomes = all
    next states.

    Examples:
        >>> TransitionTying.full(3, 2).num_groups
        6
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
        :class:`~brl_torchrl.priors.DirichletMDPPrior`. Outcomes with pseudo-count 0 become
        impossible, and known ``(s, a)`` pairs (the prior's group -1) get a single-outcome group of
        their own; a known pair with more than one possible next state cannot be written as a
        Dirichlet group and is refused."""
        succ = prior.successors.clone()
        group = prior.group.clone()
        alpha = prior.alpha.clone()
        K = succ.shape[-1]
        extra = []
        for s, a in torch.nonzero(group < 0).tolist():
            row = prior.known_probs[s, a] > 0
            if int(row.sum()) != 1:
                raise ValueError(
                    f"prior {getattr(prior, 'name', '')!r}: the known pair (s={s}, a={a}) has "
                    f"{int(row.sum())} possible next states; a Dirichlet posterior can only hold "
                    f"known pairs that are deterministic (give the pair a parameter group instead)")
            group[s, a] = alpha.shape[0] + len(extra)
            extra.append(row.to(alpha.dtype))
            succ[s, a] = torch.where(row, succ[s, a], -1)
        if extra:
            alpha = torch.cat([alpha, torch.stack(extra)], 0)
        possible = alpha[group] > 0
        succ = torch.where(possible, succ, -1)
        alpha = torch.where(alpha > 0, alpha, torch.zeros(()).to(alpha))
        return cls(group, succ), alpha.reshape(-1, K)


def _positive_size(name, v):
    if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v <= 0):
        raise ValueError(f"{name} must be a positive integer, got {v!r}")


def check_reward_prior(model: str, prior) -> tuple[float, ...] | None:
    """``(a0, b0)`` for ``"beta"``, ``(μ0, λ0, a0, b0)`` for ``"normal_gamma"`` (defaults (1, 1) and
    (0, 1, 1, 1)), ``None`` for ``"none"``; a clear error for anything else."""
    if model not in REWARD_MODELS:
        raise ValueError(f"reward_model must be one of {REWARD_MODELS}, got {model!r}")
    if model == "none":
        return None
    default = {"beta": (1.0, 1.0), "normal_gamma": (0.0, 1.0, 1.0, 1.0)}[model]
    prior = tuple(float(x) for x in (prior if prior is not None else default))
    if len(prior) != len(default):
        names = "(a0, b0)" if model == "beta" else "(mu0, lambda0, a0, b0)"
        raise ValueError(f"reward_prior for {model!r} must be {names}, got {prior}")
    if not all(math.isfinite(x) for x in prior):  # an infinite pseudo-count or mu0 gives NaN posterior means
        raise ValueError(f"reward_prior {prior}: every entry must be finite")
    positive = prior if model == "beta" else prior[1:]
    if any(not x > 0 for x in positive):
        raise ValueError(f"reward_prior {prior}: the pseudo-counts / scales must be > 0")
    return prior


def _shared_reward_prior(prior, rp) -> tuple[float, ...]:
    """The one reward prior of a :class:`~brl_torchrl.priors.BetaRewards` /
    :class:`~brl_torchrl.priors.NormalGammaRewards` whose parameters are the same for every ``(s, a)``;
    a clear error where they differ (the posterior holds one reward prior for all pairs, and an average
    of per-pair priors would be a different prior: Beta(9, 1) and Beta(1, 9) are not Beta(5, 5))."""
    kind = type(rp).__name__
    fields = ("alpha", "beta") if rp.noise == "bernoulli" else ("mu0", "lam", "a", "b")
    out = []
    for field in fields:
        value = torch.as_tensor(getattr(rp, field), dtype=torch.float64)
        t = value.reshape(-1)
        if t.numel() == 0 or not bool((t == t[0]).all()):
            raise ValueError(
                f"prior {getattr(prior, 'name', '')!r}: DirichletPosterior holds one reward prior for every "
                f"(s, a), but {kind} {field} differs across pairs ({value.tolist()}); "
                f"give the same {field} to every pair, or state the posterior's own prior with "
                f"reward_model= and reward_prior=")
        out.append(float(t[0]))
    return tuple(out)


class DirichletPosterior(SuccessorSizes, torch.nn.Module):
    """Posterior over tabular MDPs with tied Dirichlet transitions and an optional reward posterior.

    Transitions: ``θ_g | n ~ Dirichlet(α_g + n_g)`` for each parameter group ``g``; ``(s, a)`` in
    group ``g`` moves to ``successors[s, a, k]`` with probability ``θ_g[k]`` renormalised over its
    possible outcomes. Rewards (``reward_model``): ``"none"`` (known), ``"beta"`` (Bernoulli
    rewards, ``Beta(a0 + Σr, b0 + Σ(1-r))`` per ``(s, a)``), ``"normal_gamma"`` (Gaussian rewards,
    Normal-Gamma ``(μ0, λ0, a0, b0)`` per ``(s, a)``).

    Statistics are passed in, never stored: ``counts [*B, G, K]`` and ``stats [*B, S, A, 2]``
    (Beta: successes, failures) or ``[*B, S, A, 3]`` (Normal-Gamma: n, Σr, Σr²). A module only so
    that its structure tensors move with ``.to(device)``.

    Args:
        tying: a :class:`TransitionTying` (default: untied over ``num_states × num_actions``).
        prior_counts: Dirichlet pseudo-counts, a positive float (symmetric) or a ``[G, K]`` tensor
            (positive on every possible outcome).
        reward_model, reward_prior: see above.
        terminal: ``[S]`` absorbing states (simulations stop there), default none.

    Paper: Dearden, Friedman & Andre (1999); Poupart et al. (2006) for tying.

    Examples:
        >>> from brl_envs.domains import chain
        >>> post = DirichletPosterior.from_prior(chain(prior="tied"))
        >>> counts = torch.zeros(post.num_groups, post.num_outcomes)
        >>> post.mean_probs(counts)[0, 0]  # forward from state 0 under the prior: slip 1/2
        tensor([0.5000, 0.5000])
    """

    def __init__(self, tying: TransitionTying | None = None, prior_counts: float | torch.Tensor = 1.0, *,
                 num_states: int | None = None, num_actions: int | None = None, reward_model: str = "none",
                 reward_prior: Sequence[float] | None = None, terminal: torch.Tensor | None = None):
        super().__init__()
        _positive_size("num_states", num_states)
        _positive_size("num_actions", num_actions)
        if tying is None:
            if num_states is None or num_actions is None:
                raise ValueError("DirichletPosterior needs a tying map or num_states and num_actions")
            tying = TransitionTying.full(num_states, num_actions)
        if num_states is not None and num_states != tying.num_states:
            raise ValueError(f"num_states={num_states} but the tying map has {tying.num_states}")
        if num_actions is not None and num_actions != tying.num_actions:
            raise ValueError(f"num_actions={num_actions} but the tying map has {tying.num_actions}")
        self.tying = tying
        self.reward_model = reward_model
        self.reward_prior = check_reward_prior(reward_model, reward_prior)
        S = tying.num_states
        G, K = tying.num_groups, tying.num_outcomes
        p = self._check_counts_value(prior_counts)
        gvalid = tying.group_valid()
        if p.ndim and p.shape != (G, K):
            raise ValueError(f"prior_counts must be a float or a [G, K] = [{G}, {K}] tensor, "
                             f"got shape {tuple(p.shape)}")
        if p.ndim:
            bad = gvalid & (p <= 0)
            if bad.any():
                g, k = torch.nonzero(bad)[0].tolist()
                raise ValueError(f"prior_counts must be > 0 for every possible outcome; group {g}, "
                                 f"outcome {k} has {p[g, k].item()}")
        alpha = torch.where(gvalid, p.to(torch.float32), torch.zeros(()))
        terminal = torch.zeros(S, dtype=torch.bool) if terminal is None else torch.as_tensor(terminal).bool()
        if terminal.shape != (S,):
            raise ValueError(f"terminal must be [S] = [{S}], got {tuple(terminal.shape)}")
        self.register_buffer("prior_alpha", alpha)
        self.register_buffer("group", tying.group.clone())
        self.register_buffer("outcome_index", tying.outcome_index())
        #: ``[S, A, K]`` next state of each outcome (impossible outcomes point at ``s``).
        self.register_buffer("successors", torch.where(tying.valid, tying.successors,
                                                       torch.arange(S).view(S, 1, 1)))
        self.register_buffer("valid", tying.valid.clone())
        self.register_buffer("terminal", terminal)

    @staticmethod
    def _check_counts_value(prior_counts) -> torch.Tensor:
        """``prior_counts`` as a float64 tensor, or a clear error (finite, > 0; 0 allowed in a table
        for impossible outcomes)."""
        p = torch.as_tensor(prior_counts, dtype=torch.float64)
        if torch.isnan(p).any() or torch.isinf(p).any():
            raise ValueError("prior_counts must be finite")
        if p.ndim == 0 and p <= 0:
            raise ValueError(f"prior_counts must be > 0 (Dirichlet pseudo-counts), got {float(p)}")
        if (p < 0).any():
            raise ValueError("prior_counts must be > 0: found a negative pseudo-count")
        return p

    @classmethod
    def from_prior(cls, prior, **kwargs) -> "DirichletPosterior":
        """The posterior of a :class:`~brl_torchrl.priors.DirichletMDPPrior`: its tying structure,
        pseudo-counts (or its ``belief_alpha``, the agent's own untied prior where the task prior
        differs, e.g. BBRL's inaccurate priors), terminal states and reward model."""
        tying, alpha = TransitionTying.from_prior(prior)
        if getattr(prior, "belief_alpha", None) is not None:
            tying = TransitionTying.full(prior.num_states, prior.num_actions)
            alpha = prior.belief_alpha.reshape(-1, prior.num_states)
        rp = prior.reward_prior
        if rp is not None and "reward_model" not in kwargs:
            kwargs["reward_model"] = "beta" if rp.noise == "bernoulli" else "normal_gamma"
            if "reward_prior" not in kwargs:
                kwargs["reward_prior"] = _shared_reward_prior(prior, rp)
        kwargs.setdefault("terminal", prior.terminal)
        return cls(tying, alpha, **kwargs)

    # ------------------------------------------------------------------ sizes
    @property
    def num_groups(self) -> int:
        return self.prior_alpha.shape[0]

    @property
    def num_outcomes(self) -> int:
        return self.prior_alpha.shape[1]

    @property
    def reward_stats_size(self) -> int:
        """Last dim of the reward statistics (2 for Beta, 3 for Normal-Gamma, 0 without)."""
        return {"none": 0, "beta": 2, "normal_gamma": 3}[self.reward_model]

    # ------------------------------------------------------------------ statistics
    def outcome(self, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        """Outcome index ``k`` of each observed ``(s, a, s')`` (flat index tensors), or a clear error
        when the structure rules the transition out."""
        k = self.outcome_index[s, a, s_next]
        if bool((k < 0).any()):
            i = int(torch.nonzero(k < 0)[0])
            raise ValueError(f"observed transition (s={int(s[i])}, a={int(a[i])}, s'={int(s_next[i])}) "
                             f"is impossible under the tying map")
        return k

    def update_counts(self, counts: torch.Tensor, s, a, s_next) -> torch.Tensor:
        """``counts [*B, G, K]`` plus one observation ``(s, a, s')`` per batch element."""
        batch = counts.shape[:-2]
        G, K = self.num_groups, self.num_outcomes
        s, a, s_next = s.reshape(-1), a.reshape(-1), s_next.reshape(-1)
        n = batch.numel()
        if not s.numel() == a.numel() == s_next.numel() == n:  # the compiled loop reads one of each per row
            raise ValueError(f"update_counts: one (s, a, s') per batch element of counts {tuple(batch)}, got "
                             f"{s.numel()} / {a.numel()} / {s_next.numel()} entries")
        for name, x in (("s", s), ("a", a), ("s_next", s_next)):
            if x.is_floating_point() or x.dtype == torch.bool:  # a fractional index would be truncated
                raise ValueError(f"update_counts: {name} must be an integer tensor of indices, got {x.dtype}")
        if counts.device.type == "cpu" and _compiled_counts() is not None:
            out, i, why = _compiled_counts()(counts.reshape(-1, G * K).contiguous().numpy(), K,
                                             self.outcome_index.numpy(), self.group.numpy(), s.long().numpy(),
                                             a.long().numpy(), s_next.long().numpy())
            if i < 0:
                return torch.from_numpy(out).reshape(*batch, G, K)
            if why:
                raise IndexError(f"observed transition (s={int(s[i])}, a={int(a[i])}, s'={int(s_next[i])}) "
                                 f"lies outside the posterior's {self.num_states} states and {self.num_actions} "
                                 f"actions")
        k = self.outcome(s, a, s_next)
        flat = counts.reshape(-1, G * K).clone()
        flat[torch.arange(flat.shape[0], device=flat.device), self.group[s, a] * K + k] += 1
        return flat.reshape(*batch, G, K)

    def update_reward_stats(self, stats: torch.Tensor, s, a, r) -> torch.Tensor:
        """``stats [*B, S, A, 2|3]`` plus one reward ``r`` of ``(s, a)`` per batch element."""
        shape = stats.shape
        n = s.numel()
        r = r.reshape(-1).to(stats.dtype)
        flat = stats.reshape(n, -1, shape[-1]).clone()
        if self.reward_model == "beta":
            outside = (r < 0) | (r > 1) | torch.isnan(r)
            if bool(outside.any()):
                bad = r[outside][:4].tolist()
                raise ValueError(f"reward_model='beta' models Bernoulli rewards: every reward must lie in [0, 1], "
                                 f"got {bad} (for rewards of another range use reward_model='normal_gamma', or "
                                 f"reward_model='none' for known rewards)")
            upd = torch.stack([r, 1 - r], -1)
        else:
            upd = torch.stack([torch.ones_like(r), r, r * r], -1)
        flat[torch.arange(n, device=flat.device), s.reshape(-1) * self.num_actions + a.reshape(-1)] += upd
        return flat.reshape(shape)

    # ------------------------------------------------------------------ transitions
    @property
    def possible(self) -> torch.Tensor:
        """The outcomes each group can have, ``[G, K]`` (those with a positive pseudo-count)."""
        return self.prior_alpha > 0

    def posterior_alpha(self, counts: torch.Tensor) -> torch.Tensor:
        """``α + n`` per group, ``[*B, G, K]`` (0 for impossible outcomes)."""
        return (self.prior_alpha + counts) * self.possible

    def group_totals(self, counts: torch.Tensor) -> torch.Tensor:
        """Observed transitions per ``(s, a)``'s group, ``[*B, S, A]`` (the ``n(s, a)`` of bonuses)."""
        return counts.sum(-1)[..., self.group]

    def model_probs(self, theta: torch.Tensor) -> torch.Tensor:
        """Per-``(s, a)`` next-state probabilities ``[*B, S, A, K]`` over :attr:`successors` from
        group parameters ``theta [*B, G, K]`` (normalised over each pair's possible outcomes)."""
        per_sa = theta[..., self.group, :] * self.valid
        return per_sa / per_sa.sum(-1, keepdim=True).clamp_min(1e-30)

    def mean_probs(self, counts: torch.Tensor) -> torch.Tensor:
        """Posterior-mean model ``[*B, S, A, K]``."""
        return self.model_probs(self.posterior_alpha(counts))

    def sample_probs(self, counts: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """One transition model per batch element drawn from the posterior, ``[*B, S, A, K]``."""
        return self.model_probs(sample_dirichlet(self.posterior_alpha(counts), generator))

    def empirical_probs(self, counts: torch.Tensor) -> torch.Tensor:
        """The maximum-likelihood model ``[*B, S, A, K]`` (prior ignored; uniform over the possible
        outcomes where a group has no observation) and the per-pair counts ``[*B, S, A]``."""
        per_sa = counts[..., self.group, :] * self.valid
        n_sa = per_sa.sum(-1)
        uniform = self.valid / self.valid.sum(-1, keepdim=True)
        return torch.where(n_sa.unsqueeze(-1) > 0, per_sa / n_sa.clamp_min(1).unsqueeze(-1), uniform), n_sa

    def dense(self, probs: torch.Tensor) -> torch.Tensor:
        """Successor-form probabilities ``[*B, S, A, K]`` as a dense ``[*B, S, A, S]`` tensor."""
        out = torch.zeros(*probs.shape[:-1], self.num_states, dtype=probs.dtype, device=probs.device)
        return out.scatter_add_(-1, self.successors.expand(probs.shape), probs)

    def dense_mean(self, counts: torch.Tensor) -> torch.Tensor:
        """Posterior-mean model as a dense ``[*B, S, A, S]`` tensor."""
        return self.dense(self.mean_probs(counts))

    # ------------------------------------------------------------------ rewards
    def _needs_reward_model(self, what):
        if self.reward_model == "none":
            raise ValueError(f"{what}: this posterior has no reward model (reward_model='none')")

    def reward_mean(self, stats: torch.Tensor) -> torch.Tensor:
        """Posterior mean of the mean reward of each ``(s, a)``, ``[*B, S, A]``."""
        self._needs_reward_model("reward_mean")
        if self.reward_model == "beta":
            a0, b0 = self.reward_prior
            return (a0 + stats[..., 0]) / (a0 + b0 + stats[..., 0] + stats[..., 1])
        mu0, lam0, _, _ = self.reward_prior
        n, total = stats[..., 0], stats[..., 1]
        return (lam0 * mu0 + total) / (lam0 + n)

    def reward_counts(self, stats: torch.Tensor) -> torch.Tensor:
        """Observations of the reward of each ``(s, a)``, ``[*B, S, A]``."""
        self._needs_reward_model("reward_counts")
        if self.reward_model == "beta":
            return stats[..., 0] + stats[..., 1]
        return stats[..., 0]

    def empirical_rewards(self, stats: torch.Tensor) -> torch.Tensor:
        """Sample mean reward of each ``(s, a)`` (0 where unobserved), ``[*B, S, A]``."""
        n = self.reward_counts(stats).clamp_min(1)
        return (stats[..., 0] if self.reward_model == "beta" else stats[..., 1]) / n

    def sample_rewards(self, stats: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Mean rewards drawn from the reward posterior, ``[*B, S, A]``."""
        self._needs_reward_model("sample_rewards")
        stats = stats.to(torch.float64)
        if self.reward_model == "beta":
            a0, b0 = self.reward_prior
            return sample_beta(a0 + stats[..., 0], b0 + stats[..., 1], generator)
        mu0, lam0, a0, b0 = self.reward_prior
        n, total, sq = stats.unbind(-1)
        mean = total / n.clamp_min(1)
        ss = (sq - n * mean**2).clamp_min(0)
        lam = lam0 + n
        mu = (lam0 * mu0 + total) / lam
        a = a0 + n / 2
        b = b0 + 0.5 * ss + lam0 * n * (mean - mu0) ** 2 / (2 * lam)
        return sample_normal_gamma(mu, lam, a, b, generator)[0]

    def reward_table(self, rewards) -> torch.Tensor:
        """Known rewards as a float64 ``[S, A, K]`` table on :attr:`successors` (``[S, A]`` is
        broadcast over outcomes), or a clear error."""
        S, A, K = self.successors.shape
        rewards = torch.as_tensor(rewards, dtype=torch.float64)
        if rewards.shape == (S, A):
            rewards = rewards.unsqueeze(-1).expand(S, A, K)
        if rewards.shape != (S, A, K):
            raise ValueError(f"rewards must be [S, A] or [S, A, K] = [{S}, {A}, {K}], got {tuple(rewards.shape)}")
        if not torch.isfinite(rewards).all():
            raise ValueError("rewards must be finite")
        return rewards.contiguous()

    def known_rewards(self, prior, unknown_reward: float | None = None) -> torch.Tensor:
        """A prior's known reward table laid out on :attr:`successors`, ``[S, A, K]`` (for agents that are
        told the rewards and learn the transitions).

        Where this posterior allows a successor the prior's model does not have (a full belief over a
        domain with a few successors per pair), the reward of that transition is the pair's reward when the
        prior pays ``(s, a)`` the same whatever the successor (Double-loop's loop ends, the grids' goal:
        the reward of *taking* the action, as Guez et al.'s and Strens' domains define it); a reward that
        depends on the successor there is refused (``ValueError``: the prior says nothing about it) unless
        ``unknown_reward`` gives it explicitly (e.g. ``0.0``, an assumption the caller states)."""
        S, A = prior.num_states, prior.num_actions
        if (S, A) != (self.num_states, self.num_actions):
            raise ValueError(f"the prior has {S} x {A} states x actions, the posterior "
                             f"{self.num_states} x {self.num_actions}")
        possible = _possible_outcomes(prior)
        r = prior.rewards.to(torch.float64)
        dense = torch.zeros(S, A, S, dtype=torch.float64)
        known = torch.zeros(S, A, S, dtype=torch.bool)
        # only the possible outcomes: a row's padding points at a real successor (the state itself) and
        # must not overwrite its reward
        s_i, a_i, k_i = torch.nonzero(possible, as_tuple=True)
        nxt = prior.successors[s_i, a_i, k_i]
        dense[s_i, a_i, nxt] = r[s_i, a_i, k_i]
        known[s_i, a_i, nxt] = True
        succ = self.successors.cpu()
        out = dense.gather(-1, succ)
        unknown = ~known.gather(-1, succ) & self.valid.cpu()
        if bool(unknown.any()):
            big = torch.finfo(torch.float64).max
            hi = torch.where(possible, r, -big).amax(-1)
            lo = torch.where(possible, r, big).amin(-1)
            constant = (hi - lo) <= 1e-12
            bad = unknown & ~constant.unsqueeze(-1)
            if bool(bad.any()) and unknown_reward is not None:
                out = torch.where(bad, torch.tensor(float(unknown_reward), dtype=out.dtype), out)
                unknown = unknown & ~bad
            elif bool(bad.any()):
                s_, a_, _ = (int(i) for i in torch.nonzero(bad)[0])
                raise ValueError(f"known rewards: the reward of (s={s_}, a={a_}) depends on the successor, and "
                                 f"this posterior allows successors the prior does not have, whose rewards the "
                                 f"prior does not give; learn the rewards (a reward model), use the prior's "
                                 f"own tying, or state the reward of those transitions (unknown_reward)")
            out = torch.where(unknown, hi.unsqueeze(-1).expand_as(out), out)
        return out

    # ------------------------------------------------------------------ features
    def feature_dim(self) -> int:
        d = self.num_groups * self.num_outcomes + self.num_groups
        if self.reward_model != "none":
            d += 2 * self.num_states * self.num_actions
        return d

    def features(self, counts: torch.Tensor, stats: torch.Tensor | None = None) -> torch.Tensor:
        """A belief feature vector ``[*B, D]``: posterior-mean group parameters, ``1/(1+n_g)`` per
        group and, with a reward model, the posterior-mean reward and ``1/(1+n(s,a))``."""
        alpha = self.posterior_alpha(counts)
        mean = alpha / alpha.sum(-1, keepdim=True).clamp_min(1e-30)
        feats = [mean.flatten(-2), 1.0 / (1.0 + counts.sum(-1))]
        if stats is not None:
            feats += [self.reward_mean(stats).flatten(-2), 1.0 / (1.0 + self.reward_counts(stats)).flatten(-2)]
        return torch.cat(feats, -1)


def _possible_outcomes(prior) -> torch.Tensor:
    """``[S, A, K]``: the outcomes of a prior's successor table that have positive probability under it
    (Dirichlet groups: positive pseudo-counts; known pairs: positive probability); all of them for a
    prior type without that structure."""
    succ = prior.successors
    group, alpha, known = (getattr(prior, n, None) for n in ("group", "alpha", "known_probs"))
    if group is None or alpha is None:
        return torch.ones(succ.shape, dtype=torch.bool)
    out = torch.zeros(succ.shape, dtype=torch.bool)
    g = group.clamp_min(0)
    out = torch.where((group >= 0).unsqueeze(-1), alpha[g] > 0, out)
    if known is not None:
        out = torch.where((group < 0).unsqueeze(-1), known > 0, out)
    return out
