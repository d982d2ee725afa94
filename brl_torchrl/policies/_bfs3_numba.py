"""numba kernel of BFS3 (Asmuth & Littman 2011): forward search sparse sampling over hyper-states."""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _search_one(root, counts, alpha, group, succ, valid, rewards, branching, depth, budget, gamma,
                r_min, r_max, seed):
    np.random.seed(seed)
    S, A = group.shape
    G, K = alpha.shape
    C = branching
    n_exp = 1 + budget * depth  # at most one expansion per step of a trial
    cap = 1 + n_exp * A * C
    node_state = np.zeros(cap, dtype=np.int64)
    node_depth = np.zeros(cap, dtype=np.int64)
    block = -np.ones(cap, dtype=np.int64)  # expansion block of an expanded node
    upper = np.zeros(cap)
    lower = np.zeros(cap)
    child = -np.ones((n_exp, A, C), dtype=np.int64)
    child_mult = np.zeros((n_exp, A, C))
    child_rew = np.zeros((n_exp, A, C))
    child_k = np.zeros((n_exp, A, C), dtype=np.int64)
    n_child = np.zeros((n_exp, A), dtype=np.int64)
    q_up = np.zeros((n_exp, A))
    q_lo = np.zeros((n_exp, A))
    n_blocks = 0
    v_max = np.zeros(depth + 1)
    v_min = np.zeros(depth + 1)
    for d in range(depth + 1):
        horizon_left = depth - d
        factor = (1 - gamma**horizon_left) / (1 - gamma) if gamma < 1 else float(horizon_left)
        v_max[d] = r_max * factor
        v_min[d] = r_min * factor
    node_state[0] = root
    upper[0], lower[0] = v_max[0], v_min[0]
    n_nodes = 1
    cnt = counts.copy()
    path_node = np.zeros(depth, dtype=np.int64)
    path_act = np.zeros(depth, dtype=np.int64)
    path_g = np.zeros(depth, dtype=np.int64)
    path_k = np.zeros(depth, dtype=np.int64)
    probs = np.zeros(K)
    for _ in range(budget):
        node = 0
        steps = 0
        while node_depth[node] < depth:
            s = node_state[node]
            d = node_depth[node]
            if block[node] < 0:
                block[node] = n_blocks
                n_blocks += 1
                x = block[node]
                # C samples of the next state of every action from the posterior predictive
                for a in range(A):
                    g = group[s, a]
                    total = 0.0
                    for k in range(K):
                        w = alpha[g, k] + cnt[g, k] if valid[s, a, k] and alpha[g, k] > 0 else 0.0
                        probs[k] = w
                        total += w
                    m = 0
                    for _c in range(C):
                        u = np.random.random() * total
                        acc = 0.0
                        kk = K - 1
                        for k in range(K):
                            acc += probs[k]
                            if probs[k] > 0 and u < acc:
                                kk = k
                                break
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
            # the action of highest upper bound, then the child of largest weighted bound gap
            a_best, best, ties = 0, -np.inf, 0
            for a in range(A):
                if q_up[x, a] > best:
                    a_best, best, ties = a, q_up[x, a], 1
                elif q_up[x, a] == best:
                    ties += 1
                    if np.random.random() * ties < 1.0:
                        a_best = a
            j_best, gap_best = -1, 0.0
            for j in range(n_child[x, a_best]):
                c_id = child[x, a_best, j]
                gap = (upper[c_id] - lower[c_id]) * child_mult[x, a_best, j]
                if gap > gap_best:
                    j_best, gap_best = j, gap
            if j_best < 0:
                break  # the bounds of this subtree have met
            g = group[s, a_best]
            k = child_k[x, a_best, j_best]
            path_node[steps], path_act[steps], path_g[steps], path_k[steps] = node, a_best, g, k
            steps += 1
            cnt[g, k] += 1
            node = child[x, a_best, j_best]
        # the node where the trial stopped: its bounds are those of its best actions
        if block[node] >= 0:
            x = block[node]
            up, lo = -np.inf, -np.inf
            for b in range(A):
                up = max(up, q_up[x, b])
                lo = max(lo, q_lo[x, b])
            upper[node], lower[node] = up, lo
        # back up the bounds along the path and restore the root counts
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
    out = np.empty((2, A))
    for a in range(A):
        out[0, a] = q_lo[0, a] if block[0] >= 0 else v_min[0]
        out[1, a] = q_up[0, a] if block[0] >= 0 else v_max[0]
    return out


@njit(parallel=True, cache=True)
def bfs3_search(roots, counts, alpha, group, succ, valid, rewards, branching, depth, budget, gamma,
                r_min, r_max, seeds):
    """``[B, 2, A]``: lower and upper bounds of the root action values of ``B`` searches."""
    B = roots.shape[0]
    A = group.shape[1]
    out = np.empty((B, 2, A))
    for i in prange(B):
        out[i] = _search_one(roots[i], counts[i], alpha, group, succ, valid, rewards, branching, depth,
                             budget, gamma, r_min, r_max, seeds[i])
    return out
