"""One agent of the guez2012 preset on Grid5 / Grid10, under the preset's full Dirichlet(1/|S|)
belief or the sparse Dirichlet-multinomial (``--belief sparse``), with its 1000-step total.

    .venv/bin/python benchmarks/guez_grids.py --domain grid5 --belief sparse --agent bamcp \\
        --simulations 1000 --runs 5 [--seed 0] [--alpha 0.2] [--beta 2]
    .venv/bin/python benchmarks/guez_grids.py --domain grid5 --belief full --alpha 0.2 --agent beb \\
        --param beta=0.5 --param count_prior=true --runs 20   # BEB as the authors' code runs it

Published (Guez et al. 2012, approximate): BAMCP ~72.9 (Grid5) / 32.7 (Grid10), BEB ~67.5 / 10,
BFS3 ~66 / 10.4; the optimum is 92.10 / 43.21.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys

import torch
import yaml

from brl_recipes.classical.classical import run_agent
from brl_recipes.classical.utils import check_experiment
from brl_torchrl.results import mean_ci95


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--domain", choices=("grid5", "grid10"), default="grid5")
    parser.add_argument("--belief", choices=("full", "sparse"), default="sparse")
    parser.add_argument("--agent", default="bamcp")
    parser.add_argument("--simulations", type=int, default=1000, help="BAMCP's simulations per step")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--alpha", type=float, default=None, help="belief_alpha (default: 1/|S| full, 0.2 sparse)")
    parser.add_argument("--beta", type=float, default=None, help="sparse_beta (default 2)")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="an agent parameter (YAML value), e.g. beta=0.5 or count_prior=true; repeatable")
    args = parser.parse_args()
    print("command: python benchmarks/guez_grids.py " + " ".join(sys.argv[1:]))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads")
    size = 25 if args.domain == "grid5" else 100
    alpha = args.alpha if args.alpha is not None else (1.0 / size if args.belief == "full" else 0.2)
    spec = {"name": args.agent}
    if args.agent == "bamcp":
        spec.update(num_simulations=args.simulations, exploration=3.0)
    elif args.agent == "psrl":
        spec.update(schedule="steps", every=10)
    for item in args.param:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--param {item!r}: write KEY=VALUE")
        spec[key] = yaml.safe_load(value)
    exp = {"name": args.domain, "domain": args.domain, "belief": args.belief, "belief_alpha": alpha,
           "steps": 1000, "runs": max(args.runs, 2), "discount": 0.95, "agents": [spec]}
    if args.beta is not None:
        exp["sparse_beta"] = args.beta
    exp = check_experiment(exp)
    label, score, _, best, secs = run_agent(exp, spec, args.runs, args.seed, "cpu")
    mean, ci = mean_ci95(score)
    print(f"totals per run: {score.tolist()}")
    print(f"{args.domain} {args.belief} (alpha {alpha:g}) {label}: {mean:.1f} ± {ci:.1f} (95%, {args.runs} runs), "
          f"optimum {float(best.mean()):.2f}, {secs:.0f} s ({secs / args.runs:.0f} s per run)")


if __name__ == "__main__":
    main()
