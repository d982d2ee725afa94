"""Value-iteration benchmark: sparse Garnet MDPs and a batch of Chain posterior samples.

    .venv/bin/python benchmarks/bench_value_iteration.py [--toolbox PYTHON] [--repeats 5]

Garnets: 5 successors per state-action, γ = 0.99, ε = 1e-6, span stopping rule (the MDP toolbox's
rule), 500 × 4 and 5000 × 4 state-actions. Chain: 500 MDPs sampled from the full Dirichlet prior,
solved in one batched call. Prints iterations, wall time (best of ``--repeats``, problem
construction included for ours as for the toolbox) and state-action backups per second.
``--toolbox PYTHON`` also times pymdptoolbox's ``ValueIteration`` on the same Garnet (P as scipy
sparse matrices), run by ``PYTHON`` -- any interpreter with ``numpy scipy pymdptoolbox``
installed, e.g. ``python3 -m venv /tmp/tbx && /tmp/tbx/bin/pip install numpy scipy pymdptoolbox``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
from garnet import garnet  # noqa: E402

from brl_envs.domains import chain  # noqa: E402
from brl_torchrl.planning import SparseTabularMDP, value_iteration  # noqa: E402


def machine() -> str:
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
            f"torch {torch.__version__}, {torch.get_num_threads()} threads")


def time_ours(S, A, repeats, device):
    succ, probs, rewards = garnet(S, A)
    best, res = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        mdp = SparseTabularMDP(torch.from_numpy(succ), torch.from_numpy(probs),
                               torch.from_numpy(rewards), discount=0.99).to(device)
        res = value_iteration(mdp, epsilon=1e-6, stop="span")
        float(res.values.sum())  # synchronise
        best = min(best, time.perf_counter() - t0)
    return int(res.iterations), best, res


def time_toolbox(S, A, python):
    out = subprocess.run([python, os.path.join(os.path.dirname(__file__), "toolbox_vi.py"), str(S),
                          str(A)], capture_output=True, text=True, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    return res["iterations"], res["seconds"], res["policy"]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--toolbox", metavar="PYTHON", default=None,
                        help="a Python interpreter with numpy, scipy and pymdptoolbox")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    print("command: python benchmarks/bench_value_iteration.py " + " ".join(sys.argv[1:]))
    print(f"machine: {machine()}, device {args.device}")
    print(f"{'problem':<34}{'iters':>7}{'wall s':>11}{'backups/s':>13}")
    for S in (500, 5000):
        iters, wall, res = time_ours(S, 4, args.repeats, args.device)
        print(f"{f'Garnet {S}x4, ours':<34}{iters:>7}{wall:>11.4f}{S * 4 * iters / wall:>13.3g}")
        if args.toolbox:
            t_iters, t_wall, t_policy = time_toolbox(S, 4, args.toolbox)
            agree = (torch.as_tensor(t_policy) == res.policy.cpu()).float().mean().item()
            print(f"{f'Garnet {S}x4, pymdptoolbox':<34}{t_iters:>7}{t_wall:>11.4f}"
                  f"{S * 4 * t_iters / t_wall:>13.3g}   speed-up x{t_wall / wall:.0f}, "
                  f"same greedy action in {100 * agree:.1f}% of states")
    prior = chain(prior="full")
    task = prior.sample(500, torch.Generator().manual_seed(0))
    best = float("inf")
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        mdp = prior.mdp(task, discount=0.95).to(args.device)
        res = value_iteration(mdp, epsilon=1e-6, stop="span")
        float(res.values.sum())
        best = min(best, time.perf_counter() - t0)
    iters = int(res.iterations.max())
    total = int(res.iterations.sum()) * 5 * 2
    print(f"{'Chain full prior, 500 MDPs batched':<34}{iters:>7}{best:>11.4f}{total / best:>13.3g}")


if __name__ == "__main__":
    main()
