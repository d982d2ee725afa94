"""Where a cheetah-vel step's time goes on this machine: the belief's calls inside a real collection, and
MuJoCo's rollout on one and two threads.

    .venv/bin/python benchmarks/bench_step_breakdown.py [--batches 3] [--calls 300]

1. **The belief inside a collection**: a TorchRL ``Collector`` of the recipe's variBAD policy on 16 sub-envs of
   ``MujocoMetaEnv("cheetah_vel")`` with its ``VAEBelief``; every call of ``VAEBelief._step`` and of the
   encoder's ``step`` / ``embed`` / ``posterior`` is timed, and the per-batch medians are printed. Then the same
   calls back to back on the same sizes: inside the collection each call runs after the physics and the policy,
   and costs two to three times more on this CPU.
2. **The rollout's threads**: ``mujoco.rollout`` of 5 substeps from one state, 16 sub-envs on one thread and on
   two, 8 sub-envs on one thread (what each of two perfectly scaling threads would do), and a near-empty
   rollout on one and two threads (the pool's hand-off).
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from collections import defaultdict

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))


def _median_us(fn, calls: int) -> float:
    for _ in range(20):
        fn()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def belief_in_collection(batches: int, calls: int) -> None:
    from bench_continuous import _collector

    from brl_recipes.cli import load_config
    from brl_torchrl.beliefs.vae import VAEBelief
    from brl_torchrl.modules.varibad import TrajectoryEncoder

    acc = defaultdict(list)
    patched = []

    def timed(owner, name, label):
        fn = getattr(owner, name)
        patched.append((owner, name, fn))

        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            acc[label].append(time.perf_counter() - t0)
            return out

        setattr(owner, name, wrapper)

    for owner, name in ((VAEBelief, "_step"), (TrajectoryEncoder, "step"), (TrajectoryEncoder, "embed"),
                        (TrajectoryEncoder, "posterior")):
        timed(owner, name, f"{owner.__name__}.{name}")
    try:
        cfg = load_config("varibad", ["env=cheetah_vel", "env.num_envs=16"])
        collector, it, _ = _collector(cfg, True)
        print("inside a collection (16 sub-envs, 400 steps per batch), medians per call in us:")
        for b in range(batches):
            acc.clear()
            next(it)
            print(f"  batch {b}: " + ", ".join(f"{k} {statistics.median(v) * 1e6:.0f}" for k, v in acc.items()))
        collector.shutdown()
    finally:
        for owner, name, fn in patched:
            setattr(owner, name, fn)
    enc = TrajectoryEncoder(obs_dim=20, action_dim=6, latent_dim=cfg.vae.latent_dim, hidden_size=128,
                            action_embedding=16, reward_embedding=16, state_embedding=32, discrete_actions=False)
    h, a, r, s = torch.randn(16, 128), torch.randn(16, 6), torch.randn(16, 1), torch.randn(16, 20)
    with torch.no_grad():
        alone = {"step (embed + cell)": lambda: enc.step(h, a, r, s), "embed": lambda: enc.embed(a, r, s),
                 "posterior": lambda: enc.posterior(h)}
        print("  the same encoder calls back to back: " + ", ".join(
            f"{k} {_median_us(f, calls):.0f}" for k, f in alone.items()))


def rollout_threads(calls: int) -> None:
    import mujoco
    from mujoco import rollout

    from brl_envs import MujocoMetaEnv

    env = MujocoMetaEnv("cheetah_vel", 16, seed=0)
    env.reset()
    model = env._base_model
    n = 16
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    size = mujoco.mj_stateSize(model, spec)
    data = mujoco.MjData(model)
    state = np.empty(size)
    mujoco.mj_getState(model, data, state, spec)
    state0 = np.repeat(state[None], n, 0)
    control = np.random.default_rng(0).uniform(-1, 1, (n, 5, model.nu))
    ctrl_spec = mujoco.mjtState.mjSTATE_CTRL.value
    models = [model] * n

    def runner(threads):
        return rollout.Rollout(nthread=threads), [mujoco.MjData(model) for _ in range(max(threads, 1))]

    one, two = runner(0), runner(2)

    def call(run, k, nstep, chunk):
        pool, datas = run
        out = np.empty((k, nstep, size))
        sens = np.empty((k, nstep, model.nsensordata))
        ctrl = np.ascontiguousarray(control[:k, :nstep])
        return lambda: pool.rollout(models[:k], datas, state0[:k], ctrl, control_spec=ctrl_spec,
                                    skip_checks=True, nstep=nstep, state=out, sensordata=sens, chunk_size=chunk)

    cases = {"16 sub-envs, 1 thread": call(one, 16, 5, 16), "16 sub-envs, 2 threads": call(two, 16, 5, 8),
             "8 sub-envs, 1 thread": call(one, 8, 5, 8), "2 sub-envs x 1 substep, 1 thread": call(one, 2, 1, 2),
             "2 sub-envs x 1 substep, 2 threads": call(two, 2, 1, 1)}
    print("mujoco.rollout of 5 substeps from one state, medians per call in us:")
    for name, fn in cases.items():
        print(f"  {name:36s} {_median_us(fn, calls):8.0f}")
    env.close()
    for pool, _ in (one, two):
        pool.close()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=int, default=3)
    p.add_argument("--calls", type=int, default=300)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"command: {' '.join([os.path.basename(sys.executable), *sys.argv])}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, torch threads 1")
    belief_in_collection(args.batches, args.calls)
    rollout_threads(args.calls)


if __name__ == "__main__":
    main()
