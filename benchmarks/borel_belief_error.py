"""How far a BOReL VAE's belief is from the exact posterior, on collected and on reward-relabelled trials.

    .venv/bin/python benchmarks/borel_belief_error.py DATASET VAE_DIR [--trials 1000] [--seed 0]
    .venv/bin/python benchmarks/borel_belief_error.py policy RUN_DIR/online

VAE_DIR is a VAE stage's folder (``<run dir>/vae``) or an online BOReL run's (``<run dir>/online``: the VAE
trained online beside the DQN).

For trials drawn from a gridworld dataset (``brl run borel stage=collect``), as collected and with their
first two episodes reward-relabelled (BOReL's relabelling), prints the mean total-variation distance
between the decoder's goal distribution at the posterior mean (normalised over the cells) and the exact
posterior over the goal cells (``GoalPosterior``) after steps 1, 8, 15, 22, 30, 45 and 60; for a VAE trained
with ``vae.decode_task``, also the task decoder's ``p(goal | m)``.

DATASET ``policy`` (VAE_DIR an online run's ``online`` folder) measures on the run's own greedy policy
instead, one trial per goal, and also prints how much of the decoder's goal mass lies on cells the exact
posterior rules out: cells the trial has visited without the goal, and cells it has not visited.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from omegaconf import OmegaConf

from brl_recipes.borel.borel import load_vae, read_stage
from brl_recipes.borel.tasks import (build_offline_agent, build_vae, evaluate, goal_belief_error, goal_beliefs,
                                     make_base_env, make_prior, reward_function)
from brl_torchrl.modules import grid_cell_index
from brl_torchrl.data import RewardRelabel, StateRelabel, load_dataset

KEYS = ["observation", "action", "episode", ("next", "observation"), ("next", "final_observation"),
        ("next", "reward"), ("next", "done"), ("next", "inner_done"), "task", "task_id"]
STEPS = (1, 8, 15, 22, 30, 45, 60)


def trained_vae(cfg, folder: Path):
    """The VAE of a VAE stage's folder or of an online BOReL run's ``online`` folder."""
    mpath = folder / "manifest.json"
    if not mpath.is_file() or json.loads(mpath.read_text()).get("stage") != "online":
        return load_vae(cfg, folder)[1]  # checks the folder, with its own messages
    manifest, weights = read_stage(folder, "online")
    if "vae" not in weights:
        belief = manifest["config"].get("belief")
        raise SystemExit(f"{folder}: an online run with online.belief={belief} has no VAE to measure")
    vae = build_vae(cfg, OmegaConf.create(manifest["vae_config"]))
    vae.load_state_dict(weights["vae"])
    return vae


def decoders(vae):
    """The goal distributions a VAE reads out: its reward decoder's heads, and with ``vae.decode_task`` its task
    decoder's categorical ``p(goal | m)`` too."""
    out = [(vae.reward_decoder, "")]
    if vae.task_decoder is not None:
        out.append((vae.task_decoder, " (task decoder)"))
    return out


def own_trials(cfg, prior, folder: Path):
    """The online run's VAE on its own greedy policy's trials, one per goal: the TV per step, and where the
    decoder's goal mass off the exact posterior's support lies (cells the trial has visited without the goal,
    or cells it has not visited)."""
    vae = trained_vae(cfg, folder)  # refuses a folder without a VAE
    manifest, weights = read_stage(folder, "online")
    t = OmegaConf.create(manifest["train_config"])
    decoded = manifest["config"].get("belief") == "decoded"  # the policy saw (s, q(mu)): online.belief=decoded
    in_dim = 2 + (prior.num_states if decoded else 2 * int(manifest["vae_config"]["latent_dim"]))
    agent = build_offline_agent(cfg, t, in_dim)
    agent.actor.load_state_dict(weights["actor"])
    episodes = cfg.env.episodes
    with torch.no_grad():
        returns, td = evaluate(cfg, agent.actor, vae.encoder.eval(), episodes, cfg.seed, return_trials=True,
                               belief_decoder=vae.reward_decoder if decoded else None)
    mean = " / ".join(f"{float(r):.3f}" for r in returns.mean(0))
    print(f"# the online run's own greedy trials, one per goal: returns {mean}")
    print(f"# after steps {', '.join(map(str, STEPS))}")
    cells = grid_cell_index(cfg.env.size)(td["next", "final_observation"])
    visited = torch.nn.functional.one_hot(cells, prior.num_states).cummax(1).values.bool()  # reached by step t
    for decoder, what in decoders(vae):
        q, exact = goal_beliefs(decoder, prior, td)
        tv = 0.5 * (q - exact).abs().sum(-1).mean(0)
        off = exact == 0
        on_visited = (q * (off & visited)).sum(-1).mean(0)
        on_unvisited = (q * (off & ~visited)).sum(-1).mean(0)
        if what:
            print(f"#{what}")
        print("TV to the exact posterior:        " + " ".join(f"{float(tv[s - 1]):.3f}" for s in STEPS))
        print("decoder mass on visited cells:    " + " ".join(f"{float(on_visited[s - 1]):.3f}" for s in STEPS))
        print("... on unvisited excluded cells:  " + " ".join(f"{float(on_unvisited[s - 1]):.3f}" for s in STEPS))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("dataset")
    p.add_argument("vae")
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    cfg = OmegaConf.create({"env": {"name": "gridworld", "size": 5, "horizon": 15, "episodes": 4},
                            "device": "cpu", "seed": a.seed})
    prior = make_prior(cfg)
    if a.dataset == "policy":
        return own_trials(cfg, prior, Path(a.vae))
    ds = load_dataset(a.dataset)
    rows = torch.randperm(ds.data.shape[0], generator=torch.Generator().manual_seed(a.seed))[: a.trials]
    data = ds.data[rows].select(*KEYS).to_tensordict()
    vae = trained_vae(cfg, Path(a.vae))
    relabel = RewardRelabel(ds, reward_function(cfg, make_base_env(cfg, 1, 4, 0)), episodes=2, seed=a.seed + 5)
    print(f"# mean TV distance to the exact posterior after steps {', '.join(map(str, STEPS))} "
          f"({a.trials} trials)")
    for name, td in (("collected", data.clone()), ("relabelled", relabel(data.clone()))):
        with torch.no_grad():
            td = StateRelabel(vae.encoder.eval())(td)
        for decoder, what in decoders(vae):
            tv = goal_belief_error(decoder, prior, td)
            print(f"{name:>10}{what}: " + " ".join(f"{float(tv[t - 1]):.3f}" for t in STEPS))


if __name__ == "__main__":
    main()
