"""BOReL: the speed of each stage of ``brl run borel`` and the dataset's size on disk, on the gridworld
(DQN) or the sparse point robot (SAC).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_borel.py [--env gridworld|point_robot]
                                                                  [--trials-per-task 40] [--updates 500]

* **collect**: frames per second of the per-task agents (the gridworld's 21 goals or ``--tasks`` point robot
  goals, ``trials_per_iteration`` sub-envs each, one trial each per iteration) with and without their
  updates (the recipe's updates per iteration, 256 transitions per task);
* **dataset size** on disk per million transitions (``brl_torchrl.data``: memory map + manifest);
* **state relabelling** (``relabel_states``: the encoder over every trial, a new dataset written):
  transitions per second;
* **offline RL**: DQN / SAC updates per second on hyper-state meta-batches (16 tasks x 256 transitions);
* **VAE offline**: ELBO updates per second (64 whole trials, reward relabelling on; the recipe's ELBO
  subsampling).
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

from brl_recipes.borel import borel
from brl_recipes.borel.agents import HYPER_STATE, TaskBatchSampler
from brl_recipes.borel.tasks import build_offline_agent, build_vae, goal_reward, make_base_env, reward_function
from brl_recipes.cli import load_config
from brl_torchrl.data import RewardRelabel, load_dataset, relabel_states


def du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", choices=("gridworld", "point_robot"), default="gridworld")
    parser.add_argument("--tasks", type=int, default=40, help="point robot: goals collected")
    parser.add_argument("--trials-per-task", type=int, default=40)
    parser.add_argument("--updates", type=int, default=500)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"command: {' '.join(sys.argv)}")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}, threads 1")
    tmp = Path(tempfile.mkdtemp())
    common = [f"env={args.env}", "logger.backend=none", "progress=false", "plot=false", f"output_dir={tmp}"]
    if args.env == "point_robot":
        common.append(f"env.train_tasks={args.tasks}")
    cfg = load_config("borel", common)
    algo = "DQN" if args.env == "gridworld" else "SAC"
    for updates in (0, cfg.collect.updates_per_iteration):
        run_cfg = load_config("borel", ["stage=collect", f"collect.trials_per_task={args.trials_per_task}",
                                        "collect.initial_trials=0", f"collect.updates_per_iteration={updates}",
                                        "collect.write_every=4", f"collect.path={tmp / f'ds{updates}'}", *common])
        t0 = time.perf_counter()
        borel.run(run_cfg)
        wall = time.perf_counter() - t0
        ds = load_dataset(tmp / f"ds{updates}")
        print(f"collect ({updates} {algo} updates per iteration): {ds.num_transitions / wall:,.0f} frames/s "
              f"({ds.num_transitions} transitions in {wall:.1f} s, writing included)")
    ds = load_dataset(tmp / f"ds{cfg.collect.updates_per_iteration}")
    print(f"dataset size: {du(Path(ds.path)) / ds.num_transitions * 1e6 / 2**20:.1f} MiB per million transitions "
          f"({len(ds.manifest['schema'])} entries a transition)")
    vae = build_vae(cfg, cfg.vae)
    t0 = time.perf_counter()
    hyper = relabel_states(ds, vae.encoder.eval(), tmp / "hyper", hyperstate_key=HYPER_STATE,
                           next_hyperstate_observation_key=None if algo == "DQN" else "final_observation")
    wall = time.perf_counter() - t0
    print(f"state relabelling: {hyper.num_transitions / wall:,.0f} transitions/s ({wall:.1f} s, dataset written)")
    entries = hyper.manifest["tasks"]
    keys = [HYPER_STATE, "action", ("next", HYPER_STATE), ("next", "reward"), ("next", "done")]
    data = hyper.data.select(*keys).to_tensordict()
    offsets, counts = (torch.tensor([e[k] for e in entries]) for k in ("offset", "trials"))
    sampler = TaskBatchSampler(data, offsets, counts, min(16, len(offsets)), 256, torch.Generator().manual_seed(0),
                               goal_reward=goal_reward(cfg))
    agent = build_offline_agent(cfg, cfg.train, data[HYPER_STATE].shape[-1])
    for _ in range(20):
        agent.update(sampler.sample())
    t0 = time.perf_counter()
    for _ in range(args.updates):
        agent.update(sampler.sample())
    wall = time.perf_counter() - t0
    rate = args.updates / wall
    print(f"offline {algo}: {rate:,.0f} updates/s ({rate * 16 * 256:,.0f} transitions/s)")
    optim = torch.optim.Adam(vae.parameters(), lr=3e-4)
    env = make_base_env(cfg, 1, cfg.env.episodes, 0)
    relabel = RewardRelabel(ds, reward_function(cfg, env), episodes=cfg.relabel.episodes, seed=0)
    rb = ds.replay_buffer(64, transform=relabel)
    n = max(20, args.updates // 10)
    t0 = time.perf_counter()
    for _ in range(n):
        loss = sum(v for k, v in vae(rb.sample()).items() if k.startswith("loss_"))
        optim.zero_grad()
        loss.backward()
        optim.step()
    wall = time.perf_counter() - t0
    print(f"VAE offline: {n / wall:,.1f} updates/s (64 trials x {ds.trial_length} steps, reward relabelling on)")


if __name__ == "__main__":
    main()
