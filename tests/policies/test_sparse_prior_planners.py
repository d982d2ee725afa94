"""Exploit and PSRL planning with the sparse Dirichlet-multinomial prior on a full belief."""
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning import SparseTabularMDP, value_iteration
from brl_torchrl.policies import ExploitPolicy, PSRLPolicy, UCRL2Policy, known_rewards
from brl_torchrl.posteriors import SparseDirichletPrior

SPARSE = SparseDirichletPrior(alpha=0.2, beta=2.0)


def rollout(make, steps=60, **kw):
    prior = chain(prior="full", alpha=0.2)
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 6, seed=0), belief)
    rewards = known_rewards(prior, belief)
    policy = make(belief, rewards, **kw)
    env = env.append_transform(get_env_transforms_from_module(policy))
    return env.rollout(steps, policy, break_when_any_done=False), belief.posterior, rewards


@pytest.mark.parametrize("backend", ["auto", "torch"])
def test_exploit_plans_on_the_sparse_posterior_mean(backend):
    td, post, rewards = rollout(lambda b, r, **kw: ExploitPolicy(b, rewards=r, seed=0, **kw), epsilon=1e-9,
                                support_prior=SPARSE, backend=backend)
    counts = td["transition_counts"][:, -1].to(torch.float64)
    theta = SPARSE.mean_probs(counts, post.prior_alpha > 0)
    mdp = SparseTabularMDP(post.successors, post.model_probs(theta), rewards.expand(6, *rewards.shape),
                           discount=0.95)
    exact = value_iteration(mdp, epsilon=1e-9, backend="torch").values
    torch.testing.assert_close(td["next", "planner_values"][:, -1], exact, rtol=0, atol=1e-8)
    dirichlet = value_iteration(SparseTabularMDP(post.successors, post.mean_probs(counts),
                                                 rewards.expand(6, *rewards.shape), discount=0.95),
                                epsilon=1e-9, backend="torch").values
    assert (exact - dirichlet).abs().max() > 0.1  # not the Dirichlet's plan


def test_psrl_draws_from_the_sparse_posterior_on_both_backends_alike():
    make = lambda b, r, **kw: PSRLPolicy(b, schedule="steps", every=5, rewards=r, seed=0, **kw)  # noqa: E731
    ref, _, _ = rollout(make, support_prior=SPARSE, backend="torch")
    got, _, _ = rollout(make, support_prior=SPARSE, backend="numba")
    assert torch.equal(got["next", "reward"], ref["next", "reward"])
    plain, _, _ = rollout(make, backend="numba")
    assert not torch.equal(plain["next", "planner_values"], got["next", "planner_values"])


def test_planners_without_a_sparse_plan_refuse_the_prior():
    with pytest.raises(ValueError, match="UCRL2Policy plans on the belief's Dirichlet posterior"):
        rollout(lambda b, r, **kw: UCRL2Policy(b, rewards=r, **kw), steps=1, support_prior=SPARSE)
    with pytest.raises(ValueError, match="support_prior must be a SparseDirichletPrior"):
        rollout(lambda b, r, **kw: ExploitPolicy(b, rewards=r, **kw), steps=1, support_prior=0.2)
