"""The BOReL recipe's env families: the variBAD gridworld (DQN) and BOReL's sparse point robot (SAC) -- the
envs, the tasks collected and evaluated, the VAE and offline agent each takes, and the online evaluation."""
from __future__ import annotations

import math

import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import ExplorationType

from brl_envs import PointRobotEnv, TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import GoalPosterior, VAEBelief
from brl_torchrl.data import goal_reward_function

from brl_recipes.borel.agents import (DecodedGoalBelief, decoded_belief_policy, hyper_state_policy,
                                      make_offline_agent, make_vae)
from brl_recipes.borel.continuous import make_offline_sac, make_regression_vae, semicircle_task_goals
from brl_recipes.varibad.utils import per_episode_returns, rollout_trial

__all__ = ["ENVS", "LOSSES", "is_grid", "make_prior", "make_base_env", "train_goals", "eval_goals", "goal_reward",
           "reward_function", "build_vae", "build_offline_agent", "evaluate", "goal_beliefs", "goal_belief_error",
           "EXACT_BELIEF_KEY"]

TASK_SEED_OFFSET = 32452843  # the point robot's training goals: a generator of seed + this
ENVS = ("gridworld", "point_robot")
#: the offline losses each env family takes (discrete actions: DQN / CQL; continuous: SAC)
LOSSES = {"gridworld": ("dqn", "cql"), "point_robot": ("sac",)}
#: where the gridworld's exact goal posterior (``GoalPosterior``) writes its belief over the cells
EXACT_BELIEF_KEY = "goal_posterior"


def is_grid(cfg) -> bool:
    return cfg.env.name == "gridworld"


def make_prior(cfg):
    """The gridworld's goal prior (``None`` for the point robot)."""
    return varibad_gridworld(size=cfg.env.size) if is_grid(cfg) else None


def make_base_env(cfg, num_envs: int, episodes: int, seed: int, start: str = "prior"
                  ) -> TabularBAMDPEnv | PointRobotEnv:
    """The env of ``cfg.env``, the task exposed under ``"task"``; ``start="uniform"``: the collection's
    random starts (gridworld: any cell; point robot: ``[−1.5, 1.5] × [−0.5, 1.5]``), else the prior's."""
    e, dev = cfg.env, torch.device(cfg.device)
    if is_grid(cfg):
        return TabularBAMDPEnv(make_prior(cfg), num_envs=num_envs, episodes_per_trial=episodes, horizon=e.horizon,
                               tasks="prior", observation_mode="coords", expose_task=True, start=start,
                               device=dev, seed=seed)
    return PointRobotEnv(num_envs, variant="borel", reward="sparse", horizon=e.horizon,
                         episodes_per_trial=episodes, start="uniform" if start == "uniform" else "origin",
                         expose_task=True, device=dev, seed=seed)


def train_goals(cfg) -> torch.Tensor:
    """The tasks collected: the gridworld's goal cells ``[21]``, or ``env.train_tasks`` point robot goals
    ``[K, 2]`` (angles ``U[0, π]``, a generator of ``seed + TASK_SEED_OFFSET``)."""
    if is_grid(cfg):
        return make_prior(cfg).goal_cells
    return semicircle_task_goals(cfg.env.train_tasks, cfg.seed + TASK_SEED_OFFSET)


def eval_goals(cfg) -> torch.Tensor:
    """The evaluation tasks: every goal cell, or ``env.eval_tasks`` goals evenly spaced on the semicircle
    (angles ``(i + ½)·π / n``)."""
    if is_grid(cfg):
        return make_prior(cfg).goal_cells
    angle = (torch.arange(cfg.env.eval_tasks, dtype=torch.float64) + 0.5) * math.pi / cfg.env.eval_tasks
    return torch.stack([angle.cos(), angle.sin()], -1).float()


def goal_reward(cfg) -> float:
    """The reward of reaching the goal (where ``train.terminal=goal`` ends the Q-target)."""
    return float(make_prior(cfg).goal_reward) if is_grid(cfg) else 1.0


def build_vae(cfg, v):
    """The VAE of config ``v``: multi-head Bernoulli reward decoder (gridworld) or reward regression."""
    dev = torch.device(cfg.device)
    if is_grid(cfg):
        prior = make_prior(cfg)
        return make_vae(v, prior, 2, prior.num_actions, cfg.env.size, dev)
    return make_regression_vae(v, 2, 2, dev)


def build_offline_agent(cfg, t, in_dim: int):
    env = make_base_env(cfg, 1, cfg.env.episodes, 0)
    make = make_offline_agent if is_grid(cfg) else make_offline_sac
    return make(t, in_dim, env.action_spec, torch.device(cfg.device))


def reward_function(cfg, env):
    """The batched ``r(task, s, a, s′)`` that equals ``env.step()``'s reward (reward relabelling)."""
    return goal_reward_function(make_prior(cfg), "coords") if is_grid(cfg) else env.reward_function


def evaluate(cfg, actor, encoder, episodes: int, seed: int, return_trials: bool = False, belief_decoder=None):
    """Per-episode returns ``[goals, episodes]`` of the greedy policy online, one trial per goal (the
    env and the policy are deterministic: one trial per goal is exact), the belief updated every step:
    the VAE's (``VAEBelief(encoder)``, ``hyper_state = (s, μ, logvar)``; with ``belief_decoder``, the
    gridworld's reward decoder, ``(s, q(μ))``: online BOReL's ``online.belief=decoded``), or with
    ``encoder=None`` the exact goal posterior (the gridworld's ``GoalPosterior``, ``hyper_state = (s, b)``:
    ``online.belief=exact``). With ``return_trials``, ``(returns, trials)``: the rollout ``[goals, steps]`` too."""
    goals = eval_goals(cfg)
    if encoder is None:
        belief, keys = GoalPosterior(make_prior(cfg)), (EXACT_BELIEF_KEY,)
    else:
        belief, keys = VAEBelief(encoder), ("belief_mean", "belief_logvar")
    env = TransformedEnv(make_base_env(cfg, len(goals), episodes, seed), belief)
    policy = (hyper_state_policy(actor, belief_keys=keys) if belief_decoder is None else
              decoded_belief_policy(actor, belief_decoder))
    td = rollout_trial(env, policy, episodes * cfg.env.horizon, ExplorationType.DETERMINISTIC,
                       goals.to(env.device))
    returns = per_episode_returns(td, episodes)
    return (returns, td) if return_trials else returns


def goal_beliefs(decoder, prior, trials) -> tuple[torch.Tensor, torch.Tensor]:
    """A gridworld VAE's goal distribution and the exact one after every step of trials ``[B, T]``, both
    ``[B, T, cells]``: the Bernoulli reward decoder's heads at the posterior mean after the step
    (``("next", "belief_mean")``) normalised over the cells (or a categorical task decoder's ``p(goal | m)``,
    ``vae.decode_task``: any ``decoder`` with ``probabilities(m)`` over the cells), and the exact goal
    posterior after the step (``GoalPosterior``)."""
    with torch.no_grad():
        exact = GoalPosterior(prior, observation_mode="coords")(trials.clone())["next", EXACT_BELIEF_KEY]
        return DecodedGoalBelief(decoder)(trials["next", "belief_mean"]), exact


def goal_belief_error(decoder, prior, trials) -> torch.Tensor:
    """How far a gridworld VAE's belief is from the exact one along trials ``[B, T]``: per step ``[T]``,
    the mean total-variation distance ``½ Σ_c |q(c) − b(c)|`` between the two distributions of
    :func:`goal_beliefs`. 0 is exact; 1 is disjoint support."""
    q, b = goal_beliefs(decoder, prior, trials)
    return 0.5 * (q - b).abs().sum(-1).mean(0)
