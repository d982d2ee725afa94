"""Throughput of the batched BAMDP env under a random policy through a TorchRL ``Collector``.

    .venv/bin/python benchmarks/bench_env.py [--num-envs 4096] [--steps 100] [--batches 5]
        [--backends auto,torch]

Each batch is ``num_envs × steps`` frames; the first batch (warm-up) is not timed. Goal: at least
10⁶ frames per second with 4096 sub-envs on a 2-core machine.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain, dearden_maze, varibad_gridworld

CASES = {
    "chain (full prior, tasks resampled per trial, H=100)":
        lambda n, dev, b: TabularBAMDPEnv(chain(prior="full"), n, tasks="prior", horizon=100,
                                          device=dev, seed=0, backend=b),
    "variBAD gridworld (coords, k=4, H=15, task key)":
        lambda n, dev, b: TabularBAMDPEnv(varibad_gridworld(), n, horizon=15, episodes_per_trial=4,
                                          observation_mode="coords", expose_task=True, device=dev,
                                          seed=0, backend=b),
    "Dearden maze (264 states, index, H=1000)":
        lambda n, dev, b: TabularBAMDPEnv(dearden_maze(), n, horizon=1000, device=dev, seed=0, backend=b),
    "Dearden maze (264 states, one-hot, H=1000)":
        lambda n, dev, b: TabularBAMDPEnv(dearden_maze(), n, horizon=1000, observation_mode="one_hot",
                                          device=dev, seed=0, backend=b),
}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--batches", type=int, default=5)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--backends", default="auto",
                        help="the env's step: auto (compiled on the CPU where numba is installed), torch, numba")
    args = parser.parse_args()
    print("command: python benchmarks/bench_env.py " + " ".join(sys.argv[1:]))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, device {args.device}")
    for name, make, backend in [(n, m, b) for n, m in CASES.items() for b in args.backends.split(",")]:
        env = make(args.num_envs, args.device, backend)
        fpb = args.num_envs * args.steps
        col = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=fpb,
                        total_frames=fpb * (args.batches + 1), device=args.device,
                        auto_register_policy_transforms=False)
        frames, t0 = 0, None
        for i, batch in enumerate(col):
            if i == 0:
                t0 = time.perf_counter()
                continue
            frames += batch.numel()
        fps = frames / (time.perf_counter() - t0)
        col.shutdown()
        print(f"{name:<55} {backend:>5} {args.num_envs} envs: {fps / 1e6:6.2f} M frames/s (Collector)")


if __name__ == "__main__":
    main()
