"""Throughput of the batched planning agents on Chain (full Dirichlet prior).

    .venv/bin/python benchmarks/bench_agents.py [--runs 1000] [--steps 1000]

Every step of ``runs`` independent runs costs one batched solve (BEB, MBIE-EB, exploit) or a
batched posterior sample + solve for the runs due for one (PSRL). Reported: total steps per second
over all runs and wall time per run for 1000 steps (the batch's wall time divided by the runs).
Reference point of the issue: a numba-compiled Python PSRL does 1000 Chain steps in ~0.01 s for
one run.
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
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.policies import BEBPolicy, ExploitPolicy, MBIEEBPolicy, PSRLPolicy, known_rewards

AGENTS = {
    "PSRL (resample every 5 steps)": lambda b, r: PSRLPolicy(b, schedule="steps", every=5, rewards=r, seed=0),
    "PSRL (resample when a count doubles)": lambda b, r: PSRLPolicy(b, schedule="doubling", rewards=r, seed=0),
    "BEB (beta 20)": lambda b, r: BEBPolicy(b, 20.0, rewards=r, seed=0),
    "MBIE-EB (beta 5)": lambda b, r: MBIEEBPolicy(b, 5.0, rewards=r, seed=0),
    "exploit": lambda b, r: ExploitPolicy(b, rewards=r, seed=0),
}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    print("command: python benchmarks/bench_agents.py " + " ".join(sys.argv[1:]))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, device cpu")
    prior = chain(prior="full", alpha=0.2)
    print(f"{'agent':<40}{'runs':>6}{'steps':>7}{'wall s':>9}{'steps/s':>11}{'s per run':>11}{'mean total':>12}")
    for name, make in AGENTS.items():
        belief = DirichletBelief.from_prior(prior)
        env = TransformedEnv(TabularBAMDPEnv(prior, args.runs, seed=0), belief)
        policy = make(belief, known_rewards(prior, belief))
        env = env.append_transform(get_env_transforms_from_module(policy))  # the policy's state
        t0 = time.perf_counter()
        td = env.rollout(args.steps, policy, break_when_any_done=False)
        wall = time.perf_counter() - t0
        total = td["next", "reward"].sum((1, 2)).mean().item()
        steps = args.runs * args.steps
        print(f"{name:<40}{args.runs:>6}{args.steps:>7}{wall:>9.2f}{steps / wall:>11.3g}"
              f"{wall / args.runs:>11.2e}{total:>12.1f}")


if __name__ == "__main__":
    main()
