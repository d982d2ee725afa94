"""BFS3: sparse-sampling bounds against the exact Bayes-adaptive value, and the reference's choices."""
import pytest
import torch
from torchrl.envs import TransformedEnv

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning.bayes_adaptive import ExactBayesAdaptivePlanner
from brl_torchrl.policies import BFS3Policy, known_rewards

GAMMA = 0.95


def _setup():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 3, seed=0), belief)
    return env, belief, known_rewards(prior, belief)


def _value_range(rewards):
    return rewards.min().item() / (1 - GAMMA), rewards.max().item() / (1 - GAMMA)


def test_bounds_bracket_the_exact_bayes_adaptive_value_with_open_leaves():
    # D = 3 transitions below the root draws: the value lies within the exact (D + 1)-step
    # Bayes-adaptive value (the belief updated along every path) plus gamma^(D+1) [V_min, V_max];
    # the leaves stay open, so the bounds never meet
    _, belief, rewards = _setup()
    counts = torch.tensor([[[3.0, 1.0]]])
    D = 3
    planner = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=GAMMA)
    exact = planner.q_values(2, D + 1, counts=counts[0])
    policy = BFS3Policy(belief, rewards=rewards, depth=D, branching=400, budget=400 * 60, seed=0)
    lower, upper = policy.bounds(torch.tensor([2]), counts)
    v_min, v_max = _value_range(rewards[belief.posterior.valid])
    tail = GAMMA ** (D + 1)
    assert int(upper.argmax()) == int(exact.argmax())
    assert (upper - lower >= tail * (v_max - v_min) * (1 - 1e-9)).all()  # the open leaves
    assert (upper - lower <= 1.15 * tail * (v_max - v_min)).all()  # the rest mostly resolved
    # sparse sampling with C = 400 draws per node: within a few per cent of valid bounds
    assert (lower[0] <= 1.03 * (exact + tail * v_min)).all()
    assert (upper[0] >= 0.97 * (exact + tail * v_max)).all()
    assert (lower[0] >= 0.8 * (exact + tail * v_min)).all()


def test_bounds_approach_the_exact_d_step_value_as_the_branching_grows():
    # gamma = 1: the bounds of the D-step problem close at the leaves, and meet at the exact
    # (D + 1)-step Bayes-adaptive values as C grows
    _, belief, rewards = _setup()
    counts = torch.tensor([[[3.0, 1.0]]])
    D = 2
    exact = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=1.0).q_values(2, D + 1, counts=counts[0])
    errs = []
    for C in (2, 32, 512):
        policy = BFS3Policy(belief, rewards=rewards, discount=1.0, depth=D, branching=C, budget=C * 30, seed=1)
        lower, upper = policy.bounds(torch.tensor([2, 2, 2, 2]), counts.expand(4, -1, -1))
        errs.append((lower - exact).abs().mean().item())
    assert errs[2] < errs[0] and errs[2] < 0.03 * exact.abs().max().item()


def test_gamma_one_uses_the_d_step_problem_and_its_bounds_meet():
    _, belief, rewards = _setup()
    counts = torch.tensor([[[3.0, 1.0]]])
    D = 2
    exact = ExactBayesAdaptivePlanner(belief.posterior, rewards, discount=1.0).q_values(2, D + 1, counts=counts[0])
    policy = BFS3Policy(belief, rewards=rewards, discount=1.0, depth=D, branching=400, budget=400 * 60, seed=0)
    lower, upper = policy.bounds(torch.tensor([2]), counts)
    best = int(upper.argmax())
    assert best == int(exact.argmax())
    assert upper[0, best].item() == pytest.approx(lower[0, best].item())
    assert lower[0, best].item() == pytest.approx(exact[best].item(), rel=0.03)


def test_the_real_action_maximises_the_upper_bound():
    env, belief, rewards = _setup()
    policy = BFS3Policy(belief, rewards=rewards, budget=20, seed=0)
    # lower and upper bounds disagree on the best action: the reference acts on the upper bound
    lower = torch.tensor([[1.0, 0.0]]).expand(3, -1)
    upper = torch.tensor([[2.0, 3.0]]).expand(3, -1)
    policy.bounds = lambda root, counts: (lower, upper)
    td = policy(env.reset())
    actions = td["action"].argmax(-1) if td["action"].dim() > 1 else td["action"]
    assert actions.tolist() == [1, 1, 1]


def test_ties_at_the_root_are_broken_at_random():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 16, seed=0), belief)
    zero = torch.zeros_like(known_rewards(prior, belief))  # every action is worth 0: a tie everywhere
    policy = BFS3Policy(belief, rewards=zero, depth=3, branching=2, budget=4, seed=0)
    td = policy(env.reset())
    a = td["action"].argmax(-1) if td["action"].dim() > 1 else td["action"]
    assert 0 < int(a.sum()) < 16


def test_numba_search_leaves_torch_thread_count_alone():
    # numba's OpenMP layer resets the OpenMP thread count torch shares; left so, later torch ops
    # oversubscribe the cores
    _, belief, rewards = _setup()
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        BFS3Policy(belief, rewards=rewards, depth=3, branching=2, budget=8, seed=0).bounds(
            torch.tensor([0, 1]), torch.tensor([[[3.0, 1.0]]]).expand(2, -1, -1))
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_bfs3_plays_in_a_batched_env_and_validates():
    env, belief, rewards = _setup()
    td = env.rollout(5, BFS3Policy(belief, rewards=rewards, budget=20, seed=0))
    assert td["action"].shape[:2] == (3, 5)
    for kw, match in ((dict(depth=0), "depth must be a positive integer"),
                      (dict(branching=-1), "branching must be a positive integer"),
                      (dict(budget=1.5), "budget must be a positive integer")):
        with pytest.raises(ValueError, match=match):
            BFS3Policy(belief, rewards=rewards, **kw)
