"""BAMCP simulations per second on Double-loop (Dirichlet(1/9) over all 9 next states).

    .venv/bin/python benchmarks/bench_bamcp.py [--simulations 1000] [--steps 2]

Times ``--steps`` real steps with ``--simulations`` simulations each, for one run and for a batch
of 500 independent runs (the BBRL protocol's size), with sequential simulations and with 10 or 40
simulations per run advancing together. Reference of the issue: the authors' C++ BAMCP does about
39 000 simulations per second on one core of this machine on this problem.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import double_loop
from brl_torchrl.beliefs import DirichletBelief, TransitionTying
from brl_torchrl.policies import BAMCPPolicy, known_rewards


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--simulations", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print("command: python benchmarks/bench_bamcp.py " + " ".join(sys.argv[1:]))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, device cpu")
    prior = double_loop()
    print(f"{'backend':>8}{'runs':>5}{'parallel':>10}{'sampling':>10}{'sims/step':>11}{'wall s':>9}"
          f"{'sims/s':>10}")
    cases = [("numba", 1, 1, True), ("numba", 500, 1, True), ("torch", 1, 1, True), ("torch", 500, 1, False),
             ("torch", 500, 40, False)]
    for backend, runs, parallel, lazy in cases:
        belief = DirichletBelief(tying=TransitionTying.full(9, 2), prior_counts=1 / 9)
        env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=0), belief)
        policy = BAMCPPolicy(belief, rewards=known_rewards(prior, belief), num_simulations=args.simulations,
                             parallel_simulations=parallel, lazy_sampling=lazy, backend=backend, seed=0)
        env = env.append_transform(get_env_transforms_from_module(policy))  # the policy's state
        if backend == "numba":  # compile outside the timing
            policy(env.reset())
        steps = args.steps if runs > 1 else 1
        policy.simulations_run = 0
        td = env.reset()
        t0 = time.perf_counter()
        for _ in range(steps):
            td = env.step_mdp(env.step(policy(td)))
        wall = time.perf_counter() - t0
        sampling = "lazy" if lazy else "full"
        print(f"{backend:>8}{runs:>5}{parallel:>10}{sampling:>10}{args.simulations:>11}{wall:>9.2f}"
              f"{policy.simulations_run / wall:>10.0f}")


if __name__ == "__main__":
    main()
