"""BFS3: sparse-sampling bounds against the exact Bayes-adaptive value."""
import pytest
import torch
from torchrl.envs import TransformedEnv

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning.bayes_adaptive import ExactBayesAdaptivePlanner
from brl_torchrl.policies import BFS3Policy, known_rewards


def _setup():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 3, seed=0), belief)
    return env, belief, known_rewards(prior, belief)


def test_bounds_close_on_the_sparse_sampling_estimate_of_the_exact_value():
    _, belief, rewards = _setup()
    counts = torch.tensor([[[3.0, 1.0]]])
    exact = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=0.95).q_values(2, 4, counts=counts[0])
    policy = BFS3Policy(belief, rewards=rewards, depth=4, branching=400, budget=2000, seed=0)
    lower, upper = policy.bounds(torch.tensor([2]), counts)
    assert (lower <= upper + 1e-9).all()
    best = int(lower.argmax())
    assert best == int(exact.argmax())
    assert upper[0, best].item() == pytest.approx(lower[0, best].item())  # the bounds met
    # sparse sampling with C = 400 draws per node: a few per cent from the exact value
    assert lower[0, best].item() == pytest.approx(exact[best].item(), rel=0.05)


def test_bfs3_plays_in_a_batched_env_and_validates():
    env, belief, rewards = _setup()
    td = env.rollout(5, BFS3Policy(belief, rewards=rewards, budget=20, seed=0))
    assert td["action"].shape == (3, 5)
    for kw, match in ((dict(depth=0), "depth must be a positive integer"),
                      (dict(branching=-1), "branching must be a positive integer"),
                      (dict(budget=1.5), "budget must be a positive integer")):
        with pytest.raises(ValueError, match=match):
            BFS3Policy(belief, rewards=rewards, **kw)
