"""The belief planners' action choice in one compiled loop (numba, CPU): the greedy action of each
sub-env's current state with ties broken by the given uniforms, exactly as
:func:`~brl_torchrl.policies.random_argmax` breaks them with the same uniforms."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def greedy_actions(q, s, noise, atol):
    """``argmax_a q[i, s[i], a]`` per row of ``q [n, S, A]`` (float64), ties within
    ``atol·(1 + |max|)`` of the maximum broken by the largest ``noise [n, A] + 1`` (float32, as the
    tensor version adds it), the first index among equals. Returns ``(actions, i)``: ``i = -1``, or the
    first row whose state lies outside ``q`` (the actions are then not to be used)."""
    n, A = noise.shape
    out = np.empty(n, np.int64)
    one = np.float32(1.0)
    for i in range(n):
        if s[i] < 0 or s[i] >= q.shape[1]:
            return out, i
        best = q[i, s[i], 0]
        nan = np.isnan(best)
        for a in range(1, A):
            v = q[i, s[i], a]
            nan |= np.isnan(v)
            if v > best:
                best = v
        floor = best if np.isinf(best) else best - atol * (1.0 + abs(best))
        pick, top = 0, np.float32(-1.0)
        for a in range(A):
            w = noise[i, a] + one if (not nan and q[i, s[i], a] >= floor) else np.float32(0.0)
            if w > top:
                top, pick = w, a
        out[i] = pick
    return out, -1
