"""DirichletMDPPrior validates its inputs without a true_theta."""
import math

import pytest
import torch

from brl_envs.domains import bernoulli_bandit, random_dirichlet_mdp, varibad_gridworld
from brl_torchrl.priors import BetaRewards, DirichletMDPPrior, GoalPrior


def _prior(**kw):
    # S = 2, A = 1, K = 2; (0, 0) is learned (group 0), (1, 0) is known
    args = dict(
        successors=torch.tensor([[[0, 1]], [[0, 1]]]),
        group=torch.tensor([[0], [-1]]),
        alpha=torch.tensor([[1.0, 1.0]]),
        rewards=torch.zeros(2, 1, 2),
        known_probs=torch.tensor([[[0.0, 0.0]], [[0.3, 0.7]]]),
    )
    args.update(kw)
    return DirichletMDPPrior(**args)


def test_valid_prior_constructs():
    p = _prior()
    assert p.sample(2)["probs"].shape == (2, 2, 1, 2)


@pytest.mark.parametrize("bad", [math.inf, math.nan])
def test_alpha_must_be_finite(bad):
    with pytest.raises(ValueError, match="alpha"):
        _prior(alpha=torch.tensor([[1.0, bad]]))


def test_known_rows_must_sum_to_one():
    with pytest.raises(ValueError, match=r"known_probs.*s=1, a=0.*0\.4"):
        _prior(known_probs=torch.tensor([[[0.0, 0.0]], [[0.1, 0.3]]]))
    with pytest.raises(ValueError, match="known_probs"):
        _prior(known_probs=torch.tensor([[[0.0, 0.0]], [[-0.5, 1.5]]]))
    with pytest.raises(ValueError, match="known_probs"):
        _prior(known_probs=torch.zeros(3, 1, 2))


def test_successors_must_be_states():
    with pytest.raises(ValueError, match=r"successors.*7.*\[0, 2\)"):
        _prior(successors=torch.tensor([[[0, 1]], [[0, 7]]]))


@pytest.mark.parametrize("bad", [1.5, -0.1, math.nan, "0.9"])
def test_discount_in_unit_interval(bad):
    with pytest.raises(ValueError, match="discount"):
        _prior(discount=bad)


def test_initial_validated():
    with pytest.raises(ValueError, match="initial"):
        _prior(initial=5)
    with pytest.raises(ValueError, match="initial"):
        _prior(initial=-1)
    with pytest.raises(ValueError, match=r"initial.*sum"):
        _prior(initial=torch.tensor([1.0, 2.0]))
    with pytest.raises(ValueError, match="initial"):
        _prior(initial=torch.tensor([1.0, 0.0, 0.0]))
    assert _prior(initial=torch.tensor([0.25, 0.75])).initial.tolist() == [0.25, 0.75]
    assert _prior(initial=1).initial.tolist() == [0.0, 1.0]


@pytest.mark.parametrize(("build", "match"), [
    # a NaN or infinite reward-prior parameter draws NaN rewards (a Bernoulli env would pay 0 for ever)
    (lambda: bernoulli_bandit(alpha=math.inf),
     "BetaRewards: alpha must be finite and > 0"),
    (lambda: BetaRewards(math.nan, 1.0),
     "BetaRewards: alpha must be finite and > 0"),
    (lambda: random_dirichlet_mdp(reward_mu0=math.nan),
     "NormalGammaRewards: mu0 must be finite"),
    (lambda: random_dirichlet_mdp(reward_lam=math.inf),
     "NormalGammaRewards: lam must be finite and > 0"),
    (lambda: random_dirichlet_mdp(reward_a=math.inf),
     "NormalGammaRewards: a must be finite and > 0"),
    (lambda: random_dirichlet_mdp(num_actions=0),
     "random_dirichlet_mdp: num_actions must be a positive integer, got 0"),
    (lambda: random_dirichlet_mdp(num_states=0),
     "random_dirichlet_mdp: num_states must be a positive integer, got 0"),
    (lambda: random_dirichlet_mdp(concentration=math.nan),
     "random_dirichlet_mdp: concentration must be a finite number > 0"),
])
def test_reward_priors_and_random_mdp_sizes_are_checked(build, match):
    with pytest.raises(ValueError, match=match):
        build()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"initial": -1}, r"initial: start state -1 is not a state in \[0, 25\)"),  # wrapped to state 24
    ({"initial": 1.5}, "GoalPrior: initial must be a start state index"),
    ({"discount": 5.0}, r"discount must lie in \[0, 1\], got 5.0"),
    ({"discount": math.nan}, r"discount must lie in \[0, 1\]"),
    ({"goal_reward": math.nan}, "GoalPrior: goal_reward must be a finite number"),
    ({"goal_reward": -0.1, "step_reward": -0.1}, "goal_reward and step_reward must differ"),
])
def test_goal_prior_checks_its_arguments(kwargs, match):
    g = varibad_gridworld()
    with pytest.raises(ValueError, match=match):
        GoalPrior(g.successors, g.goal_cells.tolist(), **kwargs)
