"""A compiled single-run reference for the batched agents of ``bench_agents.py``, timed on this machine.

    .venv/bin/python benchmarks/psrl_reference.py [--runs 200] [--steps 1000] [--agents psrl5,beb,mbie_eb]
        [--solvers value_iteration,policy_iteration]

The speed bar of the batched PSRL, BEB and MBIE-EB is "at least 10x a numba-compiled single-run agent per
run". This is such an agent, written for the comparison: one run at a time, everything in one compiled
loop, no tensors, no TorchRL. Chain (Strens 2000: 5 states, slip 0.2, known rewards), the full Dirichlet
prior with pseudo-count 0.2 per successor, gamma 0.95 (``bench_agents.py``'s setting):

- PSRL every 5 steps: a model drawn from ``Dir(alpha + n(s, a, .))`` for every pair (Marsaglia-Tsang
  Gamma draws), solved, and acted on greedily until the next draw;
- BEB (beta 20) / MBIE-EB (beta 5): the posterior mean with the bonus ``beta / (1 + n(s, a))`` /
  ``beta / sqrt(max(n(s, a), 1))`` on the reward, solved at every step;
- the solve: value iteration warm-started from the last values, stopped when the largest change is below
  ``1e-3 (1 - gamma) / (2 gamma)`` (the sup rule for an epsilon of 1e-3, the agents' default), or policy
  iteration warm-started from the last values (exact 5x5 evaluations by Gaussian elimination), as the
  batched agents run with ``--solvers policy_iteration``.

Reported: ms per run for ``steps`` steps (the mean over ``runs`` runs, each run timed whole, the first one
compiled outside the timing) and the mean total reward. The totals are not the batched agents': the
draws come from another generator. Run it next to ``bench_agents.py`` in the same minute: this machine's
speed drifts by 2x from one day to the next, so only ratios taken together mean anything.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
from numba import njit

S, A, GAMMA, SLIP, ALPHA = 5, 2, 0.95, 0.2, 0.2


def chain_model():
    """Chain's true transition matrix ``P [S, A, S]`` and rewards ``R [S, A, S]``: action 0 moves forward
    (reward 0, at the end 10 and stay), action 1 returns to state 0 (reward 2); the other action w.p. 0.2."""
    P, R = np.zeros((S, A, S)), np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            for executed, p in ((a, 1 - SLIP), (1 - a, SLIP)):
                if executed == 0:
                    s2, r = (s + 1, 0.0) if s < S - 1 else (s, 10.0)
                else:
                    s2, r = 0, 2.0
                P[s, a, s2] += p
                R[s, a, s2] = r
    return P, R


@njit(cache=True)
def _gamma(shape):
    """One Gamma(shape, 1) draw (Marsaglia & Tsang 2000; shape < 1 by the boost U^(1/shape))."""
    boost = 1.0
    if shape < 1.0:
        boost = np.random.random() ** (1.0 / shape)
        shape += 1.0
    d = shape - 1.0 / 3.0
    c = 1.0 / np.sqrt(9.0 * d)
    while True:
        x = np.random.standard_normal()
        v = (1.0 + c * x) ** 3
        if v <= 0.0:
            continue
        u = np.random.random()
        if np.log(u) < 0.5 * x * x + d - d * v + d * np.log(v):
            return d * v * boost


@njit(cache=True)
def _solve(p, rbar, v, q, method, pi, m, b):
    """Q* of the model ``p [S, A, S]``, expected rewards ``rbar [S, A]``, warm-started from ``v``
    (overwritten): value iteration (``method`` 0) or policy iteration (1)."""
    if method == 0:
        thr = 1e-3 * (1.0 - GAMMA) / (2.0 * GAMMA)
        for _ in range(5000):
            delta = 0.0
            for s in range(S):
                best = -1e300
                for a in range(A):
                    x = rbar[s, a]
                    for s2 in range(S):
                        x += GAMMA * p[s, a, s2] * v[s2]
                    q[s, a] = x
                    if x > best:
                        best = x
                d = abs(best - v[s])
                if d > delta:
                    delta = d
            for s in range(S):
                v[s] = q[s, 0] if q[s, 0] >= q[s, 1] else q[s, 1]
            if delta < thr:
                return
        return
    for s in range(S):  # the greedy policy of the warm values
        for a in range(A):
            x = rbar[s, a]
            for s2 in range(S):
                x += GAMMA * p[s, a, s2] * v[s2]
            q[s, a] = x
        pi[s] = 0 if q[s, 0] >= q[s, 1] else 1
    for _ in range(100):
        for i in range(S):  # (I - gamma P_pi) v = r_pi, Gaussian elimination with partial pivoting
            for j in range(S):
                m[i, j] = (1.0 if i == j else 0.0) - GAMMA * p[i, pi[i], j]
            b[i] = rbar[i, pi[i]]
        for col in range(S):
            piv = col
            for i in range(col + 1, S):
                if abs(m[i, col]) > abs(m[piv, col]):
                    piv = i
            if piv != col:
                for j in range(S):
                    m[col, j], m[piv, j] = m[piv, j], m[col, j]
                b[col], b[piv] = b[piv], b[col]
            for i in range(col + 1, S):
                f = m[i, col] / m[col, col]
                for j in range(col, S):
                    m[i, j] -= f * m[col, j]
                b[i] -= f * b[col]
        for i in range(S - 1, -1, -1):
            x = b[i]
            for j in range(i + 1, S):
                x -= m[i, j] * v[j]
            v[i] = x / m[i, i]
        stable = True
        for s in range(S):
            for a in range(A):
                x = rbar[s, a]
                for s2 in range(S):
                    x += GAMMA * p[s, a, s2] * v[s2]
                q[s, a] = x
            best = 0 if q[s, 0] >= q[s, 1] else 1
            if q[s, best] > q[s, pi[s]] + 1e-12 * (1.0 + abs(q[s, pi[s]])):
                pi[s] = best
                stable = False
        if stable:
            return


@njit(cache=True)
def run_one(P, R, steps, agent, beta, every, method, seed):
    """One run of ``steps`` steps from state 0; ``agent`` 0: PSRL (a draw every ``every`` steps),
    1: BEB, 2: MBIE-EB. Returns the total reward."""
    np.random.seed(seed)
    n = np.zeros((S, A, S))
    p, rbar = np.empty((S, A, S)), np.empty((S, A))
    v, q = np.zeros(S), np.empty((S, A))
    pi, m, b = np.empty(S, dtype=np.int64), np.empty((S, S)), np.empty(S)
    s, total = 0, 0.0
    for t in range(steps):
        if agent == 0:
            if t % every == 0:
                for x in range(S):
                    for a in range(A):
                        tot = 0.0
                        for s2 in range(S):
                            g = _gamma(ALPHA + n[x, a, s2])
                            p[x, a, s2] = g
                            tot += g
                        r = 0.0
                        for s2 in range(S):
                            p[x, a, s2] /= tot
                            r += p[x, a, s2] * R[x, a, s2]
                        rbar[x, a] = r
                _solve(p, rbar, v, q, method, pi, m, b)
        else:
            for x in range(S):
                for a in range(A):
                    tot = 0.0
                    for s2 in range(S):
                        tot += ALPHA + n[x, a, s2]
                    r = 0.0
                    for s2 in range(S):
                        p[x, a, s2] = (ALPHA + n[x, a, s2]) / tot
                        r += p[x, a, s2] * R[x, a, s2]
                    cnt = tot - S * ALPHA
                    rbar[x, a] = r + (beta / (1.0 + cnt) if agent == 1 else beta / np.sqrt(max(cnt, 1.0)))
            _solve(p, rbar, v, q, method, pi, m, b)
        if q[s, 0] > q[s, 1]:
            a = 0
        elif q[s, 1] > q[s, 0]:
            a = 1
        else:
            a = 0 if np.random.random() < 0.5 else 1
        u, acc, s2 = np.random.random(), 0.0, S - 1
        for y in range(S):
            acc += P[s, a, y]
            if u < acc:
                s2 = y
                break
        total += R[s, a, s2]
        n[s, a, s2] += 1.0
        s = s2
    return total


AGENTS = {"psrl5": ("PSRL (resample every 5 steps)", 0, 0.0), "beb": ("BEB (beta 20)", 1, 20.0),
          "mbie_eb": ("MBIE-EB (beta 5)", 2, 5.0)}


def time_agent(key, method, runs, steps):
    """``(ms per run for steps steps, mean total)`` over ``runs`` runs of one agent, seeds 0..runs-1."""
    P, R = chain_model()
    _, agent, beta = AGENTS[key]
    run_one(P, R, 10, agent, beta, 5, method, 0)  # compile (or load) outside the timing
    t0, totals = time.perf_counter(), []
    for i in range(runs):
        totals.append(run_one(P, R, steps, agent, beta, 5, method, i))
    return (time.perf_counter() - t0) / runs * 1e3, float(np.mean(totals))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--agents", default=",".join(AGENTS))
    parser.add_argument("--solvers", default="value_iteration,policy_iteration")
    args = parser.parse_args()
    print("command: python benchmarks/psrl_reference.py " + " ".join(sys.argv[1:]))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, one run at a time, numba, device cpu")
    print(f"{'agent':<32}{'solver':>18}{'runs':>6}{'steps':>6}{'ms per run':>11}{'mean total':>12}")
    for key in args.agents.split(","):
        for solver in args.solvers.split(","):
            method = {"value_iteration": 0, "policy_iteration": 1}[solver]
            ms, mean = time_agent(key, method, args.runs, args.steps)
            print(f"{AGENTS[key][0]:<32}{solver:>18}{args.runs:>6}{args.steps:>6}{ms:>11.3f}{mean:>12.2f}",
                  flush=True)


if __name__ == "__main__":
    main()
