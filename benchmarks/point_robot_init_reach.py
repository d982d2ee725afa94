"""How far the untrained variBAD policy takes the sparse point robot: PyTorch's layer initialisation
against the reference's normc one (the point robot's default since 2026-12-23).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/point_robot_init_reach.py [--seeds 5] [--episodes 64]

For each initialisation and seed: the default point-robot networks, freshly built, play ``--episodes``
episodes of 100 steps with sampled actions; printed are the mean over episodes of the farthest distance
from the start, and the fraction of episodes that meet a goal (a positive reward).
"""
from __future__ import annotations

import argparse
import platform
import sys

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from brl_recipes.cli import load_config
from brl_recipes.varibad.utils import make_agent, make_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=64)
    args = parser.parse_args()
    print("command:", " ".join(sys.argv), "| machine:", platform.processor() or platform.machine(),
          f"| torch {torch.__version__}, {torch.get_num_threads()} threads")
    for init in ("default", "normc"):
        reach, hits = [], []
        for seed in range(args.seeds):
            torch.manual_seed(seed)
            cfg = load_config("varibad", ["env=point_robot", f"network.init={init}", f"seed={seed}"])
            agent = make_agent(cfg, None, "cpu")
            env = make_env(cfg, args.episodes, 1, seed, "cpu", agent)
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                td = env.rollout(cfg.env.horizon, agent.policy, break_when_any_done=False)
            reach.append(td["next", "observation"].norm(dim=-1).amax(-1).mean().item())
            hits.append((td["next", "reward"].squeeze(-1) > 0).any(-1).float().mean().item())
        print(f"network.init={init:8s} farthest distance from the start: "
              + " ".join(f"{r:.2f}" for r in reach) + " | episodes meeting a goal: "
              + " ".join(f"{h:.2f}" for h in hits))


if __name__ == "__main__":
    main()
