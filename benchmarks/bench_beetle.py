"""BEETLE's offline solve at the poupart2006 preset's settings: Chain with the tied and semi priors.

    .venv/bin/python benchmarks/bench_beetle.py [--points-per-batch 64 1] [--threads 1]

Tied: 11 monomials (degree 10), 200 belief vectors × 5 states, 60 sweeps; semi: 49 monomials
(degree 6), 100 × 5, 40 sweeps; 256 parameter draws per backup, seed 0 (the recipe's). Prints the
solve's wall time, point-based backups per second and the prior's value V(s=0, n=0) for each
``--points-per-batch`` (how many backups run as one batch of tensor operations; the values must
not depend on it).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
from bench_value_iteration import machine  # noqa: E402

from brl_envs.domains import chain  # noqa: E402
from brl_torchrl.planning import BeetleSolver  # noqa: E402
from brl_torchrl.posteriors import DirichletPosterior  # noqa: E402

SETTINGS = {
    "tied": {},  # the solver's defaults, as the preset's chain-tied row
    "semi": {"max_degree": 6, "num_points": 100, "num_iterations": 40},
}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--points-per-batch", type=int, nargs="+", default=[64, 1])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"command: {' '.join([os.path.basename(sys.executable), *sys.argv])}")
    print(f"machine: {machine()}")
    print(f"{'prior':<6}{'points/batch':>14}{'monomials':>11}{'backups':>9}{'solve (s)':>11}"
          f"{'backups/s':>11}{'V(0, 0)':>14}")
    for name, kwargs in SETTINGS.items():
        prior = chain(prior=name, alpha=1.0)
        posterior = DirichletPosterior.from_prior(prior)
        rewards = posterior.known_rewards(prior)
        for per_batch in args.points_per_batch:
            solver = BeetleSolver(posterior, rewards, discount=0.95, points_per_batch=per_batch, seed=0,
                                  **kwargs)
            t0 = time.perf_counter()
            solver.solve()
            secs = time.perf_counter() - t0
            backups = solver.num_points * posterior.num_states * solver.num_iterations
            value, _ = solver.value(0, torch.zeros(posterior.num_groups, posterior.num_outcomes))
            print(f"{name:<6}{per_batch:>14}{solver.basis.shape[0]:>11}{backups:>9}{secs:>11.2f}"
                  f"{backups / secs:>11.0f}{value:>14.6f}")


if __name__ == "__main__":
    main()
