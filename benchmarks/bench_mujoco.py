"""HalfCheetah stepping: our batched ``MujocoMetaEnv`` (one ``mujoco.rollout`` call per step) against
gymnasium's ``SyncVectorEnv`` / ``AsyncVectorEnv`` and TorchRL's ``ParallelEnv(GymEnv)``, same number of
sub-envs, random actions, in one run.

    .venv/bin/python benchmarks/bench_mujoco.py [--num-envs 16 64] [--steps 400] [--repeats 5]

Frames per second = sub-envs × steps / wall time (a warm-up of 20 steps is not timed). The physical limit
is MuJoCo's own ``mj_step`` time × frame skip (5) per frame on this machine's cores, measured here too.
Goal (the continuous-control issue): at least 2× the best of the others on a 2-core machine. The best
other has always been ``SyncVectorEnv``; with ``--repeats R`` ours and it are then timed in turn R more
times (both built once), so that a drift of a shared machine's speed hits both alike, and the median of
the R ratios is reported beside the single-pass table.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch


def _fps(n, steps, step, warmup=20):
    for _ in range(warmup):
        step()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return n * steps / (time.perf_counter() - t0)


def _torchrl_stepper(env):
    td = env.reset()
    action = env.action_spec.rand()

    def step():
        nonlocal td
        td["action"] = action
        td = env.step_mdp(env.step(td))

    return step


def _torchrl_fps(env, n, steps):
    try:
        return _fps(n, steps, _torchrl_stepper(env))
    finally:
        env.close()


def _ours_env(n):
    from brl_envs import MujocoMetaEnv

    return MujocoMetaEnv("cheetah_vel", n, seed=0)


def ours(n, steps):
    return _torchrl_fps(_ours_env(n), n, steps)


def _gym_env(n, kind):
    import gymnasium as gym

    cls = gym.vector.SyncVectorEnv if kind == "sync" else gym.vector.AsyncVectorEnv
    env = cls([lambda: gym.make("HalfCheetah-v5") for _ in range(n)])
    env.reset(seed=0)
    return env


def gym_vector(n, steps, kind):
    env = _gym_env(n, kind)
    action = env.action_space.sample()
    try:
        return _fps(n, steps, lambda: env.step(action))
    finally:
        env.close()


def paired(n, steps, repeats):
    """Ours and ``SyncVectorEnv`` timed in turn ``repeats`` times (each built once, warmed up once):
    ``[(ours, sync), ...]`` frames per second."""
    env, sync = _ours_env(n), _gym_env(n, "sync")
    action = sync.action_space.sample()
    steppers = (_torchrl_stepper(env), lambda: sync.step(action))
    try:
        for step in steppers:
            _fps(n, 1, step)
        return [tuple(_fps(n, steps, step, warmup=0) for step in steppers) for _ in range(repeats)]
    finally:
        env.close()
        sync.close()


def torchrl_parallel(n, steps):
    from torchrl.envs import ParallelEnv

    workers = min(n, os.cpu_count() or 1)
    return _torchrl_fps(ParallelEnv(workers, lambda: _serial(n // workers)), n, steps)


def _serial(k):
    from torchrl.envs import GymEnv, SerialEnv

    return SerialEnv(k, lambda: GymEnv("HalfCheetah-v5"))


def mj_step_limit(steps=4000):
    """Frames per second one core gets from bare ``mj_step`` × frame skip 5, times the cores."""
    import gymnasium as gym
    import mujoco

    env = gym.make("HalfCheetah-v5").unwrapped
    env.reset(seed=0)
    m, d = env.model, env.data
    d.ctrl[:] = np.random.default_rng(0).uniform(-1, 1, m.nu)
    t0 = time.perf_counter()
    mujoco.mj_step(m, d, nstep=5 * steps)
    per_core = steps / (time.perf_counter() - t0)
    return per_core, per_core * (os.cpu_count() or 1)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=5, help="ours / SyncVectorEnv timed in turn this often")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"command: {' '.join([os.path.basename(sys.executable)] + sys.argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}")
    core, total = mj_step_limit()
    print(f"physical limit: mj_step x 5 = {core:,.0f} frames/s per core, {total:,.0f} on all cores")
    for n in args.num_envs:
        rows = {"ours (MujocoMetaEnv, mujoco.rollout)": ours(n, args.steps),
                "gymnasium SyncVectorEnv": gym_vector(n, args.steps, "sync"),
                "gymnasium AsyncVectorEnv": gym_vector(n, args.steps, "async"),
                "TorchRL ParallelEnv(SerialEnv(GymEnv))": torchrl_parallel(n, args.steps)}
        best_other = max(v for k, v in rows.items() if not k.startswith("ours"))
        print(f"\n{n} sub-envs, {args.steps} steps:")
        for name, fps in rows.items():
            print(f"  {name:42s} {fps:10,.0f} frames/s")
        ratio = rows["ours (MujocoMetaEnv, mujoco.rollout)"] / best_other
        print(f"  ours / best other: {ratio:.2f}x (goal >= 2x: {'met' if ratio >= 2 else 'NOT met'})")
        if args.repeats > 0:
            pairs = paired(n, args.steps, args.repeats)
            ratios = [a / b for a, b in pairs]
            median = statistics.median(ratios)
            print(f"  ours / SyncVectorEnv timed in turn {args.repeats} times: "
                  f"{', '.join(f'{r:.2f}' for r in ratios)}; median {median:.2f}x "
                  f"(goal >= 2x: {'met' if median >= 2 else 'NOT met'})")


if __name__ == "__main__":
    main()
