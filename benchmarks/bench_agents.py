"""Throughput of the batched planning agents on Chain (full Dirichlet prior, known rewards).

    .venv/bin/python benchmarks/bench_agents.py [--runs 10000] [--steps 1000]
        [--solvers value_iteration,policy_iteration] [--backends auto,torch] [--agents psrl5,beb,...]

Every step of ``runs`` independent runs costs one batched solve (BEB, MBIE-EB, exploit) or a
batched posterior sample + solve for the runs due for one (PSRL). The runs are stepped as a
collector does (``policy`` then ``env.step_and_maybe_reset``), keeping only the rewards: storing
the trajectory, as ``env.rollout`` does, adds the copy of every step's belief (0.2 KB per run and
step here). Reported: wall time, wall time per run for the steps (the batch's wall time divided by
the runs) and the mean total reward, which the torch and compiled value-iteration paths share
exactly (the same seeds give the same actions). Reference point: ``benchmarks/psrl_reference.py``, a
numba-compiled single-run PSRL / BEB / MBIE-EB on the same Chain, to run in the same minute (the speed
issue quotes ~11 ms for 1000 steps of such a PSRL). ``--agents floor`` measures what every agent pays
before planning: the same loop with a policy that only writes a fixed action (the env's step, the
belief's count update, TorchRL's per-step work).
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.policies import BEBPolicy, ExploitPolicy, MBIEEBPolicy, PSRLPolicy, known_rewards


class FixedAction(TensorDictModuleBase):
    """The floor of the loop: no planning, action 0 in every sub-env (index-encoded, Chain's actions)."""

    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self, belief, rewards, **kw):
        super().__init__()

    def forward(self, td):
        return td.set("action", torch.zeros(td.batch_size, dtype=torch.long))


AGENTS = {
    "psrl5": ("PSRL (resample every 5 steps)",
              lambda b, r, **kw: PSRLPolicy(b, schedule="steps", every=5, rewards=r, seed=0, **kw)),
    "psrl5_numba": ("PSRL (every 5 steps, compiled sampler)",
                    lambda b, r, **kw: PSRLPolicy(b, schedule="steps", every=5, rewards=r, seed=0, sampler="numba",
                                                  **kw)),
    "psrl_doubling": ("PSRL (resample when a count doubles)",
                      lambda b, r, **kw: PSRLPolicy(b, schedule="doubling", rewards=r, seed=0, **kw)),
    "beb": ("BEB (beta 20)", lambda b, r, **kw: BEBPolicy(b, 20.0, rewards=r, seed=0, **kw)),
    "mbie_eb": ("MBIE-EB (beta 5)", lambda b, r, **kw: MBIEEBPolicy(b, 5.0, rewards=r, seed=0, **kw)),
    "exploit": ("exploit", lambda b, r, **kw: ExploitPolicy(b, rewards=r, seed=0, **kw)),
    "floor": ("floor: a fixed action, no planning", FixedAction),
}


def run(make, runs, steps, **kw):
    prior = chain(prior="full", alpha=0.2)
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=0), belief)
    policy = make(belief, known_rewards(prior, belief), **kw)
    state = get_env_transforms_from_module(policy)  # the policy's state (none for the floor)
    if state is not None:
        env = env.append_transform(state)
    t0 = time.perf_counter()
    td, total = env.reset(), torch.zeros(runs, dtype=torch.float64)
    for _ in range(steps):
        out, td = env.step_and_maybe_reset(policy(td))
        total += out["next", "reward"].reshape(runs)
    return time.perf_counter() - t0, total.mean().item()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=10000)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--solvers", default="value_iteration,policy_iteration")
    parser.add_argument("--backends", default="auto")
    parser.add_argument("--agents", default=",".join(a for a in AGENTS if a != "floor"))
    args = parser.parse_args()
    print("command: python benchmarks/bench_agents.py " + " ".join(sys.argv[1:]))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, device cpu")
    run(AGENTS["beb"][1], 8, 2)  # compile (or load) the kernels outside the timings
    run(AGENTS["psrl5"][1], 8, 6, solver="policy_iteration")
    print(f"{'agent':<38}{'solver':>18}{'backend':>8}{'runs':>7}{'steps':>6}{'wall s':>8}{'ms per run':>11}"
          f"{'mean total':>12}")
    for key in args.agents.split(","):
        name, make = AGENTS[key]
        plans = [(b, s) for b in args.backends.split(",") for s in args.solvers.split(",")]
        for backend, solver in plans if key != "floor" else [("-", "-")]:
            kw = {} if key == "floor" else {"solver": solver, "backend": backend}
            wall, mean = run(make, args.runs, args.steps, **kw)
            print(f"{name:<38}{solver:>18}{backend:>8}{args.runs:>7}{args.steps:>6}{wall:>8.2f}"
                  f"{wall / args.runs * 1e3:>11.3f}{mean:>12.2f}", flush=True)


if __name__ == "__main__":
    main()
