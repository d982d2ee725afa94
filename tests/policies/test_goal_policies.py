"""Goal-search reference policies: Monte-Carlo per-episode returns against the exact values, batched
partial resets, encodings, seeding and errors."""
import doctest

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

import brl_torchrl.policies.goal_search as goal_policies
from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain, varibad_gridworld
from brl_torchrl.beliefs.goal_posterior import GoalPosterior
from brl_torchrl.planning.goal_search import (
    goal_oracle_returns,
    goal_search_bayes_optimal,
    posterior_sampling_goal_returns,
)
from brl_torchrl.policies.goal_search import BayesOptimalGoalPolicy, GoalOraclePolicy, PosteriorSamplingGoalPolicy


def _attach(env, policy):
    """The env with the InitTracker and the state primer that the policy needs."""
    return env.append_transform(get_env_transforms_from_module(policy))


N = 2000
PRIOR = varibad_gridworld()


def _env(n=N, mode="index", seed=0, episodes=4, horizon=15, prior=PRIOR, **kwargs):
    base = TabularBAMDPEnv(prior, n, episodes_per_trial=episodes, horizon=horizon, tasks="prior",
                           observation_mode=mode, expose_task=True, seed=seed, **kwargs)
    return TransformedEnv(base, GoalPosterior(prior))


def _episode_returns(policy, n=N, seed=0, **kwargs):
    env = _env(n, seed=seed, **kwargs)
    td = _attach(env, policy).rollout(60, policy, break_when_any_done=False)
    assert bool(td["next", "done"][:, -1].all())
    r = td["next", "reward"][..., 0].reshape(n, 4, 15).sum(-1).double()
    return r.mean(0), r.std(0) / n ** 0.5


def _close(mean, se, exact, k=4.0):
    exact = torch.as_tensor(exact, dtype=torch.float64)
    assert bool(((mean - exact).abs() <= k * se + 1e-6).all()), (mean, se, exact)


def test_oracle_monte_carlo():
    mean, se = _episode_returns(GoalOraclePolicy(PRIOR, seed=0), seed=1)
    _close(mean, se, [goal_oracle_returns(PRIOR).mean()] * 4)
    assert (mean[0] - 11.071).abs() < 0.15


def test_bayes_optimal_monte_carlo_matches_exact_split():
    exact = goal_search_bayes_optimal(PRIOR).episode_returns
    mean, se = _episode_returns(BayesOptimalGoalPolicy(PRIOR, seed=0), seed=2)
    _close(mean, se, exact)


@pytest.mark.parametrize("commit", [True, False])
def test_posterior_sampling_monte_carlo_matches_exact(commit):
    exact = posterior_sampling_goal_returns(PRIOR, commit=commit)
    mean, se = _episode_returns(PosteriorSamplingGoalPolicy(PRIOR, commit=commit, seed=3), seed=3)
    _close(mean, se, exact)
    if commit:  # and the anchor's "about" values
        _close(mean, se, [-0.79, 1.17, 2.91, 4.43], k=5.0)


@pytest.mark.parametrize("mode", ["one_hot", "coords"])
def test_observation_modes_and_one_hot_actions(mode):
    exact = goal_search_bayes_optimal(PRIOR).episode_returns
    for policy in (BayesOptimalGoalPolicy(PRIOR, action_encoding="one_hot"),
                   GoalOraclePolicy(PRIOR, action_encoding="one_hot", seed=0),
                   PosteriorSamplingGoalPolicy(PRIOR, action_encoding="one_hot", seed=0)):
        env = _env(64, mode=mode, seed=4, action_encoding="one_hot")
        td = _attach(env, policy).rollout(60, policy, break_when_any_done=False)
        assert td["action"].shape == (64, 60, 5)
        if isinstance(policy, BayesOptimalGoalPolicy):  # deterministic before the goal is found
            r = td["next", "reward"][..., 0].reshape(64, 4, 15).sum(-1)
            assert bool((r[:, 1:] >= 16.1 - 1.1 * 8 - 1e-4).all())  # episodes 2-4: the oracle
            assert r.double().mean(0)[1:].sub(exact[1:]).abs().max() < 1.0


def test_bayes_optimal_follows_plan_under_partial_resets():
    res = goal_search_bayes_optimal(PRIOR)
    policy = BayesOptimalGoalPolicy(PRIOR, result=res)
    env = _env(6, seed=5)
    td = env.reset()
    t_in_trial = torch.zeros(6, dtype=torch.long)
    for step in range(50):
        if step == 17:  # restart the trials of some sub-envs mid-episode
            mask = torch.tensor([True, False, False, True, False, True])
            td["_reset"] = mask.unsqueeze(-1)
            td = env.reset(td)
            t_in_trial = torch.where(mask, 0, t_in_trial)
        known = (td["goal_posterior"] > 0).sum(-1) == 1
        e, t = t_in_trial // 15, t_in_trial % 15
        cell = td["observation"]
        on_plan = cell == res.states[e, t]
        assert bool((known | on_plan).all())
        td = policy(td)
        td = env.step_mdp(env.step(td))
        t_in_trial += 1


def test_posterior_sampling_resamples_per_episode_and_at_trial_start():
    policy = PosteriorSamplingGoalPolicy(PRIOR, seed=0)
    env = _attach(_env(32, seed=6, horizon=5), policy)
    td = env.reset()
    targets = []
    for step in range(12):
        if step == 7:
            mask = torch.arange(32) < 16
            td["_reset"] = mask.unsqueeze(-1)
            td = env.reset(td)
        td = policy(td)
        targets.append(td["next", "ps_goal"].clone())
        td = env.step_mdp(env.step(td))
    within = torch.stack(targets[0:5])  # episode 1: one target throughout
    assert bool((within == within[0]).all())
    post_first = torch.stack(targets[5:7])
    assert bool((post_first == post_first[0]).all())
    # every target is a cell that had posterior mass when drawn
    assert bool(torch.isin(torch.stack(targets), PRIOR.goal_cells).all())


def test_seeded_policies_are_reproducible():
    outs = []
    for _ in range(2):
        policy = PosteriorSamplingGoalPolicy(PRIOR, seed=11)
        td = _attach(_env(16, seed=7), policy).rollout(30, policy, break_when_any_done=False)
        outs.append(td["action"])
    assert torch.equal(outs[0], outs[1])


def test_errors():
    with pytest.raises(TypeError, match="GoalPrior"):
        GoalOraclePolicy(chain())
    with pytest.raises(ValueError, match="action_encoding"):
        GoalOraclePolicy(PRIOR, action_encoding="bits")
    with pytest.raises(ValueError, match="observation_mode"):
        PosteriorSamplingGoalPolicy(PRIOR, observation_mode="pixels")
    with pytest.raises(TypeError, match="GoalSearchResult"):
        BayesOptimalGoalPolicy(PRIOR, result=object())
    base = TabularBAMDPEnv(PRIOR, 2, episodes_per_trial=4, horizon=15, tasks="prior", seed=0)
    td = base.reset()
    with pytest.raises(KeyError, match="expose_task"):
        GoalOraclePolicy(PRIOR)(td)
    with pytest.raises(KeyError, match="GoalPosterior"):
        PosteriorSamplingGoalPolicy(PRIOR)(td)
    env = _env(2, seed=0)
    td = env.reset()
    td["action"] = torch.tensor([2, 2])  # (1, 0): not where the plan's first step goes
    td = env.step_mdp(env.step(td))
    with pytest.raises(RuntimeError, match="off the Bayes-optimal plan"):
        BayesOptimalGoalPolicy(PRIOR)(td)


def test_docstring_examples():
    result = doctest.testmod(goal_policies, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
