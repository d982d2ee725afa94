"""BAMCP converges to the exact Bayes-adaptive value on a short-horizon problem."""
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning.bayes_adaptive import ExactBayesAdaptivePlanner
from brl_torchrl.policies import BAMCPPolicy, depth_bound, known_rewards


def _attach(env, policy):
    """The env with the InitTracker and the state primer that the policy needs."""
    return env.append_transform(get_env_transforms_from_module(policy))


def _setup():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    TransformedEnv(TabularBAMDPEnv(prior, 1, seed=0), belief)
    return belief, known_rewards(prior, belief)


@pytest.mark.parametrize("backend,sims", [("numba", 20000), ("torch", 3000)])
def test_bamcp_root_value_converges_to_the_exact_bayes_adaptive_value(backend, sims):
    belief, rewards = _setup()
    horizon, gamma = 4, 0.95
    exact = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=gamma)
    counts = torch.tensor([[[3.0, 1.0]]])  # some evidence: 3 intended moves, 1 slip
    target = exact.value(2, horizon, counts=counts[0])
    # rewards reach 10 per step: the UCT constant must be of the value scale to explore enough
    policy = BAMCPPolicy(belief, rewards=rewards, num_simulations=sims, max_depth=horizon,
                         discount=gamma, exploration=10.0, backend=backend, seed=0)
    q = policy.search(torch.tensor([2]), counts)
    # UCT's mean of the best action approaches the exact value from below as the budget grows
    assert q.max().item() == pytest.approx(target, rel=0.05)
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
    with pytest.raises(ValueError, match="backend must be"):
        BAMCPPolicy(belief, rewards=rewards, backend="cuda")
    with pytest.raises(ValueError, match="numba backend runs sequential simulations"):
        BAMCPPolicy(belief, rewards=rewards, backend="numba", parallel_simulations=4)


def test_numba_search_is_reproducible_and_plays_in_a_batched_env():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 6, seed=0), belief)
    rewards = known_rewards(prior, belief)
    runs = []
    for _ in range(2):
        policy = BAMCPPolicy(belief, rewards=rewards, num_simulations=200, backend="numba", seed=3)
        runs.append(_attach(env, policy).rollout(15, policy)["action"])
        env.set_seed(0)
    assert (runs[0] == runs[1]).all()
