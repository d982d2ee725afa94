"""UCRL2's extended value iteration and the exploration-function value iteration: exact values where
they are known, and a sweep cap that is an error (or, when asked, a logged best effort), never silent."""
from __future__ import annotations

import logging

import pytest
import torch

from brl_envs.domains import chain
from brl_torchrl.planning import (
    ConvergenceError,
    exploration_value_iteration,
    extended_value_iteration,
    value_iteration,
)

F64 = torch.float64


def _two_state(radius: float):
    succ = torch.tensor([[[0, 1]], [[1, 0]]])
    valid = torch.ones(2, 1, 2, dtype=torch.bool)
    p = torch.full((1, 2, 1, 2), 0.5, dtype=F64)
    r = torch.tensor([[[0.0], [1.0]]], dtype=F64)
    return succ, valid, p, r, torch.full((1, 2, 1), radius, dtype=F64)


def test_extended_value_iteration_without_slack_is_the_plain_model():
    """Radius 0: the optimistic model is p̂ itself; the two-state chain that swaps w.p. 1/2 has bias
    difference 1 (exact: V(1) − V(0) = r(1) − r(0) = 1 for the symmetric swap)."""
    succ, valid, p, r, radius = _two_state(0.0)
    q = extended_value_iteration(succ, valid, p, r, radius * 0, torch.tensor([1e-9]))
    assert float(q[0, 1, 0] - q[0, 0, 0]) == pytest.approx(1.0, abs=1e-8)


def test_extended_value_iteration_cap_is_an_error_unless_asked(caplog):
    succ, valid, p, r, radius = _two_state(1.0)
    with pytest.raises(ConvergenceError, match=r"extended_value_iteration: 1 of 1 MDP\(s\) did not converge "
                                               r"in max_iterations=1 sweeps"):
        extended_value_iteration(succ, valid, p, r, radius, torch.tensor([1e-12]), max_iterations=1)
    with caplog.at_level(logging.WARNING):
        q = extended_value_iteration(succ, valid, p, r, radius, torch.tensor([1e-12]), max_iterations=1,
                                     on_cap="warn")
    assert q.shape == (1, 2, 1) and "did not converge" in caplog.text
    with pytest.raises(ValueError, match="on_cap must be one of"):
        extended_value_iteration(succ, valid, p, r, radius, torch.tensor([1e-6]), on_cap="ignore")


def test_exploration_value_iteration_with_nothing_optimistic_is_value_iteration():
    mdp = chain().true_mdp(discount=0.95)
    q, v = exploration_value_iteration(mdp, torch.zeros(5, 2, dtype=torch.bool), 0.0, epsilon=1e-10)
    assert float(v[0]) == pytest.approx(61.379, abs=5e-4)  # V*(s0) of Chain at γ = 0.95
    assert torch.allclose(v, value_iteration(mdp, stop="sup", epsilon=1e-10).values, atol=1e-6)


def test_exploration_value_iteration_cap_is_an_error_unless_asked(caplog):
    mdp = chain().true_mdp(discount=0.95)
    none = torch.zeros(5, 2, dtype=torch.bool)
    with pytest.raises(ConvergenceError, match="exploration_value_iteration: 1 of 1 MDP"):
        exploration_value_iteration(mdp, none, 0.0, epsilon=1e-9, max_iterations=3)
    with caplog.at_level(logging.WARNING):
        exploration_value_iteration(mdp, none, 0.0, epsilon=1e-9, max_iterations=3, on_cap="warn")
    assert "did not converge in max_iterations=3 sweeps" in caplog.text


def test_exploration_value_iteration_where_everything_is_optimistic_is_r_plus():
    # Q⁺ = R⁺ on every pair: V⁺ = R⁺ exactly (the span rule's midpoint must not extrapolate a
    # constant that no transition carries)
    mdp = chain().true_mdp(discount=0.9)
    q, v = exploration_value_iteration(mdp, torch.ones(5, 2, dtype=torch.bool), 30.0, epsilon=1e-9)
    torch.testing.assert_close(v, torch.full((5,), 30.0, dtype=F64), rtol=0, atol=1e-9)
    torch.testing.assert_close(q, torch.full((5, 2), 30.0, dtype=F64), rtol=0, atol=1e-9)


@pytest.mark.parametrize("pairs", [[(4, 0)], [(0, 1), (2, 0)], [(1, 0), (1, 1), (3, 1)]])
def test_exploration_value_iteration_reaches_the_fixed_point(pairs):
    # the fixed point of Q = where(optimistic, R⁺, r̄ + γ P V) by 3000 plain sweeps (γ^3000 ≈ 0)
    mdp = chain().true_mdp(discount=0.95)
    opt = torch.zeros(5, 2, dtype=torch.bool)
    for s, a in pairs:
        opt[s, a] = True
    r_bar, ref = mdp.expected_rewards(), torch.zeros(5, dtype=F64)
    for _ in range(3000):
        ref = torch.where(opt, 80.0, r_bar + 0.95 * mdp.expected_next(ref)).max(-1).values
    q, v = exploration_value_iteration(mdp, opt, 80.0, epsilon=1e-8)
    torch.testing.assert_close(v, ref, rtol=0, atol=1e-8)


def test_extended_value_iteration_docstring_example_says_what_it_computes():
    """radius 1 puts radius/2 = 1/2 on top of p̂ = 1/2: the optimistic model moves to state 1 w.p. 1 from both
    states, so Q = [1, 2] (a comment that said 3/4 described radius 1/2)."""
    succ, valid, p, r, radius = _two_state(1.0)
    q = extended_value_iteration(succ, valid, p, r, radius, torch.tensor([1e-6]))
    assert q[0, :, 0].tolist() == pytest.approx([1.0, 2.0], abs=1e-6)
    q_half = extended_value_iteration(succ, valid, p, r, radius / 2, torch.tensor([1e-6]))
    assert float(q_half[0, 0, 0]) == pytest.approx(0.75, abs=1e-6)
    doc = extended_value_iteration.__doc__
    assert "3/4" not in doc and "w.p. 1" in doc
