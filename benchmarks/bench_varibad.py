"""Training throughput of the variBAD / RL² recipes: frames per second of the whole loop.

    .venv/bin/python benchmarks/bench_varibad.py [--agents varibad rl2] [--num-envs 16 64 128] [--frames 3e5]

Each case runs ``brl run <recipe>`` on the 5×5 gridworld with the recipe's defaults (PPO 2 epochs × 4
minibatches, 3 VAE updates of 25 trials per iteration, evaluation of 256 trials every 25 iterations)
and reports the frames per second of the whole loop (collection, VAE updates, PPO updates and
evaluation). The reference implementation, run on this machine with its default gridworld
configuration, trains at about 200 frames per second (issue 5); the goal is at least 20× that.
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
from brl_recipes.varibad.varibad import run

REFERENCE_FPS = 200.0


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--agents", nargs="*", default=["varibad", "rl2"])
    parser.add_argument("--num-envs", nargs="+", type=int, default=[16, 64, 128])
    parser.add_argument("--frames", type=float, default=3e5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--breakdown", action="store_true",
                        help="also time collection / PPO / VAE per iteration (variBAD, 32 envs)")
    args = parser.parse_args()
    print("command:", " ".join([os.path.basename(sys.executable), *sys.argv]))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch "
          f"{torch.__version__}, {args.threads} torch thread(s)")
    print(f"{'agent':10s} {'num_envs':>8s} {'frames':>9s} {'seconds':>8s} {'frames/s':>9s} {'x reference':>11s}")
    with tempfile.TemporaryDirectory() as out:
        for agent in args.agents:
            recipe = "rl2" if agent == "rl2" else "varibad"
            for n in args.num_envs:
                cfg = load_config(recipe, [f"agent={agent}", f"env.num_envs={n}",
                                           f"collector.total_frames={args.frames}", f"threads={args.threads}",
                                           "logger.backend=none", "progress=false", "plot=false",
                                           f"output_dir={out}"])
                res = run(cfg)
                print(f"{agent:10s} {n:8d} {res['frames']:9.3g} {res['wall']:8.1f} {res['fps']:9.0f} "
                      f"{res['fps'] / REFERENCE_FPS:11.0f}")
    if args.breakdown:
        breakdown(args.threads)


def breakdown(threads: int, iterations: int = 40) -> None:
    """Milliseconds per iteration of each phase of the variBAD loop (after 5 warm-up iterations), with
    the recipe's own collector and buffers."""
    from brl_recipes.varibad.utils import trials_of
    from brl_recipes.varibad.varibad import build, make_collector, ppo_update, vae_update

    cfg = load_config("varibad", [f"threads={threads}", "logger.backend=none"])
    setup = build(cfg)
    agent, buffer = setup.agent, setup.buffer
    batches = iter(make_collector(setup, iterations + 5))
    spent = {"collection": 0.0, "PPO": 0.0, "VAE": 0.0}
    for it in range(iterations + 5):
        t0 = time.perf_counter()
        batch = next(batches)
        buffer.extend(trials_of(batch))
        t1 = time.perf_counter()
        ppo_update(agent, batch, cfg, it, setup.ppo_buffer)
        t2 = time.perf_counter()
        vae_update(agent, buffer, cfg, it)
        t3 = time.perf_counter()
        if it >= 5:
            for k, dt in zip(spent, (t1 - t0, t2 - t1, t3 - t2), strict=True):
                spent[k] += dt
    total = sum(spent.values())
    print(f"per iteration ({cfg.env.num_envs} envs x {setup.trial_steps} steps, "
          f"{cfg.loss.ppo_epochs}x{cfg.loss.minibatches} PPO steps, {cfg.vae.updates} VAE updates): " + ", ".join(
              f"{k} {1e3 * v / iterations:.0f} ms ({100 * v / total:.0f}%)" for k, v in spent.items()))


if __name__ == "__main__":
    main()
