"""BEETLE: polynomial α-functions reproduce the exact Bayes-adaptive values."""
import pytest
import torch
from torchrl.envs import TransformedEnv

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning.bayes_adaptive import ExactBayesAdaptivePlanner
from brl_torchrl.planning.beetle import BeetleSolver, dirichlet_moments, monomial_basis
from brl_torchrl.policies import BeetlePolicy, known_rewards


def _tied():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    return prior, belief, known_rewards(prior, belief)


def test_dirichlet_moments_closed_form():
    alpha = torch.tensor([[2.0, 3.0]], dtype=torch.float64)
    e = torch.tensor([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.0, 1.0]], dtype=torch.float64)
    m = dirichlet_moments(alpha, e)
    # Beta(2, 3): E[p] = 2/5, E[p²] = 2·3/(5·6), E[p(1-p)] = 2·3/(5·6)
    torch.testing.assert_close(m, torch.tensor([1.0, 0.4, 0.2, 0.2], dtype=torch.float64))
    assert monomial_basis(1, [2], 3).shape == (10, 2)  # (i, j) with i + j <= 3


def test_point_based_backups_with_every_reachable_belief_are_exact():
    _, belief, rewards = _tied()
    exact = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=0.95)
    H = 4
    points = [(s, torch.tensor([[float(i), float(j)]])) for i in range(H + 1) for j in range(H + 1 - i)
              for s in range(5)]
    solver = BeetleSolver(belief.posterior, rewards, discount=0.95, max_degree=8, num_iterations=1, seed=0)
    for h in range(1, H + 1):
        solver.solve(points)  # one synchronous sweep: the h-step values
        assert solver.value(0, torch.zeros(1, 2))[0] == pytest.approx(exact.value(0, h), abs=1e-4)


def test_sampled_belief_points_reach_the_exact_value_on_the_tied_chain():
    _, belief, rewards = _tied()
    solver = BeetleSolver(belief.posterior, rewards, discount=0.95, num_points=60, num_iterations=20,
                          seed=0).solve()
    exact = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=0.95).value(0, 20)
    assert solver.value(0, torch.zeros(1, 2))[0] == pytest.approx(exact, rel=1e-3)


def test_a_sweep_does_not_depend_on_how_many_points_are_backed_up_together():
    """A batch of backups draws the same parameters, in the same order, as one point at a time."""
    _, belief, rewards = _tied()
    solved = [BeetleSolver(belief.posterior, rewards, discount=0.95, max_degree=6, num_points=8,
                           num_iterations=3, points_per_batch=n, seed=0).solve() for n in (1, 7, 64)]
    counts = [torch.zeros(1, 2), torch.tensor([[3.0, 1.0]]), torch.tensor([[0.0, 5.0]])]
    for s in range(5):
        for c in counts:
            (v1, a1), (v7, a7), (v64, a64) = (x.value(s, c) for x in solved)
            assert a1 == a7 == a64 and v7 == pytest.approx(v1, rel=1e-9) and v64 == pytest.approx(v1, rel=1e-9)
    with pytest.raises(ValueError, match="points_per_batch must be a positive integer"):
        BeetleSolver(belief.posterior, rewards, points_per_batch=0)


def test_beetle_policy_acts_in_a_batched_env_and_validates():
    prior, belief, rewards = _tied()
    env = TransformedEnv(TabularBAMDPEnv(prior, 4, seed=0), belief)
    solver = BeetleSolver(belief.posterior, rewards, num_points=20, num_iterations=5, seed=0)
    td = env.rollout(10, BeetlePolicy(solver, belief))  # solved at the first step
    assert solver.solved and td["action"].shape == (4, 10)
    with pytest.raises(ValueError, match="max_degree must be a positive integer"):
        BeetleSolver(belief.posterior, rewards, max_degree=0)
    full = DirichletBelief.from_prior(chain(prior="full"))
    with pytest.raises(ValueError, match="too many"):
        BeetleSolver(full.posterior, known_rewards(chain(prior="full"), full))
