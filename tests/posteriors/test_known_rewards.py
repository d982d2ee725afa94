"""Known rewards laid out on a belief whose successors the prior does not have: a reward of (s, a) is paid
whatever successor a sampled model draws (Double-loop's loop ends, the grids' goal), never a silent 0."""
from __future__ import annotations

import pytest
import torch
from brl_envs.domains import double_loop, grid5

from brl_torchrl.beliefs import DirichletBelief, TransitionTying
from brl_torchrl.planning import value_iteration
from brl_torchrl.posteriors import DirichletPosterior


def _full(prior):
    return DirichletPosterior(TransitionTying.full(prior.num_states, prior.num_actions), prior_counts=1.0,
                              terminal=prior.terminal)


def _sa_rewards(prior):
    """The (s, a) reward of a prior whose rewards do not depend on the successor (max over its row)."""
    return prior.rewards.amax(-1)


@pytest.mark.parametrize("make", [double_loop, grid5])
def test_full_belief_pays_each_state_action_reward_on_every_successor(make):
    prior = make()
    post = _full(prior)
    r = post.known_rewards(prior)  # [S, A, S]: the full belief's successors are every state
    expected = _sa_rewards(prior).unsqueeze(-1).expand_as(r)
    assert torch.equal(r, expected.to(r.dtype))
    # Double-loop: state 4 pays 1 and state 8 pays 2, whatever the successor
    if make is double_loop:
        assert (r[4, :, :] == prior.rewards[4].amax(-1, keepdim=True)).all()
        assert r[8].max() == 2.0 and (r[8].amin(-1) == r[8].amax(-1)).all()


def test_the_true_model_planned_on_the_full_belief_layout_keeps_its_optimal_value():
    """V*(s0) of Double-loop at γ 0.95 (7.201, exact) is unchanged when the true model is written on the
    full belief's successor layout with the known rewards — the layout must not lose a reward."""
    prior = double_loop()
    post = _full(prior)
    true = prior.true_mdp(discount=0.95)
    S = prior.num_states
    dense = torch.zeros(S, 2, S, dtype=torch.float64)
    dense.scatter_add_(-1, true.successors, true.probs)
    from brl_torchrl.planning import SparseTabularMDP

    mdp = SparseTabularMDP(post.successors, dense.gather(-1, post.successors), post.known_rewards(prior),
                           discount=0.95, initial=prior.initial)
    value = float(value_iteration(mdp, stop="sup", epsilon=1e-10).value_from_start(mdp))
    assert value == pytest.approx(7.201, abs=5e-4)


def test_rewards_that_depend_on_the_successor_are_refused_where_the_prior_says_nothing():
    """(s, a, s') rewards that differ across s', on a belief allowing successors the prior lacks: no guess."""
    from brl_torchrl.priors import DirichletMDPPrior

    succ = torch.tensor([[[0, 1]], [[0, 1]]])
    rewards = torch.tensor([[[0.0, 1.0]], [[0.0, 0.0]]], dtype=torch.float64)
    prior = DirichletMDPPrior(succ, group=torch.tensor([[0], [1]]), alpha=torch.ones(2, 2), rewards=rewards)
    # same successors: fine
    assert torch.equal(DirichletBelief.from_prior(prior).posterior.known_rewards(prior), rewards)
    three = DirichletMDPPrior(torch.tensor([[[0, 1]], [[0, 1]], [[2, 2]]]), group=torch.tensor([[0], [1], [2]]),
                              alpha=torch.tensor([[1.0, 1.0], [1.0, 1.0], [1.0, 0.0]]),
                              rewards=torch.tensor([[[0.0, 1.0]], [[0.0, 0.0]], [[0.0, 0.0]]],
                                                   dtype=torch.float64))
    post = DirichletPosterior(TransitionTying.full(3, 1), prior_counts=1.0)
    with pytest.raises(ValueError, match=r"\(s=0, a=0\).*depends on the successor"):
        post.known_rewards(three)


def test_an_explicit_reward_for_the_successors_the_prior_lacks_is_taken():
    from brl_torchrl.priors import DirichletMDPPrior

    three = DirichletMDPPrior(torch.tensor([[[0, 1]], [[0, 1]], [[2, 2]]]), group=torch.tensor([[0], [1], [2]]),
                              alpha=torch.tensor([[1.0, 1.0], [1.0, 1.0], [1.0, 0.0]]),
                              rewards=torch.tensor([[[0.0, 1.0]], [[0.0, 0.0]], [[3.0, 0.0]]],
                                                   dtype=torch.float64))
    post = DirichletPosterior(TransitionTying.full(3, 1), prior_counts=1.0)
    r = post.known_rewards(three, unknown_reward=-5.0)
    assert r[0, 0].tolist() == [0.0, 1.0, -5.0]  # successor-dependent: the stated value where unknown
    assert r[1, 0].tolist() == [0.0, 0.0, 0.0]  # (1, a) pays 0 whatever the successor
    assert r[2, 0].tolist() == [3.0, 3.0, 3.0]  # (2, a) pays 3 whatever the successor
