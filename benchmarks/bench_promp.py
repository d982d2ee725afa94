"""ProMP / E-MAML: meta-iterations per second of ``brl run promp``, split into collection (episode 1, the
per-task adaptation, episode 2) and the meta-update (``outer.steps`` second-order meta-gradient steps).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_promp.py [--iterations 20] [--env point_robot]
                                                                [--agent promp] [key=value ...]

Extra ``key=value`` arguments are recipe overrides (e.g. ``meta.rollouts_per_task=20``).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time

import torch

from brl_recipes.cli import load_config
from brl_recipes.promp import promp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--env", default="point_robot")
    parser.add_argument("--agent", default="promp")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"command: {' '.join(sys.argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, threads 1")
    cfg = load_config("promp", [f"env={args.env}", f"agent={args.agent}", "logger.backend=none", "progress=false",
                                "plot=false", f"output_dir={tempfile.mkdtemp()}", *args.overrides])
    promp.check_config(cfg)
    setup = promp.build(cfg)
    promp.meta_update(setup, promp.meta_batch(setup)[0], 0)  # warm-up
    collect = update = 0.0
    for it in range(args.iterations):
        t0 = time.perf_counter()
        batch, _ = promp.meta_batch(setup)
        t1 = time.perf_counter()
        promp.meta_update(setup, batch, it)
        t2 = time.perf_counter()
        collect, update = collect + t1 - t0, update + t2 - t1
    m = cfg.meta
    n = args.iterations
    print(f"{args.agent} on {args.env}: {m.tasks_per_batch} tasks x {m.rollouts_per_task} trials x 2 episodes of "
          f"{cfg.env.horizon} steps ({setup.frames_per_batch} frames) per meta-iteration, {cfg.outer.steps} outer "
          f"steps, {cfg.inner.steps} inner step(s)")
    total = collect + update
    print(f"  meta-iterations/s: {n / total:.2f}   frames/s: {n * setup.frames_per_batch / total:,.0f}")
    print(f"  collection + adaptation: {1e3 * collect / n:.0f} ms/iteration   meta-update: {1e3 * update / n:.0f} "
          f"ms/iteration ({1e3 * update / n / cfg.outer.steps:.0f} ms per meta-gradient step)")


if __name__ == "__main__":
    main()
