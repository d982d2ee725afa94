"""Compiled Dirichlet draws for many small posteriors at once (numba, CPU), for PSRL's
``sampler="numba"``.

Each batch element has its own random stream: a splitmix64 generator (Steele, Lea & Flood 2014)
started from that element's 64-bit seed, so the draws depend on the seeds alone, not on how the
elements are spread over threads. ``Gamma(α)`` by Marsaglia & Tsang (2000) for ``α ≥ 1``
(normals by the polar method) and by ``Gamma(α + 1) · U^{1/α}`` below 1, with ``U^{1/α}`` kept as
a log; each row is normalised relative to its largest such log
(``θ_k ∝ g_k · exp(log b_k − max_j log b_j)``), so tiny concentrations do not underflow to an
all-zero row. ``α = 0`` marks an impossible outcome: ``θ = 0`` there.

The streams differ from torch's sampler: the same seed gives other draws than
:func:`~brl_torchrl.posteriors.sample_dirichlet`, from the same distribution.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TO_UNIT = 1.0 / 9007199254740992.0  # 2^-53


@njit(cache=True, inline="always")
def _uniform(state):
    """``(next state, u)`` with ``u`` uniform on ``(0, 1)`` (53 bits, never 0 or 1)."""
    state = state + _GOLDEN
    z = state
    z = (z ^ (z >> _S30)) * _MIX1
    z = (z ^ (z >> _S27)) * _MIX2
    z = z ^ (z >> _S31)
    return state, ((z >> _S11) + 0.5) * _TO_UNIT


@njit(cache=True, inline="always")
def _normal(state, spare):
    """``(next state, x, next spare)`` with ``x ~ N(0, 1)``: Marsaglia's polar method makes a pair,
    the second is kept in ``spare`` (NaN: none kept) for the next call."""
    if spare == spare:
        return state, spare, np.nan
    while True:
        state, u1 = _uniform(state)
        state, u2 = _uniform(state)
        u1 = 2.0 * u1 - 1.0
        u2 = 2.0 * u2 - 1.0
        r = u1 * u1 + u2 * u2
        if 0.0 < r < 1.0:
            f = np.sqrt(-2.0 * np.log(r) / r)
            return state, u1 * f, u2 * f


@njit(cache=True, inline="always")
def _gamma(state, spare, a):
    """``(next state, g, log b, next spare)`` with ``G = g · exp(log b) ~ Gamma(a, 1)``, ``a > 0``:
    ``log b`` is 0 for ``a ≥ 1``, else the boost ``log(U)/a`` (kept as a log: it can underflow)."""
    boost = 0.0
    if a < 1.0:  # G = G' U^(1/a), G' ~ Gamma(a + 1)
        state, u = _uniform(state)
        boost = np.log(u) / a
        a = a + 1.0
    d = a - 1.0 / 3.0
    c = 1.0 / np.sqrt(9.0 * d)
    while True:
        state, x, spare = _normal(state, spare)
        v = 1.0 + c * x
        if v <= 0.0:
            continue
        v = v * v * v
        state, u = _uniform(state)
        x2 = x * x
        if u < 1.0 - 0.0331 * x2 * x2 or np.log(u) < 0.5 * x2 + d - d * v + d * np.log(v):  # squeeze first
            return state, d * v, boost, spare


@njit(parallel=True, cache=True)
def dirichlet_draws(alpha, seeds):
    """One ``Dirichlet(alpha[i, g])`` draw per row, ``alpha [m, G, K]`` float64 (0: impossible),
    element ``i`` from the stream of ``seeds[i]`` (uint64). Returns ``theta [m, G, K]``."""
    m, G, K = alpha.shape
    out = np.zeros((m, G, K))
    for i in prange(m):
        state = seeds[i]
        spare = np.nan
        boosts = np.empty(K)
        for g in range(G):
            top = -np.inf
            for k in range(K):
                a = alpha[i, g, k]
                if a > 0.0:
                    state, x, b, spare = _gamma(state, spare, a)
                    out[i, g, k] = x
                    boosts[k] = b
                    if b > top:
                        top = b
                else:
                    boosts[k] = -np.inf
            if top == -np.inf:  # a row with no possible outcome (cannot happen for a posterior)
                continue
            total = 0.0
            for k in range(K):
                if boosts[k] > -np.inf:
                    if boosts[k] != top:
                        out[i, g, k] *= np.exp(boosts[k] - top)
                    total += out[i, g, k]
            for k in range(K):
                out[i, g, k] /= total
    return out
