"""The exact planners refuse the inputs they would answer wrongly (a policy that is not a policy, a
stopping threshold or start that cannot mean anything, a discount they cannot apply, a criterion
the MDP does not fit), where the input enters, with an error naming the argument."""
import math

import numpy as np
import pytest
import torch

from brl_torchrl.planning import (
    TabularMDP,
    average_reward,
    evaluate_policy_finite_horizon,
    finite_horizon,
    policy_evaluation,
    policy_iteration,
    q_values,
    value_iteration,
)

F64 = torch.float64


def _mdp(**kw):
    P = torch.tensor([[[0.9, 0.1], [0.1, 0.9]], [[0.9, 0.1], [0.1, 0.9]]], dtype=F64)
    r = torch.tensor([[0.0, 1.0], [1.0, 0.0]], dtype=F64)
    return TabularMDP(P, r, discount=0.9, **kw)


def _random_mdp(terminal=None, seed=1, S=3, A=2):
    rng = np.random.default_rng(seed)
    P = torch.tensor(rng.dirichlet(np.ones(S), size=(S, A)))
    r = torch.tensor(rng.normal(size=(S, A)))
    return TabularMDP(P, r, terminal=terminal)


# ------------------------------------------------------------------------------- 1. policies
@pytest.mark.parametrize("evaluate", [
    lambda m, pi: policy_evaluation(m, pi),
    lambda m, pi: evaluate_policy_finite_horizon(m, pi, 3),
], ids=["policy_evaluation", "evaluate_policy_finite_horizon"])
@pytest.mark.parametrize("policy, match", [
    (torch.full((2, 2), 0.25, dtype=F64), "sums to 0.5"),
    (torch.ones(2, 2, dtype=F64), "sums to 2"),
    (torch.tensor([[1.5, -0.5], [0.5, 0.5]], dtype=F64), "negative"),
    (torch.tensor([[math.nan, 1.0], [0.5, 0.5]], dtype=F64), "finite"),
    (torch.full((2, 3), 1 / 3, dtype=F64), r"\[\.\.\., 2, 2\]"),
    (torch.tensor([True, False]), "bool"),
    (torch.tensor([0.0, 1.0]), r"stochastic policy must have shape \[\.\.\., 2, 2\]"),
    (torch.tensor([0, 5]), r"action 5 .*not an action in \[0, 2\)"),
    (torch.tensor([0, -1], dtype=torch.int8), r"action -1 .*not an action in \[0, 2\)"),
    (torch.tensor([0, 1, 1]), r"deterministic policy must have shape \[\.\.\., 2\]"),
    (torch.ones(2, 2, dtype=torch.complex128) / 2, "complex"),
])
def test_a_policy_that_is_not_a_policy_is_refused(evaluate, policy, match):
    with pytest.raises(ValueError, match="policy") as err:
        evaluate(_mdp(), policy)
    assert err.match(match)


def test_every_integer_dtype_is_a_deterministic_policy_and_valid_stochastic_ones_still_work():
    m = _mdp()
    ref = policy_evaluation(m, torch.tensor([0, 1]))
    for dtype in (torch.int8, torch.int16, torch.int32, torch.uint8):
        torch.testing.assert_close(policy_evaluation(m, torch.tensor([0, 1], dtype=dtype)), ref)
        torch.testing.assert_close(evaluate_policy_finite_horizon(m, torch.tensor([0, 1], dtype=dtype), 4),
                                   evaluate_policy_finite_horizon(m, torch.tensor([0, 1]), 4))
    one_hot = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    torch.testing.assert_close(policy_evaluation(m, one_hot), ref)
    torch.testing.assert_close(policy_evaluation(m, torch.full((2, 2), 0.5, dtype=F64)),
                               torch.full((2,), 5.0, dtype=F64))
    # a batch of policies on one MDP broadcasts as before
    assert policy_evaluation(m, torch.tensor([[0, 1], [1, 0]])).shape == (2, 2)


def test_policy_iteration_refuses_an_initial_policy_out_of_range():
    m = _mdp()
    for bad, match in ((torch.tensor([0, 7]), "action 7"), (torch.tensor([0, -1]), "action -1"),
                       (torch.tensor([0.0, 1.9]), "integer")):
        with pytest.raises(ValueError, match="initial_policy") as err:
            policy_iteration(m, initial_policy=bad)
        assert err.match(match)
    assert policy_iteration(m, initial_policy=torch.tensor([0, 1])).converged.all()


# ------------------------------------------------------------------------------- 2. terminal states
@pytest.mark.parametrize("deterministic", [True, False])
def test_finite_horizon_policy_values_are_zero_at_terminal_states(deterministic):
    S, A, H = 3, 2, 4
    term = torch.tensor([False, False, True])
    m = _random_mdp(terminal=term)
    rng = np.random.default_rng(2)
    pol = torch.zeros(S, dtype=torch.long) if deterministic else torch.tensor(rng.dirichlet(np.ones(A), size=S))
    pi = torch.nn.functional.one_hot(pol, A).to(F64) if deterministic else pol
    v = torch.zeros(S, dtype=F64)  # an independent backward recursion
    for _ in range(H):
        v = (pi * (m.rewards + m.transitions @ v)).sum(-1)
        v[term] = 0
    got = evaluate_policy_finite_horizon(m, pol, H)
    assert got[2].item() == 0.0
    torch.testing.assert_close(got, v)
    # consistent with finite_horizon for a one-action MDP, and with the other solvers at terminal states
    one = TabularMDP(m.transitions[:, :1], m.rewards[:, :1], terminal=term)
    torch.testing.assert_close(evaluate_policy_finite_horizon(one, torch.zeros(S, dtype=torch.long), H),
                               finite_horizon(one, H).values[0])
    assert q_values(m, got)[2].abs().max().item() == 0.0


# --------------------------------------------------------------------------- 3. value iteration / finite horizon
@pytest.mark.parametrize("bad", [math.inf, True, False, math.nan, -1.0, "1e-6"])
def test_value_iteration_refuses_an_epsilon_that_means_nothing(bad):
    with pytest.raises(ValueError, match="epsilon must be a positive finite number"):
        value_iteration(_mdp(), epsilon=bad)


@pytest.mark.parametrize("bad", [math.inf, True])
def test_average_reward_refuses_an_epsilon_that_means_nothing(bad):
    with pytest.raises(ValueError, match="epsilon must be a positive finite number"):
        average_reward(_mdp(), epsilon=bad)


@pytest.mark.parametrize("solver", [value_iteration, policy_iteration])
@pytest.mark.parametrize("bad, match", [
    (torch.tensor([math.nan, 0.0]), "finite"),
    (torch.tensor([math.inf, 0.0]), "finite"),
    (torch.zeros(3), r"shape \(3,\).*\[\.\.\., 2\]"),
    (torch.tensor([True, False]), "real"),
])
def test_initial_values_are_checked_up_front(solver, bad, match):
    with pytest.raises(ValueError, match="initial_values") as err:
        solver(_mdp(), initial_values=bad)
    assert err.match(match)


def test_initial_values_as_a_list_work():
    ref = value_iteration(_mdp(), stop="sup", epsilon=1e-9).values
    torch.testing.assert_close(value_iteration(_mdp(), stop="sup", epsilon=1e-9, initial_values=[1.0, 2.0]).values,
                               ref, atol=1e-8, rtol=0)


@pytest.mark.parametrize("bad", [True, math.nan, 1.5, "0.9"])
def test_finite_horizon_refuses_a_bad_discount(bad):
    with pytest.raises(ValueError, match="discount"):
        finite_horizon(_mdp(), 3, discount=bad)


def test_finite_horizon_applies_a_per_mdp_discount():
    P = torch.stack([_mdp().transitions] * 2)
    r = torch.stack([_mdp().rewards] * 2)
    batch = TabularMDP(P, r, terminal=torch.tensor([False, True]))
    gammas = torch.tensor([0.5, 0.9])
    res = finite_horizon(batch, 5, discount=gammas, return_q=True)
    for i, g in enumerate(gammas.tolist()):
        one = finite_horizon(batch[i], 5, discount=g, return_q=True)
        torch.testing.assert_close(res.values[i], one.values)
        torch.testing.assert_close(res.q_values[i], one.q_values)
        assert torch.equal(res.policy[i], one.policy)
    with pytest.raises(ValueError, match=r"discount has shape \(2,\).*batch shape \(\)"):
        finite_horizon(_mdp(), 3, discount=torch.tensor([0.5, 0.9]))
    with pytest.raises(ValueError, match=r"discount has shape \(3,\).*batch shape \(2,\)"):
        finite_horizon(batch, 3, discount=torch.tensor([0.5, 0.9, 0.1]))


# ------------------------------------------------------------------------------- 4. average reward
def test_average_reward_refuses_terminal_states():
    m = _mdp(terminal=torch.tensor([False, True]))
    with pytest.raises(ValueError, match=r"average_reward: .*terminal state.*\(state 1\)"):
        average_reward(m)
    assert average_reward(_mdp()).gain.item() == pytest.approx(1.0)
