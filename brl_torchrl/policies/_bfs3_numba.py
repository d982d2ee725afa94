"""numba kernel of BFS3 (Asmuth & Littman 2011): forward search sparse sampling over hyper-states.

The tree arrays of one FSSS search (Walsh, Goschin & Littman 2010) are allocated once per run and
reused by every search of that run; :func:`_fsss` grows one tree from a root hyper-state.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _sample_successor(probs, total, K):
    u = np.random.random() * total
    acc = 0.0
    last = -1
    for k in range(K):
        if probs[k] > 0:
            last = k
            acc += probs[k]
            if u < acc:
                return k
    return last  # u rounded up to the total


@njit(cache=True)
def _predictive(probs, s, a, cnt, alpha, group, valid, K):
    """The posterior-predictive weights (unnormalised) of ``(s, a)``'s successors; their sum."""
    g = group[s, a]
    total = 0.0
    for k in range(K):
        w = alpha[g, k] + cnt[g, k] if valid[s, a, k] and alpha[g, k] > 0 else 0.0
        probs[k] = w
        total += w
    return total


@njit(cache=True)
def _fsss(root, cnt, trials, alpha, group, succ, valid, rewards, C, depth, gamma, v_max, v_min,
          node_state, node_depth, block, upper, lower, child, child_mult, child_rew, child_k, n_child,
          q_up, q_lo, probs, path_node, path_act, path_g, path_k):
    """``trials`` FSSS trials from the hyper-state ``(root, cnt)``; the tree is left in the arrays
    (node 0 the root, block ``block[0]`` its action bounds). ``cnt`` is restored on return."""
    A = group.shape[1]
    K = alpha.shape[1]
    node_state[0] = root
    node_depth[0] = 0
    block[0] = -1
    upper[0], lower[0] = v_max[0], v_min[0]
    n_nodes = 1
    n_blocks = 0
    for _ in range(trials):
        node = 0
        steps = 0
        while node_depth[node] < depth:
            s = node_state[node]
            d = node_depth[node]
            if block[node] < 0:
                x = n_blocks
                block[node] = x
                n_blocks += 1
                # C draws of every action's next state from this node's posterior predictive
                for a in range(A):
                    total = _predictive(probs, s, a, cnt, alpha, group, valid, K)
                    m = 0
                    for _c in range(C):
                        kk = _sample_successor(probs, total, K)
                        found = -1
                        for j in range(m):
                            if child_k[x, a, j] == kk:
                                found = j
                        if found >= 0:
                            child_mult[x, a, found] += 1.0
                        else:
                            nid = n_nodes
                            n_nodes += 1
                            node_state[nid] = succ[s, a, kk]
                            node_depth[nid] = d + 1
                            block[nid] = -1
                            upper[nid], lower[nid] = v_max[d + 1], v_min[d + 1]
                            child[x, a, m] = nid
                            child_k[x, a, m] = kk
                            child_mult[x, a, m] = 1.0
                            child_rew[x, a, m] = rewards[s, a, kk]
                            m += 1
                    n_child[x, a] = m
                    qu, ql = 0.0, 0.0
                    for j in range(m):
                        w = child_mult[x, a, j] / C
                        qu += w * (child_rew[x, a, j] + gamma * upper[child[x, a, j]])
                        ql += w * (child_rew[x, a, j] + gamma * lower[child[x, a, j]])
                    q_up[x, a], q_lo[x, a] = qu, ql
            x = block[node]
            # the action of highest upper bound (ties at random) ...
            a_best, best, ties = 0, -np.inf, 0
            for a in range(A):
                if q_up[x, a] > best:
                    a_best, best, ties = a, q_up[x, a], 1
                elif q_up[x, a] == best:
                    ties += 1
                    if np.random.random() * ties < 1.0:
                        a_best = a
            # ... then the child of largest (U - L) * multiplicity (ties at random)
            j_best, gap_best, ties = -1, 0.0, 0
            for j in range(n_child[x, a_best]):
                c_id = child[x, a_best, j]
                gap = (upper[c_id] - lower[c_id]) * child_mult[x, a_best, j]
                if gap > gap_best:
                    j_best, gap_best, ties = j, gap, 1
                elif gap == gap_best and gap > 0:
                    ties += 1
                    if np.random.random() * ties < 1.0:
                        j_best = j
            if j_best < 0:
                break  # the bounds of this subtree have met
            g = group[s, a_best]
            k = child_k[x, a_best, j_best]
            path_node[steps], path_act[steps], path_g[steps], path_k[steps] = node, a_best, g, k
            steps += 1
            cnt[g, k] += 1  # the belief is updated along the path
            node = child[x, a_best, j_best]
        # the node where the trial stopped: its bounds are those of its best actions
        if block[node] >= 0:
            x = block[node]
            up, lo = -np.inf, -np.inf
            for b in range(A):
                up = max(up, q_up[x, b])
                lo = max(lo, q_lo[x, b])
            upper[node], lower[node] = up, lo
        # back up the bounds along the path and restore the counts
        for t in range(steps - 1, -1, -1):
            nd, a = path_node[t], path_act[t]
            x = block[nd]
            qu, ql = 0.0, 0.0
            for j in range(n_child[x, a]):
                w = child_mult[x, a, j] / C
                c_id = child[x, a, j]
                qu += w * (child_rew[x, a, j] + gamma * upper[c_id])
                ql += w * (child_rew[x, a, j] + gamma * lower[c_id])
            q_up[x, a], q_lo[x, a] = qu, ql
            up, lo = -np.inf, -np.inf
            for b in range(A):
                up = max(up, q_up[x, b])
                lo = max(lo, q_lo[x, b])
            upper[nd], lower[nd] = up, lo
            cnt[path_g[t], path_k[t]] -= 1


@njit(cache=True)
def _search_one(root, counts, alpha, group, succ, valid, rewards, branching, depth, budget, gamma,
                v_max, v_min, root_samples, seed):
    np.random.seed(seed)
    S, A = group.shape
    G, K = alpha.shape
    C = branching
    # root_samples: BFS3's root (C draws per action, one FSSS tree of budget // C trials each);
    # otherwise one FSSS tree of `budget` trials from the root itself
    trials = max(1, budget // C) if root_samples else budget
    n_exp = 1 + trials * depth  # at most one expansion per step of a trial
    cap = 1 + n_exp * A * C
    node_state = np.zeros(cap, dtype=np.int64)
    node_depth = np.zeros(cap, dtype=np.int64)
    block = -np.ones(cap, dtype=np.int64)
    upper = np.zeros(cap)
    lower = np.zeros(cap)
    child = -np.ones((n_exp, A, C), dtype=np.int64)
    child_mult = np.zeros((n_exp, A, C))
    child_rew = np.zeros((n_exp, A, C))
    child_k = np.zeros((n_exp, A, C), dtype=np.int64)
    n_child = np.zeros((n_exp, A), dtype=np.int64)
    q_up = np.zeros((n_exp, A))
    q_lo = np.zeros((n_exp, A))
    probs = np.zeros(K)
    path_node = np.zeros(depth, dtype=np.int64)
    path_act = np.zeros(depth, dtype=np.int64)
    path_g = np.zeros(depth, dtype=np.int64)
    path_k = np.zeros(depth, dtype=np.int64)
    cnt = counts.copy()
    out = np.zeros((2, A))
    if not root_samples:
        _fsss(root, cnt, trials, alpha, group, succ, valid, rewards, C, depth, gamma, v_max, v_min,
              node_state, node_depth, block, upper, lower, child, child_mult, child_rew, child_k,
              n_child, q_up, q_lo, probs, path_node, path_act, path_g, path_k)
        for a in range(A):
            out[0, a] = q_lo[0, a]
            out[1, a] = q_up[0, a]
        return out
    # Q(s, a) = 1/C sum_c [R(s, a, s'_c) + gamma V(s'_c, counts + 1[s, a, s'_c])], V's bounds by FSSS
    for a in range(A):
        total = _predictive(probs, root, a, cnt, alpha, group, valid, K)
        g = group[root, a]
        for _c in range(C):
            kk = _sample_successor(probs, total, K)
            cnt[g, kk] += 1
            _fsss(succ[root, a, kk], cnt, trials, alpha, group, succ, valid, rewards, C, depth, gamma,
                  v_max, v_min, node_state, node_depth, block, upper, lower, child, child_mult,
                  child_rew, child_k, n_child, q_up, q_lo, probs, path_node, path_act, path_g, path_k)
            cnt[g, kk] -= 1
            # the subtree's root bounds are those of its best actions
            up, lo = -np.inf, -np.inf
            for b in range(A):
                up = max(up, q_up[0, b])
                lo = max(lo, q_lo[0, b])
            r = rewards[root, a, kk]
            out[0, a] += (r + gamma * lo) / C
            out[1, a] += (r + gamma * up) / C
            # a fresh probs for the next draw: _fsss overwrote it
            total = _predictive(probs, root, a, cnt, alpha, group, valid, K)
    return out


@njit(parallel=True, cache=True)
def bfs3_search(roots, counts, alpha, group, succ, valid, rewards, branching, depth, budget, gamma,
                v_max, v_min, root_samples, seeds):
    """``[B, 2, A]``: lower and upper bounds of the root action values of ``B`` searches.

    ``v_max`` / ``v_min [depth + 1]``: the bounds of a node not yet expanded at each depth (a node at
    ``depth`` is a leaf)."""
    B = roots.shape[0]
    A = group.shape[1]
    out = np.empty((B, 2, A))
    for i in prange(B):
        out[i] = _search_one(roots[i], counts[i], alpha, group, succ, valid, rewards, branching, depth,
                             budget, gamma, v_max, v_min, root_samples, seeds[i])
    return out
