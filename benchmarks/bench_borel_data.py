"""BOReL's data layer: dataset size on disk and the speed of writing, loading and state relabelling.

    .venv/bin/python benchmarks/bench_borel_data.py [--trials 3000] [--threads 1]

* **Size on disk per million transitions** of a dataset (``brl_torchrl.data``: memory-mapped TensorDict
  plus manifest) of (a) the BOReL sparse point robot (60-step episodes, 2 per trial; the keys
  ``PointRobotEnv`` writes, random actions from uniform starts) and (b) a cheetah-like domain (20-D
  observations, 6-D actions, 200-step episodes, 2 per trial; the keys ``MujocoMetaEnv`` writes for
  HalfCheetahVel, filled with random numbers: size does not depend on the values).
* **Write** (chunks, checksums, consolidation, manifest) and **verified load** (sha256 of every file)
  throughput, in transitions per second.
* **State relabelling** (``relabel_states``: the encoder over every whole trial, then a new dataset
  written atomically) on the point robot dataset, with variBAD's cheetah encoder sizes (embeddings
  action 16 / state 32 / reward 16, GRU 128, latent 5), in transitions per second; the encoder alone
  (``StateRelabel`` on in-memory trials) for comparison.
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from brl_envs import PointRobotEnv
from brl_torchrl.data import DatasetWriter, StateRelabel, env_metadata, load_dataset, relabel_states
from brl_torchrl.modules import TrajectoryEncoder


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def point_robot_trials(n: int, seed: int) -> TensorDict:
    env = PointRobotEnv(num_envs=n, variant="borel", start="uniform", seed=seed)
    gen = torch.Generator().manual_seed(seed)
    return env.rollout(120, lambda td: td.set("action", 2 * torch.rand(n, 2, generator=gen) - 1),
                       break_when_any_done=False)


def cheetah_like_trials(n: int, seed: int, H: int = 200, k: int = 2) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    T = H * k
    flag = torch.zeros(n, T, 1, dtype=torch.bool)
    done = flag.clone()
    done[:, -1] = True
    inner = flag.clone()
    inner[:, H - 1::H] = True
    episode = (torch.arange(T) >= H).long().expand(n, T)
    obs = torch.randn(n, T, 20, generator=g)
    nxt = {"observation": torch.randn(n, T, 20, generator=g),
           "final_observation": torch.randn(n, T, 20, generator=g),
           "reward": torch.randn(n, T, 1, generator=g), "inner_done": inner, "episode": episode,
           "done": done, "terminated": flag.clone(), "truncated": done.clone()}
    return TensorDict({"observation": obs, "final_observation": obs.clone(), "inner_done": flag.clone(),
                       "episode": episode.clone(), "done": flag.clone(), "terminated": flag.clone(),
                       "truncated": flag.clone(), "action": torch.rand(n, T, 6, generator=g) * 2 - 1,
                       "next": nxt}, batch_size=[n, T])


def write(path: Path, make, n_tasks: int, trials_per_task: int, env_meta: dict) -> tuple[float, int]:
    w = DatasetWriter(path, env_meta, {"name": "random"})
    seconds = 0.0
    for k in range(n_tasks):
        td = make(trials_per_task, k)
        t0 = time.perf_counter()
        w.add_trials(k, [float(k)], td)
        seconds += time.perf_counter() - t0
    t0 = time.perf_counter()
    ds = w.finalize()
    seconds += time.perf_counter() - t0
    return seconds, ds.num_transitions


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=3000, help="point robot trials (120 transitions each)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print("command:", " ".join([os.path.basename(sys.executable), *sys.argv]))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch "
          f"{torch.__version__}, {args.threads} torch thread(s)")
    with tempfile.TemporaryDirectory() as root:
        root = Path(root)
        n_tasks = 10
        per = max(1, args.trials // n_tasks)
        rows = []
        cases = (("point robot (2-D)", root / "point", point_robot_trials,
                  env_metadata(PointRobotEnv(variant="borel", start="uniform"))),
                 ("cheetah-like (20-D)", root / "cheetah", cheetah_like_trials,
                  {"id": "cheetah-like", "horizon": 200, "episodes_per_trial": 2}))
        for name, path, make, meta in cases:
            n = per if make is point_robot_trials else max(1, per * 120 // 400)
            secs, transitions = write(path, make, n_tasks, n, meta)
            size = du(path)
            t0 = time.perf_counter()
            load_dataset(path, verify=True)
            load_s = time.perf_counter() - t0
            rows.append((name, transitions, size, secs, load_s))
        print(f"{'dataset':20s} {'transitions':>11s} {'MB on disk':>10s} {'MB per 1M transitions':>21s} "
              f"{'write trans/s':>13s} {'verified load trans/s':>21s}")
        for name, transitions, size, secs, load_s in rows:
            print(f"{name:20s} {transitions:11d} {size / 1e6:10.2f} {size / transitions:21.1f} "
                  f"{transitions / secs:13.3g} {transitions / load_s:21.3g}")
        ds = load_dataset(root / "point")
        enc = TrajectoryEncoder(obs_dim=2, action_dim=2, latent_dim=5, hidden_size=128, action_embedding=16,
                                state_embedding=32, reward_embedding=16, discrete_actions=False)
        t0 = time.perf_counter()
        out = relabel_states(ds, enc, root / "point-bamdp")
        secs = time.perf_counter() - t0
        size = du(root / "point-bamdp")
        batch = ds.data[: min(256, ds.num_trials)].clone()
        relabel = StateRelabel(enc)
        t0 = time.perf_counter()
        reps = 3
        for _ in range(reps):
            relabel(batch.clone())
        enc_s = (time.perf_counter() - t0) / reps
        print(f"state relabelling (GRU 128, latent 5) of {out.num_transitions} point-robot transitions: "
              f"{out.num_transitions / secs:.3g} transitions/s end to end (read, encode, write, checksums); "
              f"encoder alone {batch.numel() / enc_s:.3g} transitions/s; the relabelled dataset: "
              f"{size / out.num_transitions:.1f} MB per million transitions")


if __name__ == "__main__":
    main()
