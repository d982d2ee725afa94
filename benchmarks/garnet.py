"""Sparse random "Garnet" MDPs (Archibald et al. 1995): every (s, a) has ``branching`` distinct
successors drawn uniformly, with probabilities from a uniform random partition of [0, 1] and a
reward uniform in [0, 1]. Generated with numpy so that other toolboxes can solve the very same
problem (see ``bench_value_iteration.py --toolbox``)."""
from __future__ import annotations

import numpy as np


def garnet(num_states: int, num_actions: int, branching: int = 5, seed: int = 0):
    """``(successors [S, A, K] int64, probs [S, A, K] float64, rewards [S, A] float64)``."""
    rng = np.random.default_rng(seed)
    S, A, K = num_states, num_actions, branching
    # K distinct successors per (s, a): the first K of a random permutation (argsort of noise)
    succ = np.argsort(rng.random((S * A, S)), axis=1)[:, :K].reshape(S, A, K)
    cuts = np.sort(rng.random((S, A, K - 1)), axis=-1)
    edges = np.concatenate([np.zeros((S, A, 1)), cuts, np.ones((S, A, 1))], axis=-1)
    probs = np.diff(edges, axis=-1)
    rewards = rng.random((S, A))
    return succ.astype(np.int64), probs, rewards
