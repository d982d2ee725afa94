"""Validation of TabularMDP / SparseTabularMDP inputs and of the iterative solvers' stopping."""
import math

import pytest
import torch

from brl_torchrl.planning import SparseTabularMDP, TabularMDP, average_reward, value_iteration
from brl_torchrl.planning.solvers import ConvergenceError


def _two_state(**kw):
    P = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]])
    r = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    return TabularMDP(P, r, **kw)


@pytest.mark.parametrize("bad", ["0.9", math.nan, math.inf, -0.1, 1.5])
def test_dense_discount_refused(bad):
    with pytest.raises(ValueError, match="discount"):
        _two_state(discount=bad)


@pytest.mark.parametrize("bad", ["0.9", math.nan, 2.0])
def test_sparse_discount_refused(bad):
    succ = torch.tensor([[[0], [1]], [[1], [1]]])
    with pytest.raises(ValueError, match="discount"):
        SparseTabularMDP(succ, torch.ones(2, 2, 1), torch.zeros(2, 2), discount=bad)


def test_discount_assignment_is_validated():
    mdp = _two_state(discount=0.9)
    with pytest.raises(ValueError, match="discount"):
        mdp.discount = 1.5
    with pytest.raises(ValueError, match="discount"):
        mdp.discount = "x"
    assert mdp.discount == 0.9
    mdp.discount = 0.95  # a valid assignment (recipes/planning does this) still works
    assert value_iteration(mdp, stop="sup", epsilon=1e-9).values[1].item() == pytest.approx(20.0)


def test_batched_discount_must_match_batch():
    P = torch.eye(2).expand(3, 2, 2, 2).clone()  # batch 3, S=2, A=2
    r = torch.rand(3, 2, 2)
    ok = TabularMDP(P, r, discount=torch.tensor([0.5, 0.9, 0.95]))
    vi = value_iteration(ok, stop="sup", epsilon=1e-9)
    assert vi.values.shape == (3, 2)
    TabularMDP(P, r, discount=torch.tensor(0.9))  # scalar tensor: fine
    TabularMDP(P, r, discount=torch.tensor([0.9]))  # broadcasts
    with pytest.raises(ValueError, match="discount.*shape"):
        TabularMDP(P, r, discount=torch.tensor([0.5, 0.9]))
    with pytest.raises(ValueError, match="discount.*shape"):
        _two_state(discount=torch.tensor([0.5, 0.9]))  # unbatched MDP
    with pytest.raises(ValueError, match="discount"):
        TabularMDP(P, r, discount=torch.tensor([0.5, 1.2, 0.9]))


def test_batch_size_mismatch_refused():
    P = torch.eye(2).expand(3, 2, 2, 2).clone()
    with pytest.raises(ValueError, match="rewards"):
        TabularMDP(P, torch.rand(4, 2, 2))
    with pytest.raises(ValueError, match="initial"):
        TabularMDP(P, torch.rand(3, 2, 2), initial=torch.full((4, 2), 0.5))
    with pytest.raises(ValueError, match="terminal"):
        TabularMDP(P, torch.rand(3, 2, 2), terminal=torch.zeros(4, 2, dtype=torch.bool))
    succ = torch.zeros(3, 2, 2, 1, dtype=torch.long)
    with pytest.raises(ValueError, match="rewards"):
        SparseTabularMDP(succ, torch.ones(3, 2, 2, 1), torch.rand(5, 2, 2))
    with pytest.raises(ValueError, match="successors"):
        SparseTabularMDP(torch.zeros(4, 2, 2, 1, dtype=torch.long), torch.ones(3, 2, 2, 1), torch.rand(3, 2, 2))


def test_row_sum_tolerance_does_not_grow_with_states():
    S = 2000
    succ = torch.zeros(S, 1, 2, dtype=torch.long)
    succ[..., 1] = 1
    probs = torch.zeros(S, 1, 2, dtype=torch.float64)
    probs[..., 0] = 1.0
    probs[17, 0] = torch.tensor([0.5, 0.5019])
    with pytest.raises(ValueError, match=r"s=17, a=0.*1\.0019"):
        SparseTabularMDP(succ, probs, torch.zeros(S, 1))
    with pytest.raises(ValueError, match=r"batch index \(1,\).*s=17, a=0"):
        SparseTabularMDP(succ, torch.stack([torch.ones(S, 1, 2) / 2, probs]), torch.zeros(S, 1))
    # dense at S = 2000, one action: 32 MB
    P = torch.zeros(S, 1, S, dtype=torch.float64)
    P[:, 0, 0] = 1.0
    P[5, 0, 1] = 0.0019
    with pytest.raises(ValueError, match=r"s=5, a=0"):
        TabularMDP(P, torch.zeros(S, 1))
    # float32 rounding of a proper distribution is still accepted
    p32 = torch.full((3, 1, 3), 1 / 3, dtype=torch.float32)
    TabularMDP(p32, torch.zeros(3, 1), dtype=torch.float32)


def test_epsilon_below_float64_resolution_refused():
    mdp = _two_state(discount=0.99)
    with pytest.raises(ValueError, match=r"epsilon.*smallest allowed"):
        value_iteration(mdp, stop="sup", epsilon=1e-16)
    value_iteration(mdp, stop="sup", epsilon=1e-9)
    with pytest.raises(ValueError, match=r"epsilon.*smallest allowed"):
        average_reward(mdp, epsilon=1e-18)


def test_sweep_cap_raises_unless_warn():
    mdp = _two_state(discount=0.999)
    with pytest.raises(ConvergenceError, match=r"value_iteration.*3 sweeps.*remaining"):
        value_iteration(mdp, stop="sup", epsilon=1e-6, max_iterations=3)
    assert issubclass(ConvergenceError, RuntimeError)
    res = value_iteration(mdp, stop="sup", epsilon=1e-6, max_iterations=3, on_cap="warn")
    assert not bool(res.converged.all())
    with pytest.raises(ValueError, match="on_cap"):
        value_iteration(mdp, on_cap="ignore")
    # a periodic 2-cycle with tiny aperiodicity does not converge in 2 sweeps
    P = torch.tensor([[[0.0, 1.0]], [[1.0, 0.0]]])
    cyc = TabularMDP(P, torch.tensor([[1.0], [0.0]]))
    with pytest.raises(ConvergenceError, match=r"average_reward.*2 sweeps"):
        average_reward(cyc, aperiodicity=0.01, max_iterations=2)
    res = average_reward(cyc, aperiodicity=0.01, max_iterations=2, on_cap="warn")
    assert not bool(res.converged.all())
