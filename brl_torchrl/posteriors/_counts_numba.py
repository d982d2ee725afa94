"""The belief's count update in one compiled loop (numba, CPU): ``counts`` plus one observed
transition per sub-env, as :meth:`~brl_torchrl.posteriors.DirichletPosterior.update_counts` does with
a handful of tensor operations (whose dispatch is the whole cost at a thousand sub-envs)."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def add_transitions(counts, num_outcomes, outcome_index, group, s, a, s_next):
    """``counts [n, G·K]`` plus one at ``(group(s, a), outcome(s, a, s'))`` in each row, as a new array.
    Returns ``(counts, i, why)``: ``i = -1`` when every transition was counted, else the first row
    whose transition the tying map rules out (``why`` 0) or whose indices lie outside the tables
    (``why`` 1); the counts are then not to be used."""
    n = counts.shape[0]
    S, A, _ = outcome_index.shape
    K = num_outcomes
    out = counts.copy()
    for i in range(n):
        si, ai, sj = s[i], a[i], s_next[i]
        if si < 0 or si >= S or ai < 0 or ai >= A or sj < 0 or sj >= S:
            return out, i, 1
        k = outcome_index[si, ai, sj]
        if k < 0:
            return out, i, 0
        out[i, group[si, ai] * K + k] += 1
    return out, np.int64(-1), 0
