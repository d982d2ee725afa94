"""Exact Bayes-adaptive planning: finite-horizon expectimax over hyper-states.

A hyper-state is ``(s, n, m)``: the physical state, the Dirichlet transition counts ``n`` of every
parameter group and (with Bernoulli rewards) the Beta reward counts ``m`` of every ``(s, a)``.
The posterior predictive of outcome ``k`` of ``(s, a)`` is ``(α_gk + n_gk) / Σ_j (α_gj + n_gj)``
with ``g = group(s, a)``, so the Bayes-optimal value satisfies (Duff 2002; Martin 1967)

    V_h(s, n, m) = max_a Σ_{k, r} P(k | s, a, n) P(r | s, a, m) [r + γ V_{h-1}(s'_k, n + e_gk, m + e_sar)]

with ``V_0 = 0``. Hyper-states reached by different histories with the same counts are merged
(memoisation), which makes small horizons exact and tractable; the cost still grows exponentially
with the horizon, so this is the ground truth the approximate planners are checked against.
"""
from __future__ import annotations

import functools

import torch

from brl_torchrl.posteriors import DirichletPosterior

__all__ = ["ExactBayesAdaptivePlanner"]


class ExactBayesAdaptivePlanner:
    """Bayes-optimal finite-horizon values and actions over a :class:`DirichletPosterior`.

    Args:
        posterior: the posterior model (its tying structure and pseudo-counts, and its reward
            model: ``"none"`` with ``rewards`` given, or ``"beta"`` for Bernoulli rewards).
        rewards: known mean rewards ``[S, A, K]`` on ``posterior.successors`` (``"none"`` reward model).
        discount: γ (1 = total reward).

    Examples:
        >>> from brl_envs.domains import bernoulli_bandit
        >>> posterior = DirichletPosterior.from_prior(bernoulli_bandit(2))
        >>> round(ExactBayesAdaptivePlanner(posterior).value(0, horizon=10), 6)
        6.021786
    """

    def __init__(self, posterior: DirichletPosterior, rewards: torch.Tensor | None = None,
                 discount: float = 1.0):
        if not isinstance(posterior, DirichletPosterior):
            raise TypeError(f"posterior must be a DirichletPosterior (a DirichletBelief's .posterior), "
                            f"got {type(posterior).__name__}")
        if posterior.reward_model not in ("none", "beta"):
            raise ValueError("exact planning supports known rewards or Bernoulli (beta) rewards, "
                             f"got reward_model={posterior.reward_model!r}")
        if posterior.reward_model == "none" and rewards is None:
            raise ValueError("rewards are needed with reward_model='none'")
        if not 0 <= discount <= 1:
            raise ValueError(f"discount must lie in [0, 1], got {discount}")
        self.posterior = posterior
        self.discount = float(discount)
        S, A, K = posterior.successors.shape
        self.S, self.A, self.K = S, A, K
        self.alpha = posterior.prior_alpha.double().tolist()
        self.group = posterior.group.tolist()
        self.succ = posterior.successors.tolist()
        self.valid = posterior.valid.tolist()
        if rewards is not None:
            self.rewards = posterior.reward_table(rewards).tolist()
        else:
            self.rewards = None
        self.reward_prior = posterior.reward_prior
        self._value = functools.lru_cache(maxsize=None)(self._value_uncached)

    # counts are tuples of tuples (hashable); reward counts: tuple over (s, a) of (wins, losses)
    def _initial_counts(self, counts=None, stats=None):
        G, K = len(self.alpha), self.K
        if counts is None:
            n = tuple((0,) * K for _ in range(G))
        else:
            n = tuple(tuple(int(round(float(x))) for x in row) for row in torch.as_tensor(counts).tolist())
        if self.rewards is not None:
            m = ()
        elif stats is None:
            m = tuple((0, 0) for _ in range(self.S * self.A))
        else:
            st = torch.as_tensor(stats).reshape(self.S * self.A, -1)
            m = tuple((int(round(float(w))), int(round(float(f)))) for w, f in st[:, :2].tolist())
        return n, m

    def _q_values(self, s, n, m, h):
        qs = []
        gamma = self.discount
        for a in range(self.A):
            g = self.group[s][a]
            post = [self.alpha[g][k] + n[g][k] if self.valid[s][a][k] else 0.0 for k in range(self.K)]
            total = sum(post)
            q = 0.0
            for k in range(self.K):
                if post[k] == 0.0:
                    continue
                pk = post[k] / total
                s2 = self.succ[s][a][k]
                row = list(n[g])
                row[k] += 1
                n2 = n[:g] + (tuple(row),) + n[g + 1 :]
                if self.rewards is not None:
                    future = self._value(s2, n2, m, h - 1) if h > 1 else 0.0
                    q += pk * (self.rewards[s][a][k] + gamma * future)
                else:
                    a0, b0 = self.reward_prior
                    i = s * self.A + a
                    w, f = m[i]
                    p1 = (a0 + w) / (a0 + b0 + w + f)
                    m_win = m[:i] + ((w + 1, f),) + m[i + 1 :]
                    m_lose = m[:i] + ((w, f + 1),) + m[i + 1 :]
                    v_win = self._value(s2, n2, m_win, h - 1) if h > 1 else 0.0
                    v_lose = self._value(s2, n2, m_lose, h - 1) if h > 1 else 0.0
                    q += pk * (p1 * (1.0 + gamma * v_win) + (1 - p1) * gamma * v_lose)
            qs.append(q)
        return qs

    def _value_uncached(self, s, n, m, h):
        return max(self._q_values(s, n, m, h))

    def q_values(self, state: int, horizon: int, counts=None, reward_stats=None) -> torch.Tensor:
        """Bayes-optimal action values ``[A]`` at ``state`` with ``horizon`` steps to go, from the
        posterior's prior plus the observed ``counts [G, K]`` (and ``reward_stats [S, A, 2]``)."""
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon <= 0:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if not 0 <= int(state) < self.S:
            raise ValueError(f"state must lie in [0, {self.S}), got {state}")
        n, m = self._initial_counts(counts, reward_stats)
        return torch.tensor(self._q_values(int(state), n, m, horizon), dtype=torch.float64)

    def value(self, state: int, horizon: int, counts=None, reward_stats=None) -> float:
        """The Bayes-optimal expected (discounted) return over ``horizon`` steps."""
        return float(self.q_values(state, horizon, counts, reward_stats).max())

    @property
    def num_hyperstates(self) -> int:
        """Hyper-states evaluated so far (memo size)."""
        return self._value.cache_info().currsize
