"""numba kernels of the per-step solves of the belief planners: a batch of small sparse MDPs
``(succ [S, A, K], probs [n, S, A, K], r̄ [n, S, A])`` sharing one successor structure, one
compiled loop per MDP, MDPs in parallel over CPU cores.

The batched torch solvers pay ~10 tensor dispatches per sweep for the whole batch, and the batch
sweeps until its slowest member converges; for the MDPs of a belief planner (a few states, one
solve per real step for thousands of runs) that dispatch is all the time. These kernels do the same
arithmetic per MDP and stop each MDP on its own rule.

* :func:`sparse_value_iteration` -- exactly :func:`~brl_torchrl.planning.value_iteration`'s sweep,
  span rule, freezing of converged MDPs and MacQueen midpoint, so it returns the same values (up to
  the order of the sums over successors).
* :func:`sparse_policy_iteration` -- Howard's policy iteration from the greedy policy of warm-start
  values, each evaluation an exact dense ``S x S`` solve (Gaussian elimination, partial pivoting):
  the exact ``V*``, in a few iterations when the warm start is close, as it is from one real step
  to the next.
* :func:`dirichlet_plan` -- the belief planners' step: each sub-env's model built from its
  Dirichlet statistics (posterior mean plus an exploration bonus, or a posterior draw) inside the
  kernel, then solved by either of the above.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

#: MDPs are split into at most this many chunks for the threads; each chunk allocates its scratch once
CHUNKS = 64
#: LLVM may reorder the few-term sums and fuse multiply-adds (no assumption about inf or NaN, which
#: the stopping rules use)
FAST = {"reassoc", "contract", "nsz", "arcp"}
# The helpers are inlined into the parallel kernels (inline="always", numba's IR inlining): a call
# with a dozen array arguments costs as much as a 5-state model's arithmetic. Measured on the BEB
# step of Chain (10 000 sub-envs, one core): 0.72 -> 0.54 µs per sub-env.


@njit(cache=True, fastmath=FAST, inline="always")
def _backup(succ, p, r, gamma, term, v, q):
    """``q[s, a] = r[s, a] + γ Σ_k p[s, a, k] v[succ[s, a, k]]`` (terminal: ``v`` read as 0, ``q`` 0)."""
    S, A, K = succ.shape
    any_term = False
    for s in range(S):
        any_term |= term[s]
    for s in range(S):
        if term[s]:
            for a in range(A):
                q[s, a] = 0.0
            continue
        for a in range(A):
            acc = 0.0
            if any_term:
                for k in range(K):
                    j = succ[s, a, k]
                    if not term[j]:
                        acc += p[s, a, k] * v[j]
            else:
                for k in range(K):
                    acc += p[s, a, k] * v[succ[s, a, k]]
            q[s, a] = r[s, a] + gamma * acc


@njit(cache=True, inline="always")
def _vi_one(succ, p, r, gamma, term, threshold, v, q, max_iterations, v_new):
    S, A, K = succ.shape
    lo = 0.0
    hi = 0.0
    err = np.inf
    it = 0
    while it < max_iterations:
        _backup(succ, p, r, gamma, term, v, q)
        d_lo = np.inf
        d_hi = -np.inf
        for s in range(S):
            best = q[s, 0]
            for a in range(1, A):
                if q[s, a] > best:
                    best = q[s, a]
            v_new[s] = best
            d = best - v[s]
            if d < d_lo:
                d_lo = d
            if d > d_hi:
                d_hi = d
        for s in range(S):
            v[s] = v_new[s]
        lo, hi, err = d_lo, d_hi, d_hi - d_lo
        it += 1
        if err < threshold:
            break
    shift = gamma / (1.0 - gamma) * (lo + hi) / 2.0
    for s in range(S):
        v[s] = 0.0 if term[s] else v[s] + shift
    _backup(succ, p, r, gamma, term, v, q)
    return it, err


@njit(parallel=True, cache=True)
def sparse_value_iteration(succ, probs, rewards, gamma, terminal, threshold, values, max_iterations):
    """Value iteration with the span rule per MDP; ``values [n, S]`` (the warm start) is overwritten
    with the result. Returns ``(q [n, S, A], sweeps [n], last span [n])``."""
    n = probs.shape[0]
    S, A, K = succ.shape
    q = np.empty((n, S, A))
    sweeps = np.zeros(n, dtype=np.int64)
    err = np.zeros(n)
    chunks = min(n, CHUNKS)
    for c in prange(chunks):
        v_new = np.empty(S)  # scratch, once per chunk of MDPs
        for i in range(c * n // chunks, (c + 1) * n // chunks):
            sweeps[i], err[i] = _vi_one(succ, probs[i], rewards[i], gamma, terminal, threshold, values[i], q[i],
                                        max_iterations, v_new)
    return q, sweeps, err


@njit(cache=True, inline="always")
def _evaluate(succ, p, r, gamma, term, pi, m, b, v):
    """``v = (I - γ P_π)^{-1} r_π`` by Gaussian elimination with partial pivoting (terminal: 0).
    Returns False when the system is singular."""
    S, A, K = succ.shape
    for s in range(S):
        for j in range(S):
            m[s, j] = 0.0
        m[s, s] = 1.0
        if term[s]:
            b[s] = 0.0
            continue
        a = pi[s]
        b[s] = r[s, a]
        for k in range(K):
            j = succ[s, a, k]
            if not term[j]:
                m[s, j] -= gamma * p[s, a, k]
    for c in range(S):
        piv = c
        big = abs(m[c, c])
        for row in range(c + 1, S):
            if abs(m[row, c]) > big:
                big = abs(m[row, c])
                piv = row
        if big < 1e-300:
            return False
        if piv != c:
            for j in range(c, S):
                m[c, j], m[piv, j] = m[piv, j], m[c, j]
            b[c], b[piv] = b[piv], b[c]
        for row in range(c + 1, S):
            f = m[row, c] / m[c, c]
            if f != 0.0:
                for j in range(c + 1, S):
                    m[row, j] -= f * m[c, j]
                b[row] -= f * b[c]
    for c in range(S - 1, -1, -1):
        acc = b[c]
        for j in range(c + 1, S):
            acc -= m[c, j] * v[j]
        v[c] = acc / m[c, c]
    return True


@njit(cache=True, inline="always")
def _pi_one(succ, p, r, gamma, term, v, q, pi, start_greedy, max_iterations, rtol, m, b):
    S, A, K = succ.shape
    if start_greedy:  # the first policy: greedy on the warm-start values (lowest index on ties)
        _backup(succ, p, r, gamma, term, v, q)
        for s in range(S):
            pi[s] = 0
            for a in range(1, A):
                if q[s, a] > q[s, pi[s]]:
                    pi[s] = a
    it = 0
    stable = False
    while it < max_iterations:
        if not _evaluate(succ, p, r, gamma, term, pi, m, b, v):
            return -1
        _backup(succ, p, r, gamma, term, v, q)
        it += 1
        stable = True
        for s in range(S):  # switch only to a strictly better action, so the loop ends
            best_a = 0
            for a in range(1, A):
                if q[s, a] > q[s, best_a]:
                    best_a = a
            cur = q[s, pi[s]]
            if q[s, best_a] > cur + rtol * (1.0 + abs(cur)):
                pi[s] = best_a
                stable = False
        if stable:
            break
    return it if stable else -2


@njit(parallel=True, cache=True)
def sparse_policy_iteration(succ, probs, rewards, gamma, terminal, values, policy, start_greedy, max_iterations,
                            rtol):
    """Policy iteration per MDP from ``policy [n, S]`` (or, with ``start_greedy``, from the greedy
    policy of ``values [n, S]``); ``values`` and ``policy`` are overwritten with ``V*`` and the
    final policy. Returns ``(q [n, S, A], evaluations [n])``: ``-1`` marks a singular evaluation,
    ``-2`` a policy still changing after ``max_iterations`` evaluations."""
    n = probs.shape[0]
    S, A, K = succ.shape
    q = np.empty((n, S, A))
    evals = np.zeros(n, dtype=np.int64)
    chunks = min(n, CHUNKS)
    for c in prange(chunks):
        m = np.empty((S, S))
        b = np.empty(S)
        for i in range(c * n // chunks, (c + 1) * n // chunks):
            evals[i] = _pi_one(succ, probs[i], rewards[i], gamma, terminal, values[i], q[i], policy[i],
                               start_greedy, max_iterations, rtol, m, b)
    return q, evals


@njit(cache=True, fastmath=FAST, inline="always")
def _model(theta, offset, mask, group, rewards, bonus_kind, beta, visits, visit_offset, p, r):
    """One MDP of a Dirichlet planner: ``p[s, a, k] ∝ (offset[s, a, k] + θ[group(s, a), k]) ·
    mask[s, a, k]`` (offset: the prior's α to add to counts, or 0 for sampled parameters or model
    rows; mask: 1 on the pair's possible outcomes), ``r̄(s, a) = Σ_k p r(s, a, k)`` plus the bonus
    ``β/(1+n)`` (kind 1, BEB) or ``β/√max(n, 1)`` (kind 2, MBIE-EB) on the counts
    ``n = visits[s, a]`` the caller gives, or, where ``visits`` has no rows (``[0, A]``), on
    ``n = visit_offset[s, a] + Σ_k θ[group(s, a), k]`` (θ the counts)."""
    S, A, K = mask.shape
    for s in range(S):
        for a in range(A):
            g = group[s, a]
            tot = 0.0
            for k in range(K):
                w = (offset[s, a, k] + theta[g, k]) * mask[s, a, k]
                p[s, a, k] = w
                tot += w
            inv = 1.0 / max(tot, 1e-30)
            rbar = 0.0
            for k in range(K):
                p[s, a, k] *= inv
                rbar += p[s, a, k] * rewards[s, a, k]
            if bonus_kind:
                if visits.shape[0]:
                    n = visits[s, a]
                else:
                    n = 0.0
                    for k in range(K):
                        n += theta[g, k]
                    n += visit_offset[s, a]
                rbar += beta / (1.0 + n) if bonus_kind == 1 else beta / np.sqrt(max(n, 1.0))
            r[s, a] = rbar


@njit(parallel=True, cache=True)
def dirichlet_plan(theta, offset, mask, group, succ, rewards, bonus_kind, beta, visits, visit_offset, gamma,
                   terminal, values, method, threshold, max_iterations, rtol):
    """Build each sub-env's model from its Dirichlet statistics ``theta [n, G, K]`` (see
    :func:`_model`; ``rewards [m, S, A, K]`` and the bonus counts ``visits [m', S, A]`` with ``m``,
    ``m'`` 1 or ``n``; ``visits [1, 0, A]``: the counts ``theta`` plus ``visit_offset [S, A]``) and
    solve it, warm-started from
    ``values [n, S]`` (overwritten): value iteration (``method`` 0, span rule ``threshold``) or
    policy iteration (1). Returns ``(q [n, S, A], iterations [n], last span [n])``; policy
    iteration marks a singular evaluation by ``-1`` and a cap reached by ``-2``."""
    n = theta.shape[0]
    S, A, K = succ.shape
    q = np.empty((n, S, A))
    its = np.zeros(n, dtype=np.int64)
    err = np.zeros(n)
    shared = rewards.shape[0] == 1
    chunks = min(n, CHUNKS)
    for c in prange(chunks):
        p = np.empty((S, A, K))  # scratch, once per chunk of sub-envs
        r = np.empty((S, A))
        pi = np.empty(S, dtype=np.int64)
        m = np.empty((S, S))
        b = np.empty(S)
        for i in range(c * n // chunks, (c + 1) * n // chunks):
            _model(theta[i], offset, mask, group, rewards[0] if shared else rewards[i], bonus_kind, beta,
                   visits[0] if visits.shape[0] == 1 else visits[i], visit_offset, p, r)
            if method == 0:
                its[i], err[i] = _vi_one(succ, p, r, gamma, terminal, threshold, values[i], q[i],
                                         max_iterations, b)
            else:
                its[i] = _pi_one(succ, p, r, gamma, terminal, values[i], q[i], pi, True, max_iterations, rtol,
                                 m, b)
    return q, its, err
