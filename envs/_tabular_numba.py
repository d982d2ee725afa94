"""The compiled step of :class:`~brl_envs.TabularBAMDPEnv` (numba, CPU).

The torch step is ~40 small tensor operations per step whatever the number of sub-envs; at a
thousand sub-envs their dispatch is the step's cost. This kernel does the same arithmetic in one
loop over the sub-envs, on the same random numbers (drawn by the env from its generator in the
torch step's order, before the call), so both paths give the same trajectories bit for bit.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def tabular_step(state, action, task_index, t, episode, cdf, succ, rew, std, u, noise, noise_kind, start_u,
                 init_cdf, init_state, terminal, horizon, episodes_per_trial, num_actions):
    """One step of every sub-env. ``state, action, task_index, t, episode [N]`` (int64), the task
    tables ``cdf, rew, std [tasks·S·A, K]`` (float32; ``std`` empty without Gaussian noise), ``succ
    [S·A, K]``, the uniforms of the successor draw ``u [N]`` (empty for one successor), the reward
    noise ``noise [N]`` (``noise_kind`` 0 none, 1 Bernoulli uniforms, 2 standard normals), the
    uniforms of the restart state ``start_u [N]`` (empty when ``init_state >= 0`` is the fixed start)
    and ``horizon`` (0: none). Returns ``(s_next, next_state, reward, inner_end, trial_end,
    terminated, truncated, t, episode)``: the arrays the torch step computes (``terminated``: the
    trial ended in a terminal state, ``truncated``: it ended otherwise)."""
    n = state.shape[0]
    K = succ.shape[1]
    S_A = succ.shape[0]
    n_init = init_cdf.shape[0]
    s_next = np.empty(n, np.int64)
    nxt = np.empty(n, np.int64)
    reward = np.empty(n, np.float32)
    inner_end = np.empty(n, np.bool_)
    trial_end = np.empty(n, np.bool_)
    terminated = np.empty(n, np.bool_)
    truncated = np.empty(n, np.bool_)
    t_out = np.empty(n, np.int64)
    ep_out = np.empty(n, np.int64)
    one, zero = np.float32(1.0), np.float32(0.0)
    for i in range(n):
        sa = state[i] * num_actions + action[i]
        row = task_index[i] * S_A + sa
        k = 0
        if K > 1:
            for j in range(K):
                if u[i] > cdf[row, j]:
                    k += 1
            k = min(k, K - 1)
        s2 = succ[sa, k]
        s_next[i] = s2
        r = rew[row, k]
        if noise_kind == 1:
            r = one if noise[i] < r else zero
        elif noise_kind == 2:
            r = r + std[row, k] * noise[i]
        reward[i] = r
        ti = t[i] + 1
        term = terminal[s2]
        end = term or (horizon > 0 and ti >= horizon)
        last = episode[i] == episodes_per_trial - 1
        inner_end[i] = end
        trial_end[i] = end and last
        terminated[i] = end and last and term
        truncated[i] = end and last and not term
        restart = end and not last
        if restart:
            if init_state >= 0:
                nxt[i] = init_state
            else:
                c = 0
                for j in range(n_init):
                    if start_u[i] > init_cdf[j]:
                        c += 1
                nxt[i] = min(c, n_init - 1)
        else:
            nxt[i] = s2
        t_out[i] = 0 if end else ti
        ep_out[i] = episode[i] + (1 if restart else 0)
    return s_next, nxt, reward, inner_end, trial_end, terminated, truncated, t_out, ep_out
