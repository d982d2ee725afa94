"""numba kernels of exact goal search (:mod:`brl_torchrl.planning.goal_search`): the depth-first
branch and bound over open-loop plans and its admissible bound, and the forward pass over unvisited
sets of posterior sampling. Array arguments are numpy (int64 / float64); the Python API, its checks
and the meaning of every argument live in :mod:`brl_torchrl.planning.goal_search`."""
from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.typed import Dict

__all__ = ["search_bound", "branch_and_bound", "ps_layers"]


# --------------------------------------------------------------------------- branch and bound
@njit(cache=True)
def search_bound(e, t, pos, U, H, n, cand, dist, w, L, cnt):
    """Admissible bound on the gain still to come from ``(e, t, pos, U)`` (in units of 1/C), and
    whether some goal of ``U`` can still be reached in this episode."""
    h = 0.0
    for k in range(H + 2):
        cnt[k] = 0
    for b in range(n):
        if (U >> b) & 1:
            h += L[e, b]
            d = dist[pos, cand[b]]
            if d < 1:
                d = 1
            if t + d <= H:
                cnt[t + d] += 1
    avail = 0
    filled = False
    for k in range(t + 1, H + 1):
        avail += cnt[k]
        if avail > 0:
            h += w[e, k]
            avail -= 1
            filled = True
    return h, filled


@njit(cache=True)
def branch_and_bound(E, H, n, start, nbr, bit, cand, dist, w, L, stay, tol, shift_t, shift_p, shift_e, U0):
    """Depth-first branch and bound (explicit stack, one frame per step). Returns the best gain (in
    units of 1/C), its plan ``[E, H]`` and the number of nodes entered."""
    A = nbr.shape[1]
    D = E * H + 2
    fe = np.zeros(D, dtype=np.int64)
    ft = np.zeros(D, dtype=np.int64)
    fpos = np.zeros(D, dtype=np.int64)
    fU = np.zeros(D, dtype=np.int64)
    facc = np.zeros(D)
    cha = np.zeros((D, A), dtype=np.int64)
    chv = np.zeros((D, A))
    chg = np.zeros((D, A))
    fm = np.zeros(D, dtype=np.int64)
    fi = np.zeros(D, dtype=np.int64)
    tmp_a = np.zeros(A, dtype=np.int64)
    tmp_v = np.zeros(A)
    tmp_g = np.zeros(A)
    cnt = np.zeros(H + 2, dtype=np.int64)
    memo = Dict.empty(key_type=types.int64, value_type=types.float64)
    path = np.zeros((E, H), dtype=np.int64)
    best_path = np.zeros((E, H), dtype=np.int64)
    best = -np.inf
    nodes = 0
    sp = 0
    fe[0], ft[0], fpos[0], fU[0], facc[0] = 0, 0, start, U0, 0.0
    enter = True
    while sp >= 0:
        if enter:
            enter = False
            e, t, pos, U, acc = fe[sp], ft[sp], fpos[sp], fU[sp], facc[sp]
            expanded = False
            while True:
                nodes += 1
                if e == E:
                    if acc > best + tol:
                        best = acc
                        best_path[:, :] = path
                    break
                if t == H:
                    e, t, pos = e + 1, 0, start
                    continue
                key = U | (t << shift_t) | (pos << shift_p) | (e << shift_e)
                if key in memo and acc <= memo[key]:  # reached before with at least this much
                    break
                memo[key] = acc
                h, filled = search_bound(e, t, pos, U, H, n, cand, dist, w, L, cnt)
                if acc + h <= best + tol:
                    break
                if not filled:  # nothing left to find in this episode: idle to its end
                    for j in range(t, H):
                        path[e, j] = stay[pos]
                    e, t, pos = e + 1, 0, start
                    continue
                m = 0
                for a in range(A):
                    s2 = nbr[pos, a]
                    dup = False
                    for a0 in range(a):
                        if nbr[pos, a0] == s2:
                            dup = True
                    b = bit[s2]
                    new = b >= 0 and ((U >> b) & 1) == 1
                    if dup or (s2 == pos and not new):  # a step that neither moves nor finds is never needed
                        continue
                    g = 0.0
                    U2 = U
                    if new:
                        g = w[e, t + 1] + L[e, b]
                        U2 = U & ~(np.int64(1) << b)
                    h2, _ = search_bound(e, t + 1, s2, U2, H, n, cand, dist, w, L, cnt)
                    tmp_a[m], tmp_v[m], tmp_g[m] = a, g + h2, g
                    m += 1
                order = np.argsort(-tmp_v[:m], kind="mergesort")  # by decreasing bound, ties by action
                for i in range(m):
                    cha[sp, i], chv[sp, i], chg[sp, i] = tmp_a[order[i]], tmp_v[order[i]], tmp_g[order[i]]
                fm[sp], fi[sp] = m, 0
                fe[sp], ft[sp], fpos[sp], fU[sp], facc[sp] = e, t, pos, U, acc
                expanded = True
                break
            if not expanded:
                sp -= 1
            continue
        i = fi[sp]
        if i >= fm[sp] or facc[sp] + chv[sp, i] <= best + tol:
            sp -= 1
            continue
        fi[sp] = i + 1
        e, t, pos = fe[sp], ft[sp], fpos[sp]
        a = cha[sp, i]
        s2 = nbr[pos, a]
        U = fU[sp]
        if chg[sp, i] > 0.0:
            U = U & ~(np.int64(1) << bit[s2])
        path[e, t] = a
        sp += 1
        fe[sp], ft[sp], fpos[sp], fU[sp], facc[sp] = e, t + 1, s2, U, facc[sp - 1] + chg[sp - 1, i]
        enter = True
    return best, best_path, nodes


# --------------------------------------------------------------------------- posterior sampling
@njit(cache=True)
def ps_layers(E, n, p_start, p_mask, p_prob, ret_target, ret_other, oracle, miss):
    """Forward pass over the unvisited sets of posterior sampling: ``out[e]`` = Σ_g p(g) E[return of
    episode e | g]. ``layer`` maps an unvisited set U to P(episode e starts with U, goal unfound)."""
    out = np.zeros(E)
    found_oracle = 0.0  # Σ over goals found so far of P(found) * oracle return (per later episode)
    layer = Dict.empty(key_type=types.int64, value_type=types.float64)
    layer[(np.int64(1) << n) - 1] = 1.0
    for e in range(E):
        out[e] += found_oracle
        nxt = Dict.empty(key_type=types.int64, value_type=types.float64)
        new_found = 0.0
        for U, q in layer.items():
            m = 0
            for b in range(n):
                m += (U >> b) & 1
            for tb in range(n):
                if not (U >> tb) & 1:
                    continue
                for j in range(p_start[tb], p_start[tb + 1]):
                    wgt = q * p_prob[j] / (m * m)  # P(U) P(target) P(path) P(goal = a given cell)
                    hit = p_mask[j] & U
                    k = 0
                    r = 0.0
                    o = 0.0
                    for b in range(n):
                        if (hit >> b) & 1:
                            k += 1
                            r += ret_target[b] if b == tb else ret_other[b]
                            o += oracle[b]
                    out[e] += wgt * (r + (m - k) * miss)
                    new_found += wgt * o
                    if m - k > 0 and e + 1 < E:
                        U2 = U & ~hit
                        nxt[U2] = nxt.get(U2, 0.0) + wgt * (m - k)
        found_oracle += new_found
        layer = nxt
    return out
