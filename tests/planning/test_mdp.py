"""Validation and the shared interface of the dense and sparse MDP forms."""
import pytest
import torch

from brl_envs.domains import chain, dearden_maze, random_dirichlet_mdp
from brl_torchrl.planning import SparseTabularMDP, TabularMDP, value_iteration


def _two_state():
    P = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]])
    r = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    return P, r


def test_row_not_summing_to_one_names_state_action():
    P, r = _two_state()
    P[1, 0] = torch.tensor([0.5, 0.4])
    with pytest.raises(ValueError, match=r"\(s=1, a=0\).*sums to 0.9"):
        TabularMDP(P, r)


def test_row_error_names_batch_index():
    P, r = _two_state()
    P = P.expand(3, 2, 2, 2).clone()
    P[2, 0, 1] = torch.tensor([0.7, 0.7])
    with pytest.raises(ValueError, match=r"batch index \(2,\), \(s=0, a=1\)"):
        TabularMDP(P, r)


def test_negative_and_nan_entries_are_rejected():
    P, r = _two_state()
    P[0, 0] = torch.tensor([1.5, -0.5])
    with pytest.raises(ValueError, match="transitions has a negative entry"):
        TabularMDP(P, r)
    P, r = _two_state()
    r[0, 1] = float("nan")
    with pytest.raises(ValueError, match="rewards contains NaN at index"):
        TabularMDP(P, r)


def test_mismatched_shapes_are_rejected():
    P, _ = _two_state()
    with pytest.raises(ValueError, match="rewards must have shape"):
        TabularMDP(P, torch.zeros(3, 2))
    with pytest.raises(ValueError, match=r"transitions must have shape \[..., S, A, S\]"):
        TabularMDP(torch.ones(2, 2, 3) / 3, torch.zeros(2, 2))
    with pytest.raises(ValueError, match="terminal has shape"):
        TabularMDP(P, torch.zeros(2, 2), terminal=torch.zeros(3, dtype=torch.bool))
    with pytest.raises(ValueError, match="discount must lie in"):
        TabularMDP(P, torch.zeros(2, 2), discount=1.5)


def test_sparse_validation():
    succ = torch.tensor([[[0], [2]], [[1], [1]]])
    with pytest.raises(ValueError, match="successors: entry 2"):
        SparseTabularMDP(succ, torch.ones(2, 2, 1), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="probs: the next-state distribution"):
        SparseTabularMDP(torch.zeros(2, 2, 1, dtype=torch.long), torch.full((2, 2, 1), 0.5),
                         torch.zeros(2, 2))


def test_float64_by_default():
    P, r = _two_state()
    assert TabularMDP(P.float(), r.float()).dtype == torch.float64


@pytest.mark.parametrize("prior", [chain(), dearden_maze()], ids=["chain", "maze"])
def test_sparse_and_dense_forms_agree(prior):
    sparse = prior.true_mdp(discount=0.95)
    dense = sparse.to_dense()
    dense.validate()
    v = torch.randn(sparse.num_states, dtype=torch.float64)
    torch.testing.assert_close(sparse.expected_next(v), dense.expected_next(v))
    torch.testing.assert_close(sparse.expected_rewards(), dense.expected_rewards())
    vs = value_iteration(sparse, stop="sup", epsilon=1e-10).values
    vd = value_iteration(dense, stop="sup", epsilon=1e-10).values
    torch.testing.assert_close(vs, vd)


def test_batched_sparse_with_per_task_successors():
    prior = random_dirichlet_mdp()
    task = prior.sample(4, torch.Generator().manual_seed(0))
    mdp = prior.mdp(task, discount=0.9)
    dense = mdp.to_dense()
    v = torch.randn(4, 10, dtype=torch.float64)
    torch.testing.assert_close(mdp.expected_next(v), dense.expected_next(v))
