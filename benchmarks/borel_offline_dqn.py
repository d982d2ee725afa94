"""BOReL's offline DQN on the gridworld, on the exact goal posterior or a trained VAE's, with or without
reward-relabelled copies of the trials in the RL data.

    .venv/bin/python benchmarks/borel_offline_dqn.py DATASET [--vae VAE_DIR [--decoded]] [--copies K]
        [--no-original] [--belief-reward] [--updates 25000] [--eval-interval 2500] [--seed 0]

DATASET is a collected gridworld dataset (``brl run borel stage=collect``), VAE_DIR a VAE stage's folder
(``stage=vae``). Without ``--vae`` the hyper-state is ``(s, b)`` with ``b`` the exact posterior over the
goal cells (``GoalPosterior``), so the Bayes-optimal values 4.000 / 11.071 / 11.071 / 11.071 are the
answer a perfect offline learner would reach. ``--decoded``: the VAE's hyper-state is ``(s, q)``, ``q`` its
reward decoder's goal distribution over the cells at the posterior mean (as ``online.belief=decoded``), in
place of ``(s, μ, logvar)``. ``--copies K``: K reward-relabelled copies of every trial
(BOReL's relabelling of the first two episodes) join the RL data, the originals are kept unless
``--no-original``. ``--belief-reward``: each reward replaced by its expectation under the posterior
before the step (exact posterior only). The DQN is the recipe's (double DQN, 64-64, 16 tasks x 256
transitions, Q-targets ending at the goal); every ``--eval-interval`` updates it prints the greedy
policy's per-episode returns, one trial per goal, episodes 1-6.
"""
from __future__ import annotations

import argparse
import time

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType

from brl_recipes.borel.agents import HYPER_STATE, TaskBatchSampler, decode_hyper_states, make_offline_agent
from brl_recipes.borel.borel import load_vae
from brl_recipes.borel.tasks import eval_goals, evaluate, make_base_env, make_prior, reward_function
from brl_recipes.varibad.utils import Concat, per_episode_returns, rollout_trial
from brl_torchrl.beliefs import GoalPosterior
from brl_torchrl.data import RewardRelabel, StateRelabel, load_dataset

KEYS = ["observation", "action", "episode", ("next", "observation"), ("next", "final_observation"),
        ("next", "reward"), ("next", "done"), ("next", "inner_done"), "task", "task_id"]
EPISODES = 6  # evaluated: the 4 trained and 2 more


def chunks(fn, data, size=2048):
    return torch.cat([fn(data[i:i + size].clone()) for i in range(0, data.shape[0], size)])


def main():
    p = argparse.ArgumentParser()
    p.add_argument("dataset")
    p.add_argument("--vae", default=None)
    p.add_argument("--decoded", action="store_true")
    p.add_argument("--copies", type=int, default=0)
    p.add_argument("--no-original", action="store_true")
    p.add_argument("--belief-reward", action="store_true")
    p.add_argument("--updates", type=int, default=25000)
    p.add_argument("--eval-interval", type=int, default=2500)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    if a.belief_reward and a.vae:
        p.error("--belief-reward needs the exact posterior (no --vae)")
    if a.decoded and not a.vae:
        p.error("--decoded reads a VAE's decoder: give --vae")
    torch.manual_seed(a.seed)
    cfg = OmegaConf.create({"env": {"name": "gridworld", "size": 5, "horizon": 15, "episodes": 4},
                            "device": "cpu", "seed": a.seed})
    prior = make_prior(cfg)
    ds = load_dataset(a.dataset)
    data = ds.data.select(*KEYS).to_tensordict()
    offsets = torch.tensor([e["offset"] for e in ds.manifest["tasks"]])
    counts = torch.tensor([e["trials"] for e in ds.manifest["tasks"]])
    parts = [] if a.no_original else [data]
    env1 = make_base_env(cfg, 1, 4, 0)
    for c in range(a.copies):
        relabel = RewardRelabel(ds, reward_function(cfg, env1), episodes=2, seed=a.seed + 100 + c)
        parts.append(chunks(relabel, data))
    # each task's trials (of every part) contiguous, as the sampler reads them
    spans = zip(offsets.tolist(), counts.tolist(), strict=True)
    data = torch.cat([torch.cat([q[o:o + n] for q in parts]) for o, n in spans])
    counts = counts * len(parts)
    offsets = torch.cumsum(counts, 0) - counts
    if a.vae:
        _, vae = load_vae(cfg, a.vae)
        encoder = vae.encoder.eval()
        with torch.no_grad():
            data = chunks(StateRelabel(encoder, hyperstate_key=HYPER_STATE), data)
            if a.decoded:
                data = chunks(lambda td: decode_hyper_states(td, vae.reward_decoder, 2), data)
    else:
        data = GoalPosterior(prior, observation_mode="coords")(data)
        data[HYPER_STATE] = torch.cat([data["observation"].float(), data["goal_posterior"]], -1)
        data["next", HYPER_STATE] = torch.cat([data["next", "observation"].float(),
                                               data["next", "goal_posterior"]], -1)
    goal_reached = data["next", "reward"] >= prior.goal_reward  # where the Q-target ends (the recipe's "goal")
    if a.belief_reward:  # E_b[r]: the goal reward with the posterior's probability of the cell entered
        entered = (data["next", "final_observation"].unsqueeze(-2) == prior.coords.float()).all(-1)
        pc = (data["goal_posterior"] * entered.float()).sum(-1, keepdim=True)
        data["next", "reward"] = pc * prior.goal_reward + (1 - pc) * prior.step_reward
    data["next", "goal_terminal"] = goal_reached
    data = data.select(HYPER_STATE, "action", ("next", HYPER_STATE), ("next", "reward"), ("next", "done"),
                       ("next", "goal_terminal"))
    sampler = TaskBatchSampler(data, offsets, counts, 16, 256, torch.Generator().manual_seed(a.seed))

    def sample():  # Q-targets end where the goal was reached (the sampler's own rule reads the reward)
        batch = sampler.sample()
        batch.set(("next", "terminated"), batch.get(("next", "goal_terminal")))
        return batch.exclude(("next", "goal_terminal"))

    t = OmegaConf.create({"layers": [64, 64], "lr": 3e-4, "gamma": 0.99, "target_tau": 0.005, "loss": "dqn"})
    agent = make_offline_agent(t, data[HYPER_STATE].shape[-1], env1.action_spec, torch.device("cpu"))
    goals = eval_goals(cfg)

    def returns():
        if a.vae:
            return evaluate(cfg, agent.actor, encoder, EPISODES, 123,
                            belief_decoder=vae.reward_decoder if a.decoded else None).mean(0)
        env = TransformedEnv(make_base_env(cfg, len(goals), EPISODES, 123), GoalPosterior(prior))
        concat = TensorDictModule(Concat(), in_keys=["observation", "goal_posterior"], out_keys=[HYPER_STATE])
        td = rollout_trial(env, TensorDictSequential(concat, agent.actor), EPISODES * 15,
                           ExplorationType.DETERMINISTIC, goals)
        return per_episode_returns(td, EPISODES).mean(0)

    belief = f"{'VAE' if a.vae else 'exact'} posterior{' decoded' if a.decoded else ''}"
    label = f"{belief}, copies {a.copies}, original {not a.no_original}" + (
        ", belief reward" if a.belief_reward else "")
    print(f"# {label}: {data.shape[0]} trials; updates, seconds, episodes 1-{EPISODES}")
    t0 = time.perf_counter()
    for i in range(1, a.updates + 1):
        agent.update(sample())
        if i % a.eval_interval == 0:
            r = returns()
            print(f"{i:6d} {time.perf_counter() - t0:6.0f}  " + " / ".join(f"{float(x):.3f}" for x in r),
                  flush=True)


if __name__ == "__main__":
    main()
