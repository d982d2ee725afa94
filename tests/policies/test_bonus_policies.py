"""BEB / MBIE-EB: the bonus's count ``n(s, a)`` with the prior's pseudo-counts (Kolter & Ng's
``α₀(s, a)``, ``count_prior=True``) and planning on the sparse Dirichlet-multinomial's posterior mean;
each checked against value iteration on the model and reward written out by hand."""
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning import SparseTabularMDP, value_iteration
from brl_torchrl.policies import BEBPolicy, MBIEEBPolicy, known_rewards
from brl_torchrl.posteriors import SparseDirichletPrior

SPARSE = SparseDirichletPrior(alpha=0.2, beta=2.0)
POLICIES = {"beb": (BEBPolicy, 4.0), "mbie_eb": (MBIEEBPolicy, 1.5)}


def rollout(kind, steps=40, runs=6, **kw):
    prior = chain(prior="full", alpha=0.2)
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=0), belief)
    rewards = known_rewards(prior, belief)
    cls, beta = POLICIES[kind]
    policy = cls(belief, beta, rewards=rewards, seed=0, epsilon=1e-9, **kw)
    env = env.append_transform(get_env_transforms_from_module(policy))
    td = env.rollout(steps, policy, break_when_any_done=False)
    return td, belief.posterior, rewards, beta


def planned_values(post, probs, rewards, bonus):
    r = rewards.expand(probs.shape[0], *rewards.shape) + bonus.unsqueeze(-1)
    return value_iteration(SparseTabularMDP(post.successors, probs, r, discount=0.95), epsilon=1e-9,
                           backend="torch").values


def bonus_of(kind, beta, n):
    return beta / (1 + n) if kind == "beb" else beta / n.clamp_min(1).sqrt()


@pytest.mark.parametrize("backend", ["auto", "torch"])
@pytest.mark.parametrize("kind", list(POLICIES))
def test_count_prior_adds_the_priors_pseudo_counts_to_n(kind, backend):
    td, post, rewards, beta = rollout(kind, count_prior=True, backend=backend)
    counts = td["transition_counts"][:, -1].to(torch.float64)
    n = post.group_totals(counts)
    alpha0 = post.posterior_alpha(torch.zeros_like(counts)).sum(-1)[..., post.group]  # Σ_s' α(s, a, s')
    torch.testing.assert_close(alpha0, torch.full_like(alpha0, 0.2 * 5))  # Dirichlet(0.2) over 5 states
    exact = planned_values(post, post.mean_probs(counts), rewards, bonus_of(kind, beta, alpha0 + n))
    torch.testing.assert_close(td["next", "planner_values"][:, -1], exact, rtol=0, atol=1e-7)
    without = planned_values(post, post.mean_probs(counts), rewards, bonus_of(kind, beta, n))
    assert (exact - without).abs().max() > 0.5  # a different bonus, not a rounding


@pytest.mark.parametrize("kind", list(POLICIES))
def test_count_prior_off_is_the_observed_visits(kind):
    td, post, rewards, beta = rollout(kind)
    counts = td["transition_counts"][:, -1].to(torch.float64)
    exact = planned_values(post, post.mean_probs(counts), rewards, bonus_of(kind, beta, post.group_totals(counts)))
    torch.testing.assert_close(td["next", "planner_values"][:, -1], exact, rtol=0, atol=1e-7)


@pytest.mark.parametrize("backend", ["auto", "torch"])
@pytest.mark.parametrize("kind", list(POLICIES))
def test_bonus_planners_plan_on_the_sparse_posterior_mean(kind, backend):
    td, post, rewards, beta = rollout(kind, support_prior=SPARSE, backend=backend)
    counts = td["transition_counts"][:, -1].to(torch.float64)
    probs = post.model_probs(SPARSE.mean_probs(counts, post.possible))
    bonus = bonus_of(kind, beta, post.group_totals(counts))
    exact = planned_values(post, probs, rewards, bonus)
    torch.testing.assert_close(td["next", "planner_values"][:, -1], exact, rtol=0, atol=1e-7)
    dirichlet = planned_values(post, post.mean_probs(counts), rewards, bonus)
    assert (exact - dirichlet).abs().max() > 0.1  # not the Dirichlet's plan


def test_bonus_planners_compiled_and_torch_paths_agree_on_the_sparse_prior():
    ref, *_ = rollout("beb", steps=80, support_prior=SPARSE, backend="torch")
    got, *_ = rollout("beb", steps=80, support_prior=SPARSE, backend="numba")
    assert torch.equal(got["next", "reward"], ref["next", "reward"])


def test_count_prior_is_refused_with_the_sparse_prior():
    # the sparse Dirichlet-multinomial is a mixture over supports: it has no single prior total α₀
    with pytest.raises(ValueError, match="count_prior=True needs the belief's Dirichlet prior"):
        rollout("beb", steps=1, support_prior=SPARSE, count_prior=True)


def test_count_prior_must_be_a_bool():
    with pytest.raises(ValueError, match="count_prior must be True or False"):
        rollout("beb", steps=1, count_prior=1)
