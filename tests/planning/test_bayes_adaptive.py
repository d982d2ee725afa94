"""Exact Bayes-adaptive planning against the bandit DP and a brute-force history enumeration."""
import pytest
import torch

from brl_envs.domains import bernoulli_bandit, chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning.bandits import bernoulli_bandit_dp
from brl_torchrl.planning.bayes_adaptive import ExactBayesAdaptivePlanner
from brl_torchrl.policies import known_rewards


@pytest.mark.parametrize("horizon,value", [(1, 0.5), (5, 2.888889), (10, 6.021786)])
def test_bandit_values(horizon, value):
    belief = DirichletBelief.from_prior(bernoulli_bandit(2))
    assert ExactBayesAdaptivePlanner(belief.posterior).value(0, horizon) == pytest.approx(value, abs=1e-6)


def test_agrees_with_the_bandit_dp_from_a_posterior():
    belief = DirichletBelief.from_prior(bernoulli_bandit(2))
    planner = ExactBayesAdaptivePlanner(belief.posterior)
    stats = torch.tensor([[[1.0, 2.0], [21.0, 19.0]]])  # the motivating example's records
    q = planner.q_values(0, 8, reward_stats=stats)
    dp = bernoulli_bandit_dp(8, [(2, 3), (22, 20)]).q(0, 0, 0, 0)
    torch.testing.assert_close(q, dp)


def _brute_force(belief, rewards, s, history, h, gamma):
    """Expectimax over explicit histories: the posterior is recomputed from the whole history at
    every node, and no two histories share a node."""
    if h == 0:
        return 0.0
    alpha = belief.posterior.prior_alpha.double().clone()
    for (s0, a0, k0) in history:
        alpha[belief.posterior.group[s0, a0], k0] += 1
    best = -float("inf")
    for a in range(belief.num_actions):
        g = belief.posterior.group[s, a]
        w = alpha[g] * belief.posterior.valid[s, a]
        q = 0.0
        for k in range(belief.posterior.num_outcomes):
            if w[k] == 0:
                continue
            s2 = int(belief.posterior.successors[s, a, k])
            q += (w[k] / w.sum()).item() * (rewards[s, a, k].item() + gamma * _brute_force(
                belief, rewards, s2, history + [(s, a, k)], h - 1, gamma))
        best = max(best, q)
    return best


@pytest.mark.parametrize("variant,horizon", [("tied", 6), ("semi", 5), ("full", 3)])
def test_tiny_chain_matches_brute_force_enumeration(variant, horizon):
    prior = chain(prior=variant)
    belief = DirichletBelief.from_prior(prior)
    rewards = known_rewards(prior, belief)
    planner = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=0.95)
    brute = _brute_force(belief, rewards, 0, [], horizon, 0.95)
    assert planner.value(0, horizon) == pytest.approx(brute, abs=1e-10)
    # memoisation merges histories with the same counts: never more hyper-states than histories
    histories = sum((belief.num_actions * belief.posterior.num_outcomes) ** d for d in range(1, horizon))
    assert planner.num_hyperstates <= histories
    if variant == "tied":
        assert planner.num_hyperstates < histories / 10


def test_bad_planner_inputs():
    belief = DirichletBelief.from_prior(chain(prior="tied"))
    with pytest.raises(ValueError, match="rewards are needed"):
        ExactBayesAdaptivePlanner(belief.posterior)
    planner = ExactBayesAdaptivePlanner(belief.posterior, torch.zeros(5, 2))
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        planner.value(0, 0)
    with pytest.raises(ValueError, match="state must lie in"):
        planner.value(7, 3)
