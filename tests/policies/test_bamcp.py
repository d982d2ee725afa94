"""BAMCP converges to the exact Bayes-adaptive value on a short-horizon problem."""
import pytest
import torch
from torchrl.envs import TransformedEnv

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning.bayes_adaptive import ExactBayesAdaptivePlanner
from brl_torchrl.policies import BAMCPPolicy, depth_bound, known_rewards


def _setup():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    TransformedEnv(TabularBAMDPEnv(prior, 1, seed=0), belief)
    return belief, known_rewards(prior, belief)


def test_bamcp_root_value_converges_to_the_exact_bayes_adaptive_value():
    belief, rewards = _setup()
    horizon, gamma = 4, 0.95
    exact = ExactBayesAdaptivePlanner(belief, rewards, discount=gamma)
    counts = torch.tensor([[[3.0, 1.0]]])  # some evidence: 3 intended moves, 1 slip
    target = exact.value(2, horizon, counts=counts[0])
    policy = BAMCPPolicy(belief, rewards=rewards, num_simulations=3000, max_depth=horizon,
                         discount=gamma, seed=0)
    q = policy.search(torch.tensor([2]), counts)
    assert q.max().item() == pytest.approx(target, rel=0.03)
    assert q.argmax().item() == exact.q_values(2, horizon, counts=counts[0]).argmax().item()


def test_depth_bound_and_bad_arguments():
    assert depth_bound(0.95, 0.01) == 90  # 0.95^90 < 0.01 <= 0.95^89
    belief, rewards = _setup()
    with pytest.raises(ValueError, match="num_simulations must be a positive integer"):
        BAMCPPolicy(belief, rewards=rewards, num_simulations=0)
    with pytest.raises(ValueError, match="max_depth must be a positive integer"):
        BAMCPPolicy(belief, rewards=rewards, max_depth=-3)
    with pytest.raises(ValueError, match="give max_depth instead"):
        BAMCPPolicy(belief, rewards=rewards, discount=1.0)
    with pytest.raises(ValueError, match="rewards must be"):
        BAMCPPolicy(belief, rewards=torch.zeros(3))
