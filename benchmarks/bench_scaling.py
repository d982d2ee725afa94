"""Collection scaling on cheetah-vel: frames per second of ``make_meta_collector`` with 1 and 2 workers.

    .venv/bin/python benchmarks/bench_scaling.py [--num-envs 16] [--batches 3] [--backends local mp1 mp2 dist2]

16 ``MujocoMetaEnv("cheetah_vel")`` sub-envs in total (all in one env for 1 process or 1 worker, 8 per
worker for 2 workers), a small MLP actor (64×64, tanh) on the observation and variBAD's belief computed
policy-side (``policy_side_belief``: a GRU encoder of 64 units, latent 5). Each batch is one whole trial
of every sub-env (2 episodes of 200 steps: ``reset_at_each_iter``), 6 400 frames with 16 sub-envs.
Frames per second = frames of the timed batches / their wall time, after one batch of warm-up (the
workers' start-up is not timed; it is printed). Cases:

* ``local``: ``Collector`` in this process;
* ``mp1`` / ``mp2``: ``MultiSyncCollector`` with 1 / 2 worker processes;
* ``dist2``: ``DistributedCollector`` (torch.distributed, gloo, ``mp`` launcher on 127.0.0.1), 2 workers.

MuJoCo's rollout threads per env: cores / workers (1 process: all cores). Last, the machine's own
scaling: plain ``env.rollout`` of 8 sub-envs in 1 process, then in 2 processes at once (no collector).
The load average is printed before and after: figures taken while other jobs use the cores do not show
the scaling of the collectors.
"""
from __future__ import annotations

import argparse
import functools
import os
import platform
import sys
import time

import torch

CASES = {"local": ("local", 1), "mp1": ("multiprocess", 1), "mp2": ("multiprocess", 2),
         "dist2": ("distributed", 2)}


def _policy_and_envs(num_envs: int, workers: int, cores: int):
    from tensordict.nn import TensorDictModule
    from torch import nn
    from torchrl.modules import MLP

    from brl_envs import MujocoMetaEnv
    from brl_torchrl.modules import TrajectoryEncoder
    from brl_torchrl.scaling import policy_side_belief

    torch.manual_seed(0)
    encoder = TrajectoryEncoder(obs_dim=20, action_dim=6, latent_dim=5, hidden_size=64, discrete_actions=False)
    # torchrl's MLP concatenates its inputs; tanh everywhere keeps the actions in [-1, 1]
    actor = TensorDictModule(MLP(in_features=25, out_features=6, num_cells=[64, 64], activation_class=nn.Tanh,
                                 activate_last_layer=True),
                             in_keys=["observation", "belief_mean"], out_keys=["action"])
    per_worker = num_envs // workers
    threads = max(1, cores // workers)
    fns = []
    for w in range(workers):
        make = functools.partial(MujocoMetaEnv, "cheetah_vel", num_envs=per_worker, num_threads=threads, seed=w)
        fns.append(policy_side_belief(make, encoder, actor)[0])
    _, policy = policy_side_belief(fns[0], encoder, actor)
    return fns, policy


def _rollout_fps(num_envs: int, threads: int, steps: int = 400) -> float:
    """Frames per second of ``env.rollout`` with the policy in a fresh process (no collector)."""
    torch.set_num_threads(1)
    fns, policy = _policy_and_envs(num_envs, 1, threads)
    env = fns[0]()
    env.rollout(20, policy)
    t0 = time.perf_counter()
    env.rollout(steps, policy, break_when_any_done=False)
    return num_envs * steps / (time.perf_counter() - t0)


def _ceiling(num_envs: int, cores: int) -> tuple[float, float]:
    """The machine's own scaling: ``(fps of 1 process with num_envs/2 sub-envs, summed fps of 2 such
    processes at once)``, plain rollouts in spawned processes on one MuJoCo thread each."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    half = num_envs // 2
    with ctx.Pool(1) as pool:
        one = pool.apply(_rollout_fps, (half, 1))
    with ctx.Pool(2) as pool:
        two = sum(pool.starmap(_rollout_fps, [(half, 1), (half, 1)]))
    return one, two


def _run_case(name: str, num_envs: int, batches: int, cores: int, tcp_port: int) -> dict:
    from brl_torchrl.scaling import make_meta_collector

    backend, workers = CASES[name]
    fns, policy = _policy_and_envs(num_envs, workers, cores)
    trial = 400  # cheetah-vel: 2 episodes of 200 steps
    fpb = num_envs * trial
    t0 = time.perf_counter()
    extra = {"tcp_port": tcp_port} if backend == "distributed" else {}
    collector = make_meta_collector(fns if workers > 1 else fns[0], policy, frames_per_batch=fpb,
                                    total_frames=fpb * (batches + 1), workers=workers, backend=backend, **extra)
    try:
        it = iter(collector)
        next(it)  # warm-up batch
        startup = time.perf_counter() - t0
        t1 = time.perf_counter()
        frames = 0
        for batch in it:
            frames += batch.numel()
        wall = time.perf_counter() - t1
    finally:
        collector.shutdown()
    return {"case": name, "backend": backend, "workers": workers, "sub_envs_per_worker": num_envs // workers,
            "fps": frames / wall, "startup_s": startup, "frames": frames}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--batches", type=int, default=3, help="timed batches (one trial each) per case")
    parser.add_argument("--backends", nargs="*", default=list(CASES), choices=list(CASES))
    parser.add_argument("--tcp-port", type=int, default=10513)
    parser.add_argument("--no-ceiling", action="store_true", help="skip the plain-rollout scaling check")
    args = parser.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    torch.set_num_threads(1)

    import mujoco
    import torchrl

    cores = os.cpu_count() or 1
    print("command: " + " ".join([os.path.relpath(sys.executable), *sys.argv]))
    print(f"machine: {platform.machine()}, {cores} cores, python {platform.python_version()}, torch "
          f"{torch.__version__}, torchrl {torchrl.__version__}, mujoco {mujoco.__version__}")
    print("load average (1, 5, 15 min) at the start: " + ", ".join(f"{x:.2f}" for x in os.getloadavg())
          + " (other processes share the cores when it exceeds 0)")
    print(f"cheetah-vel, {args.num_envs} sub-envs in total, {args.batches} timed batches of "
          f"{args.num_envs * 400} frames (one trial per sub-env) per case")
    print(f"{'case':<6} {'backend':<13} {'workers':>7} {'envs/worker':>11} {'frames/s':>9} {'start-up s':>10}")
    results = []
    for name in args.backends:
        r = _run_case(name, args.num_envs, args.batches, cores, args.tcp_port)
        results.append(r)
        print(f"{r['case']:<6} {r['backend']:<13} {r['workers']:>7} {r['sub_envs_per_worker']:>11} "
              f"{r['fps']:>9.0f} {r['startup_s']:>10.1f}", flush=True)
    base = next((r["fps"] for r in results if r["case"] == "mp1"), None)
    if base:
        for r in results:
            if r["case"] in ("mp2", "dist2"):
                print(f"speed-up of {r['case']} over mp1: {r['fps'] / base:.2f}x")
    print("load average at the end of the collector cases: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    if not args.no_ceiling:
        one, two = _ceiling(args.num_envs, cores)
        print(f"machine ceiling (plain rollouts, {args.num_envs // 2} sub-envs per process, no collector): "
              f"1 process {one:.0f} frames/s, 2 processes at once {two:.0f} frames/s in all ({two / one:.2f}x)")


if __name__ == "__main__":
    main()
