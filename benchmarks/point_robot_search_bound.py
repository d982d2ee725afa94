"""What the sparse point robot allows per episode: the oracle's exact return, and a hand-made search's.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/point_robot_search_bound.py [--goals 4096]

variBAD's sparse point robot (goal angle ``U[0, π]`` on the unit semicircle, reward ``1 − ‖s′ − g‖`` within
0.2 of the goal, moves ``0.1·clip(a, −1, 1)`` per coordinate, 3 episodes of 100 steps from the origin),
stepped by :class:`brl_envs.PointRobotEnv` itself on ``--goals`` goals at evenly spaced angles (the midpoint
rule for the expectation over the uniform angle). Two policies:

- **oracle**: the goal known, each coordinate moves at full speed towards it, ``a = clip((g − s)/0.1)``.
  After ``t`` steps it stands on the projection of ``g`` onto the box ``[−0.1t, 0.1t]²``, the reachable
  point nearest to ``g``, so each step's reward is the most any policy can get at that step: its
  episode return is an upper bound for every policy and every episode.
- **search**: in episode 1, go at full speed to the arc's point at angle ``θ₀``, then sweep the unit
  circle anticlockwise, each step as far along the arc as the box of moves allows, until a reward
  ``r > 0`` shows the goal at distance ``1 − r``; the goal is then the point of the unit circle at that
  distance ahead of the sweep (of the two intersections; if the reward there is not 1, the other). Go
  there and stay; in episodes 2 and 3 go straight to it (the oracle's moves). ``θ₀`` is chosen on a grid
  (``--starts``).

A policy that earns the search's returns exists, so the Bayes-optimal episode 1 is at least the
search's, and no episode exceeds the oracle's. Learned agents are compared with both in
``docs/continuous.md``.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sys

import torch

from brl_envs import PointRobotEnv

STEP = 0.1


def toward(s: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Each coordinate at full speed towards ``target`` (stopping on it): the action ``[N, 2]``."""
    return ((target - s) / STEP).clamp(-1.0, 1.0)


def arc_step(psi: torch.Tensor) -> torch.Tensor:
    """The largest anticlockwise angle step from ``psi`` on the unit circle whose chord fits the box of
    one move (``max(|Δx|, |Δy|) ≤ 0.1``), found by bisection on the chord's box norm."""
    lo, hi = torch.zeros_like(psi), torch.full_like(psi, 0.5)
    for _ in range(40):
        mid = (lo + hi) / 2
        chord = torch.stack([(psi + mid).cos() - psi.cos(), (psi + mid).sin() - psi.sin()], -1)
        fits = chord.abs().amax(-1) <= STEP * (1 - 1e-6)
        lo, hi = torch.where(fits, mid, lo), torch.where(fits, hi, mid)
    return lo


def goals_from_reward(s: torch.Tensor, r: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two points of the unit circle at distance ``1 − r`` from ``s``, the goal seen by a first positive
    reward ``r``: the one ahead of ``s``'s angle (anticlockwise) first, unless its angle is past ``π``."""
    d = 1.0 - r
    rho = s.norm(dim=-1).clamp_min(1e-6)
    psi = torch.atan2(s[:, 1], s[:, 0])
    delta = torch.acos(((rho ** 2 + 1 - d ** 2) / (2 * rho)).clamp(-1.0, 1.0))
    ahead, behind = psi + delta, psi - delta
    first = torch.where(ahead <= math.pi, ahead, behind)
    second = torch.where(ahead <= math.pi, behind, ahead).clamp(0.0, math.pi)
    circle = lambda phi: torch.stack([phi.cos(), phi.sin()], -1)  # noqa: E731
    return circle(first), circle(second)


def run(goals: torch.Tensor, policy: str, theta0: float = 0.0) -> torch.Tensor:
    """Per-episode mean returns ``[3]`` of ``policy`` ("oracle" or "search") over ``goals`` ``[N, 2]``."""
    n = goals.shape[0]
    env = PointRobotEnv(num_envs=n, variant="varibad", seed=0)
    td = env.reset()
    env.set_tasks(goals)
    H, K = env.horizon, env.episodes_per_trial
    known = torch.zeros(n, dtype=torch.bool)
    estimate, other = torch.zeros(n, 2), torch.zeros(n, 2)
    swept = torch.zeros(n, dtype=torch.bool)       # arrived on the arc: sweeping
    start = torch.tensor([math.cos(theta0), math.sin(theta0)]).expand(n, 2)
    returns = torch.zeros(K)
    for k in range(K):
        for _ in range(H):
            s = td["observation"]
            if policy == "oracle":
                a = toward(s, goals)
            else:
                psi = torch.atan2(s[:, 1], s[:, 0])
                step = arc_step(psi)
                ahead = torch.stack([(psi + step).cos(), (psi + step).sin()], -1)
                search = torch.where(swept.unsqueeze(-1), ahead, start)
                a = toward(s, torch.where(known.unsqueeze(-1), estimate, search))
            td["action"] = a
            td = env.step(td)
            nxt = td["next"]
            r = nxt["reward"].squeeze(-1)
            returns[k] += r.sum() / n
            if policy == "search":
                reached = nxt["final_observation"]
                found = (r > 0) & ~known
                first, second = goals_from_reward(reached, r)
                estimate = torch.where(found.unsqueeze(-1), first, estimate)
                other = torch.where(found.unsqueeze(-1), second, other)
                known = known | found
                # standing on the estimate without the full reward: the goal is the other intersection
                wrong = known & ((reached - estimate).norm(dim=-1) < 1e-5) & (r < 1 - 1e-3)
                estimate = torch.where(wrong.unsqueeze(-1), other, estimate)
                swept = swept | ((reached - start).norm(dim=-1) < 1e-5)
            td = nxt.clone()
        swept.zero_()
    return returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", type=int, default=4096)
    parser.add_argument("--starts", type=int, default=21, help="start angles θ₀ tried, evenly in [0, 0.4]")
    args = parser.parse_args()
    print("command:", " ".join(sys.argv), "| machine:", platform.machine(), f"{os.cpu_count()} cores",
          f"| torch {torch.__version__}")
    angles = (torch.arange(args.goals, dtype=torch.float64) + 0.5) * math.pi / args.goals
    goals = torch.stack([angles.cos(), angles.sin()], -1).float()
    oracle = run(goals, "oracle")
    print("oracle (an upper bound for every episode): " + " / ".join(f"{x:.2f}" for x in oracle))
    best = None
    for theta0 in torch.linspace(0.0, 0.4, args.starts).tolist():
        ret = run(goals, "search", theta0)
        if best is None or ret[0] > best[1][0]:
            best = (theta0, ret)
    theta0, ret = best
    print(f"search from θ₀ = {theta0:.2f} (the best of {args.starts} in [0, 0.4]): "
          + " / ".join(f"{x:.2f}" for x in ret))


if __name__ == "__main__":
    main()
