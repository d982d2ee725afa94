"""PEARL: gradient steps per second (SAC with the context encoder) and collection frames per second.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_pearl.py [--env cheetah_vel] [--updates 50]

* **updates**: ``PEARLLoss`` steps (encoder on ``meta_batch`` x ``context_batch`` transitions, twin critics,
  actor and target update on ``meta_batch`` x ``batch_size``) at the env's recipe settings;
* **collection**: frames per second of ``Collector.trajectories`` (``algo.tasks_per_iteration`` sub-envs,
  ``z`` from the prior, the actor sampling), and of the posterior phase (``z`` from the context buffer).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch

from brl_recipes.cli import load_config
from brl_recipes.pearl import pearl
from brl_torchrl.data import MultiTaskReplayBuffer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="cheetah_vel")
    parser.add_argument("--updates", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"command: {' '.join(sys.argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, {args.threads} thread(s)")
    cfg = load_config("pearl", [f"env={args.env}"])
    a = cfg.algo
    torch.manual_seed(0)
    info = pearl.env_info(cfg)
    train, _ = pearl.task_lists(cfg)
    agent = pearl.make_agent(cfg, info, "cpu")
    collector = pearl.Collector(cfg, agent, train, "cpu")
    G = len(train)
    rl, ctx = MultiTaskReplayBuffer(G, a.buffer_size), MultiTaskReplayBuffer(G, a.buffer_size)
    steps = max(cfg.env.horizon, 400)
    t0 = time.perf_counter()
    n = 0
    for chunk in torch.arange(G).split(collector.n):
        for roll in collector.trajectories(chunk, steps, pearl.prior_z(agent, "cpu")):
            rl.extend(chunk, roll)
            ctx.extend(chunk, roll)
            n += roll.numel()
    wall = time.perf_counter() - t0
    print(f"collection, z from the prior ({collector.n} sub-envs, {info.obs_dim}-D observations): "
          f"{n / wall:,.0f} frames/s ({n} frames)")
    ids = torch.arange(collector.n)
    t0 = time.perf_counter()
    rolls = collector.trajectories(ids, steps, pearl.posterior_z(agent, ctx, a.context_batch))
    wall = time.perf_counter() - t0
    n = sum(r.numel() for r in rolls)
    print(f"collection, z from the posterior of the context buffer: {n / wall:,.0f} frames/s")
    gen = torch.Generator().manual_seed(0)
    pearl.update(agent, pearl.sample_batch(cfg, rl, ctx, G, gen))  # warm-up
    t0 = time.perf_counter()
    for _ in range(args.updates):
        pearl.update(agent, pearl.sample_batch(cfg, rl, ctx, G, gen))
    wall = time.perf_counter() - t0
    print(f"updates ({a.meta_batch} tasks x {a.batch_size} RL + {a.context_batch} context transitions, networks "
          f"{list(cfg.network.layers)}, encoder {list(cfg.network.encoder_layers)}): "
          f"{args.updates / wall:,.1f} updates/s ({1e3 * wall / args.updates:.1f} ms each)")
    collector.close()


if __name__ == "__main__":
    main()
