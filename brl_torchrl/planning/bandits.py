"""Bayes-optimal Bernoulli bandits: finite-horizon belief-space dynamic programming and Gittins
indices.

A Bernoulli arm with a ``Beta(a, b)`` posterior pays 1 with predictive probability
``a / (a + b)`` and moves to ``Beta(a+1, b)`` or ``Beta(a, b+1)``; the belief state of a k-armed
bandit is the tuple of arm posteriors, so Bayes-optimal play is a finite MDP over count tuples.
"""
from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass
from typing import Sequence

import torch

__all__ = ["TwoArmBanditDP", "bernoulli_bandit_dp", "bayes_optimal_bandit_value", "gittins_index", "gittins_table"]


def _check_beta_prior(prior, name="prior"):
    msg = f"{name} must be Beta parameters (a, b) with finite a, b > 0, got {prior!r}"
    try:
        a, b = prior
    except (TypeError, ValueError):
        raise ValueError(msg) from None
    if isinstance(a, bool) or isinstance(b, bool):
        raise ValueError(msg)
    try:
        a, b = float(a), float(b)
    except (TypeError, ValueError, RuntimeError):
        raise ValueError(msg) from None
    if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
        raise ValueError(msg)
    return a, b


def _check_depth(depth) -> int:
    if isinstance(depth, bool) or not isinstance(depth, numbers.Integral) or depth <= 0:
        raise ValueError(f"depth must be a positive integer (pulls before the Beta tree is truncated), "
                         f"got {depth!r}")
    return int(depth)


def _check_count(name: str, x) -> torch.Tensor:
    x = torch.as_tensor(x)
    if x.dtype == torch.bool or x.is_floating_point() or x.is_complex():
        raise ValueError(f"{name} must be an integer count (or a tensor of them), got dtype {x.dtype}")
    return x.long()


@dataclass
class TwoArmBanditDP:
    """Bayes-optimal values of a two-armed Bernoulli bandit over ``horizon`` pulls.

    ``values[t]`` is a ``[t+1, t+1, t+1]`` tensor over ``(s1, f1, s2)`` (``f2 = t - s1 - f1 - s2``)
    of the optimal expected reward still to come after ``t`` pulls; ``q(t, s1, f1, s2)`` gives the
    two arms' action values there.
    """

    horizon: int
    priors: tuple[tuple[float, float], tuple[float, float]]
    values: list[torch.Tensor]

    @property
    def value(self) -> float:
        """Expected total reward of the Bayes-optimal policy from the prior."""
        return float(self.values[0][0, 0, 0])

    def q(self, t: int, s1, f1, s2) -> torch.Tensor:
        """``[..., 2]`` action values after ``t`` pulls with counts ``(s1, f1, s2, t-s1-f1-s2)``:
        integer counts, all four non-negative (else a :class:`ValueError`)."""
        if isinstance(t, bool) or not isinstance(t, numbers.Integral):
            raise ValueError(f"t must be an integer number of pulls in [0, {self.horizon}), got {t!r}")
        if not 0 <= t < self.horizon:
            raise ValueError(f"t must lie in [0, {self.horizon}), got {t}")
        t = int(t)
        s1, f1, s2 = (_check_count(n, x) for n, x in (("s1", s1), ("f1", f1), ("s2", s2)))
        f2 = t - s1 - f1 - s2
        bad = (s1 < 0) | (f1 < 0) | (s2 < 0) | (f2 < 0)
        if bool(bad.any()):
            idx = tuple(torch.nonzero(bad)[0].tolist()) if bad.ndim else ()
            s1_, f1_, s2_, f2_ = (int(x.expand(bad.shape)[idx]) for x in (s1, f1, s2, f2))
            where = f" at index {idx}" if idx else ""
            raise ValueError(
                f"the counts (s1, f1, s2, f2 = t - s1 - f1 - s2) after t={t} pulls must be non-negative, got "
                f"s1={s1_}, f1={f1_}, s2={s2_}, f2={f2_}{where}"
            )
        (a1, b1), (a2, b2) = self.priors
        p1 = (a1 + s1) / (a1 + b1 + s1 + f1)
        p2 = (a2 + s2) / (a2 + b2 + s2 + f2)
        nxt = self.values[t + 1]
        q1 = p1 * (1 + nxt[s1 + 1, f1, s2]) + (1 - p1) * nxt[s1, f1 + 1, s2]
        q2 = p2 * (1 + nxt[s1, f1, s2 + 1]) + (1 - p2) * nxt[s1, f1, s2]
        return torch.stack([q1, q2], -1)


def bernoulli_bandit_dp(horizon: int, priors: Sequence[Sequence[float]] = ((1, 1), (1, 1))) -> TwoArmBanditDP:
    """Exact Bayes-optimal DP for two Bernoulli arms with Beta priors (undiscounted, ``horizon``
    pulls), vectorised over the count states of each step: ``O(H⁴)`` work, ``O(H³)`` memory.

    Examples:
        >>> round(bernoulli_bandit_dp(10).value, 6)
        6.021786
    """
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon <= 0:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if len(priors) != 2:
        raise ValueError("bernoulli_bandit_dp is the two-arm DP; use bayes_optimal_bandit_value")
    (a1, b1), (a2, b2) = (_check_beta_prior(p) for p in priors)
    H = horizon
    values: list[torch.Tensor] = [torch.zeros(0)] * (H + 1)
    values[H] = torch.zeros(H + 1, H + 1, H + 1, dtype=torch.float64)
    for t in range(H - 1, -1, -1):
        r = torch.arange(t + 1, dtype=torch.float64)
        s1 = r.view(-1, 1, 1)
        f1 = r.view(1, -1, 1)
        s2 = r.view(1, 1, -1)
        f2 = (t - s1 - f1 - s2).clamp_min(0)
        nxt = values[t + 1]
        p1 = (a1 + s1) / (a1 + b1 + s1 + f1)
        p2 = (a2 + s2) / (a2 + b2 + s2 + f2)
        q1 = p1 * (1 + nxt[1 : t + 2, : t + 1, : t + 1]) + (1 - p1) * nxt[: t + 1, 1 : t + 2, : t + 1]
        q2 = p2 * (1 + nxt[: t + 1, : t + 1, 1 : t + 2]) + (1 - p2) * nxt[: t + 1, : t + 1, : t + 1]
        values[t] = torch.maximum(q1, q2)
    return TwoArmBanditDP(H, ((a1, b1), (a2, b2)), values)


def bayes_optimal_bandit_value(horizon: int, priors: Sequence[Sequence[float]]) -> float:
    """Bayes-optimal expected total reward of a k-armed Bernoulli bandit over ``horizon`` pulls
    (memoised recursion over posterior tuples; arms with equal posteriors are exchangeable, so
    states are canonicalised by sorting). Exponential in k: meant for small problems and checks.

    Examples:
        >>> round(bayes_optimal_bandit_value(5, [(1, 1), (1, 1)]), 6)
        2.888889
    """
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon <= 0:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    if len(priors) == 0:
        raise ValueError(f"priors must give at least one arm's Beta parameters (a, b), got {priors!r}")
    start = tuple(sorted(_check_beta_prior(p) for p in priors))

    @functools.lru_cache(maxsize=None)
    def value(state: tuple, remaining: int) -> float:
        if remaining == 0:
            return 0.0
        best = 0.0
        for i, (a, b) in enumerate(state):
            if i and state[i] == state[i - 1]:
                continue
            p = a / (a + b)
            win = tuple(sorted(state[:i] + ((a + 1, b),) + state[i + 1 :]))
            lose = tuple(sorted(state[:i] + ((a, b + 1),) + state[i + 1 :]))
            q = p * (1 + value(win, remaining - 1)) + (1 - p) * value(lose, remaining - 1)
            best = max(best, q)
        return best

    return value(start, horizon)


def gittins_index(a: float, b: float, gamma: float, *, depth: int | None = None,
                  tol: float = 1e-7) -> float:
    """Gittins index of a Bernoulli arm with a ``Beta(a, b)`` posterior under discount ``γ``.

    Calibration against a retirement option (Whittle 1980): the index is the per-step reward ``λ``
    at which retiring for ``λ/(1-γ)`` and pulling optimally (with the option kept) are equally good:
    ``V(a,b) = max(λ/(1-γ), p + γ[p V(a+1,b) + (1-p) V(a,b+1)])``. The Beta tree is truncated at
    ``depth`` pulls (default: where ``γ^depth < 1e-9 · (1-γ)``; there the arm is valued as pulled forever
    at its posterior mean, or retired; a given ``depth`` must be a positive integer). ``λ`` is found by
    bisection to ``tol`` (a positive finite number).

    Examples:
        >>> round(gittins_index(1, 1, 0.9), 4)
        0.7029
    """
    a, b = _check_beta_prior((a, b), "Beta(a, b)")
    if not 0 < gamma < 1:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
    if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive finite number, got {tol!r}")
    if depth is None:
        depth = int(torch.tensor(1e-9 * (1 - gamma)).log().item() / torch.tensor(gamma).log().item()) + 1
        depth = max(50, min(depth, 5000))
    else:
        depth = _check_depth(depth)
    lo, hi = a / (a + b), 1.0
    # a batch of candidate λ per round: each round shrinks the bracket 64-fold
    while hi - lo > tol:
        lam = torch.linspace(lo, hi, 66, dtype=torch.float64)[1:-1]
        retire = lam / (1 - gamma)
        s = torch.arange(depth + 1, dtype=torch.float64)
        p = (a + s) / (a + b + depth)
        v = torch.maximum(retire.unsqueeze(-1), p / (1 - gamma))  # [L, depth+1] at the frontier
        for n in range(depth - 1, -1, -1):
            s = torch.arange(n + 1, dtype=torch.float64)
            p = (a + s) / (a + b + n)
            cont = p + gamma * (p * v[:, 1 : n + 2] + (1 - p) * v[:, : n + 1])
            v = torch.maximum(retire.unsqueeze(-1), cont)
            if n == 0:
                pull_root = cont[:, 0]
        better = pull_root > retire + 1e-15
        idx = int(better.sum())  # λ values below the index prefer pulling
        new_lo = float(lam[idx - 1]) if idx > 0 else lo
        new_hi = float(lam[idx]) if idx < len(lam) else hi
        lo, hi = new_lo, new_hi
    return 0.5 * (lo + hi)


def gittins_table(a0: float, b0: float, gamma: float, max_pulls: int, *, resolution: int = 4096,
                  depth: int | None = None) -> torch.Tensor:
    """Gittins indices of every posterior ``Beta(a0 + s, b0 + f)`` with ``s + f ≤ max_pulls``, as a
    ``[max_pulls+1, max_pulls+1]`` table indexed ``[s, f]`` (NaN where ``s + f > max_pulls``).

    One backward pass over the Beta tree per candidate ``λ`` on a grid of ``resolution`` points
    decides for *every* state at once whether pulling beats retiring, so the whole table costs one
    batched DP; indices are exact to ``1/resolution`` (the grid step, ``resolution`` a positive
    integer). ``depth`` (a positive integer; default where ``γ^depth < 1e-6 · (1-γ)``) is how many
    pulls past ``max_pulls`` the tree runs before its frontier values the arm at its posterior mean.
    """
    a0, b0 = _check_beta_prior((a0, b0), "Beta(a0, b0)")
    if not 0 < gamma < 1:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
    if isinstance(max_pulls, bool) or not isinstance(max_pulls, int) or max_pulls < 0:
        raise ValueError(f"max_pulls must be a non-negative integer, got {max_pulls!r}")
    if isinstance(resolution, bool) or not isinstance(resolution, numbers.Integral) or resolution <= 0:
        raise ValueError(f"resolution must be a positive integer (points of the λ grid), got {resolution!r}")
    if depth is None:
        depth = max(int(torch.tensor(1e-6 * (1 - gamma)).log().item() / torch.tensor(gamma).log().item()) + 1, 1)
    else:
        depth = _check_depth(depth)
    D = max_pulls + depth
    lam = (torch.arange(resolution, dtype=torch.float64) + 0.5) / resolution
    retire = (lam / (1 - gamma)).unsqueeze(-1)
    s = torch.arange(D + 1, dtype=torch.float64)
    v = torch.maximum(retire, ((a0 + s) / (a0 + b0 + D) / (1 - gamma)).unsqueeze(0))
    table = torch.full((max_pulls + 1, max_pulls + 1), float("nan"), dtype=torch.float64)
    for n in range(D - 1, -1, -1):
        s = torch.arange(n + 1, dtype=torch.float64)
        p = (a0 + s) / (a0 + b0 + n)
        cont = p + gamma * (p * v[:, 1 : n + 2] + (1 - p) * v[:, : n + 1])
        if n <= max_pulls:
            pulls = (cont > retire).sum(0)  # λ grid points where pulling is strictly better
            idx = (pulls.to(torch.float64)) / resolution
            succ = torch.arange(n + 1)
            table[succ, n - succ] = idx
        v = torch.maximum(retire, cont)
    return table
