"""The pure posterior object: closed forms, the one sampler, validation, and its use by planners."""
import math

import pytest
import torch
from tensordict import TensorDict

from brl_envs.domains import bernoulli_bandit, chain, random_dirichlet_mdp
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.planning import BeetleSolver, ExactBayesAdaptivePlanner
from brl_torchrl.posteriors import DirichletPosterior, TransitionTying, sample_dirichlet, sample_gamma
from brl_torchrl.priors import BetaRewards, DirichletMDPPrior, NormalGammaRewards


def test_chain_tied_posterior_mean_and_counts():
    post = DirichletPosterior.from_prior(chain(prior="tied"))
    assert (post.num_groups, post.num_outcomes) == (1, 2)
    counts = torch.zeros(1, 2)
    # (s=0, a=0) -> s'=1 is the "no slip" outcome of the one shared group; three of them, one slip
    for s2 in (1, 1, 1, 0):
        counts = post.update_counts(counts, torch.tensor([0]), torch.tensor([0]), torch.tensor([s2]))
    alpha = post.posterior_alpha(counts)
    mean = post.mean_probs(counts)
    # Dirichlet(1, 1) prior: posterior mean (1 + n_k) / (2 + n)
    k_fwd = int(post.outcome_index[0, 0, 1])
    assert alpha.sum() == pytest.approx(6.0)
    assert mean[0, 0, k_fwd] == pytest.approx(4 / 6)
    # the tied parameter is shared by every (s, a): the same belief about slipping everywhere
    assert mean[3, 1, int(post.outcome_index[3, 1, 0])] == pytest.approx(4 / 6)
    assert post.group_totals(counts).unique().tolist() == [4.0]


def test_samples_average_to_the_posterior_mean():
    post = DirichletPosterior.from_prior(chain(prior="full"))
    counts = torch.zeros(post.num_groups, post.num_outcomes)
    counts[0, 0] = 7
    draws = post.sample_probs(counts.expand(20000, *counts.shape), torch.Generator().manual_seed(0))
    torch.testing.assert_close(draws.mean(0), post.mean_probs(counts).to(torch.float64), atol=6e-3, rtol=0)
    assert torch.allclose(draws.sum(-1), torch.ones((), dtype=torch.float64))


def test_beta_reward_posterior_samples_and_means():
    post = DirichletPosterior.from_prior(bernoulli_bandit(2))
    assert post.reward_model == "beta"
    stats = torch.zeros(1, 2, 2)
    stats = post.update_reward_stats(stats, torch.tensor([0]), torch.tensor([1]), torch.tensor([1.0]))
    a0, b0 = post.reward_prior
    assert post.reward_mean(stats)[0, 1] == pytest.approx((a0 + 1) / (a0 + b0 + 1))
    draws = post.sample_rewards(stats.expand(40000, 1, 2, 2), torch.Generator().manual_seed(1))
    assert draws[:, 0, 1].mean() == pytest.approx((a0 + 1) / (a0 + b0 + 1), abs=5e-3)


def test_the_one_sampler_gives_zero_for_impossible_outcomes():
    g = torch.Generator().manual_seed(0)
    assert sample_gamma(torch.tensor([0.0, 1.0, 0.0]), g)[[0, 2]].tolist() == [0.0, 0.0]
    theta = sample_dirichlet(torch.tensor([[0.0, 2.0, 3.0]]).expand(1000, 3), g)
    assert (theta[:, 0] == 0).all() and torch.allclose(theta.sum(-1), torch.ones((), dtype=torch.float64))
    assert theta[:, 1].mean() == pytest.approx(0.4, abs=0.03)


def test_impossible_transitions_and_bad_structures_are_refused():
    post = DirichletPosterior.from_prior(chain(prior="tied"))
    with pytest.raises(ValueError, match=r"\(s=0, a=0, s'=3\) is impossible"):
        post.update_counts(torch.zeros(1, 2), torch.tensor([0]), torch.tensor([0]), torch.tensor([3]))
    with pytest.raises(ValueError, match="needs a tying map or num_states"):
        DirichletPosterior()
    with pytest.raises(ValueError, match=r"prior_counts must be a float or a \[G, K\]"):
        DirichletPosterior(TransitionTying.full(2, 2), torch.ones(3, 3))
    with pytest.raises(ValueError, match="reward_model must be one of"):
        DirichletPosterior(num_states=2, num_actions=2, reward_model="gauss")
    with pytest.raises(ValueError, match="rewards must be"):
        post.reward_table(torch.zeros(3))


def test_a_stochastic_known_pair_cannot_become_a_dirichlet_group():
    succ = torch.tensor([[[0, 1]], [[1, 0]]])
    known = torch.tensor([[[0.5, 0.5]], [[1.0, 0.0]]], dtype=torch.float64)
    prior = DirichletMDPPrior(succ, torch.full((2, 1), -1), torch.zeros(0, 2), torch.zeros(2, 1, 2),
                              known_probs=known, name="coin")
    with pytest.raises(ValueError, match=r"known pair \(s=0, a=0\) has 2 possible next states"):
        DirichletPosterior.from_prior(prior)


def test_the_belief_holds_the_posterior_and_planners_take_only_posteriors():
    prior = chain(prior="tied")
    post = DirichletPosterior.from_prior(prior)
    belief = DirichletBelief(posterior=post)
    assert belief.posterior is post and belief.built
    assert torch.equal(DirichletBelief.from_prior(prior).posterior.prior_alpha, post.prior_alpha)
    with pytest.raises(TypeError, match="must be a DirichletPosterior"):
        ExactBayesAdaptivePlanner(belief, post.known_rewards(prior))
    with pytest.raises(TypeError, match="must be a DirichletPosterior"):
        BeetleSolver(belief, post.known_rewards(prior))
    assert ExactBayesAdaptivePlanner(post, post.known_rewards(prior), discount=0.95).value(0, 3) > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_count_update_equals_the_tensor_update(monkeypatch, dtype):
    """The compiled count update (numba, CPU) adds the same observation as the tensor ops, under
    parameter tying, and refuses an impossible or out-of-range transition with a message."""
    pytest.importorskip("numba")
    import brl_torchrl.posteriors.dirichlet as mod

    tying, alpha = TransitionTying.from_prior(chain(prior="tied"))
    post = DirichletPosterior(tying, prior_counts=alpha)
    gen = torch.Generator().manual_seed(0)
    S, A = post.num_states, post.num_actions
    counts = torch.randint(0, 4, (64, post.num_groups, post.num_outcomes), generator=gen).to(dtype)
    s = torch.randint(S, (64,), generator=gen)
    a = torch.randint(A, (64,), generator=gen)
    succ = post.successors[s, a]  # [64, K]: pick a possible outcome of each pair
    k = torch.multinomial(post.valid[s, a].double(), 1, generator=gen).squeeze(-1)
    s2 = succ[torch.arange(64), k]
    assert mod._compiled_counts() is not None
    before = counts.clone()
    compiled = post.update_counts(counts, s, a, s2)
    monkeypatch.setattr(mod, "_compiled_counts", lambda: None)
    tensor = post.update_counts(counts, s, a, s2)
    monkeypatch.undo()
    assert compiled.dtype == dtype and torch.equal(compiled, tensor)
    assert torch.equal(compiled.sum((-1, -2)) - counts.sum((-1, -2)), torch.ones(64, dtype=dtype))
    assert torch.equal(counts, before)  # the input is not written
    impossible = post.outcome_index[0, 0] < 0  # Chain: action 0 from state 0 cannot reach most states
    bad = int(torch.nonzero(impossible)[0])
    with pytest.raises(ValueError, match=f"observed transition \\(s=0, a=0, s'={bad}\\) is impossible"):
        post.update_counts(counts[:1], torch.tensor([0]), torch.tensor([0]), torch.tensor([bad]))
    with pytest.raises(IndexError, match="outside the posterior's 5 states and 2 actions"):
        post.update_counts(counts[:1], torch.tensor([0]), torch.tensor([2]), torch.tensor([0]))
    # one observation per row, never broadcast (the compiled loop would read past the end of s)
    with pytest.raises(ValueError, match=r"one \(s, a, s'\) per batch element of counts \(64,\), got 1 / 64 / 64"):
        zeros = torch.zeros(64, dtype=torch.long)
        post.update_counts(counts, torch.tensor([0]), zeros, zeros)


def _bandit_prior(reward_prior):
    """One state, two arms, known dynamics, the given per-arm reward prior."""
    return DirichletMDPPrior(torch.zeros(1, 2, 1, dtype=torch.long), torch.full((1, 2), -1), torch.zeros(0, 1),
                             torch.zeros(1, 2, 1), known_probs=torch.ones(1, 2, 1), reward_prior=reward_prior,
                             discount=1.0, name="two-arms")


@pytest.mark.parametrize(("reward_prior", "match"), [
    # arms Beta(9, 1) and Beta(1, 9) were averaged into Beta(5, 5): prior mean 0.5 for both
    (BetaRewards(torch.tensor([[9.0, 1.0]]), torch.tensor([[1.0, 9.0]])),
     r"'two-arms'.*one reward prior for every \(s, a\).*BetaRewards alpha.*\[\[9\.0, 1\.0\]\]"),
    (BetaRewards(torch.tensor([[2.0, 2.0]]), torch.tensor([[1.0, 3.0]])), r"BetaRewards beta"),
    (NormalGammaRewards(mu0=torch.tensor([[0.0, 1.0]])), r"NormalGammaRewards mu0"),
    (NormalGammaRewards(lam=torch.tensor([[1.0, 2.0]])), r"NormalGammaRewards lam"),
])
def test_from_prior_refuses_per_pair_reward_priors_instead_of_averaging(reward_prior, match):
    prior = _bandit_prior(reward_prior)
    with pytest.raises(ValueError, match=match):
        DirichletPosterior.from_prior(prior)
    with pytest.raises(ValueError, match=match):
        DirichletBelief.from_prior(prior)
    # the caller may state the one prior the posterior should hold
    post = DirichletPosterior.from_prior(prior, reward_model="beta", reward_prior=(1.0, 1.0))
    assert post.reward_prior == (1.0, 1.0)


def test_from_prior_takes_a_uniform_per_pair_reward_prior():
    post = DirichletPosterior.from_prior(bernoulli_bandit(3, alpha=2.0, beta=5.0))
    assert (post.reward_model, post.reward_prior) == ("beta", (2.0, 5.0))
    ng = NormalGammaRewards(mu0=torch.full((1, 2), 0.5), lam=2.0, a=3.0, b=4.0)
    post = DirichletPosterior.from_prior(_bandit_prior(ng))
    assert (post.reward_model, post.reward_prior) == ("normal_gamma", (0.5, 2.0, 3.0, 4.0))
    post = DirichletPosterior.from_prior(random_dirichlet_mdp(3, 2))
    assert post.reward_prior == (1.0, 1.0, 1.0, 1.0)


@pytest.mark.parametrize(("model", "reward_prior", "match"), [
    ("beta", (math.inf, 1.0), r"reward_prior \(inf, 1\.0\): every entry must be finite"),
    ("beta", (1.0, math.nan), r"reward_prior \(1\.0, nan\): every entry must be finite"),
    ("normal_gamma", (math.nan, 1.0, 1.0, 1.0), r"reward_prior \(nan, 1\.0, 1\.0, 1\.0\): every entry"),
    ("normal_gamma", (math.inf, 1.0, 1.0, 1.0), "every entry must be finite"),
    ("normal_gamma", (0.0, 1.0, math.inf, 1.0), "every entry must be finite"),
])
def test_non_finite_reward_priors_are_refused(model, reward_prior, match):
    # (inf, 1) or mu0 = NaN / inf gave posterior means of NaN
    with pytest.raises(ValueError, match=match):
        DirichletPosterior(num_states=1, num_actions=1, reward_model=model, reward_prior=reward_prior)
    with pytest.raises(ValueError, match=match):
        DirichletBelief(num_states=1, num_actions=1, reward_model=model, reward_prior=reward_prior)


def test_fractional_indices_and_ids_are_refused_not_truncated():
    """update_counts with action 0.7 counted action 0; a float task id 1.9 stored the data under task 1;
    an infinite KL weight or a NaN prior mean were accepted."""
    from brl_torchrl.data import MultiTaskReplayBuffer
    from brl_torchrl.modules import NormalGammaQTable

    post = DirichletPosterior(num_states=2, num_actions=2)
    counts = torch.zeros(1, post.num_groups, post.num_outcomes)
    with pytest.raises(ValueError, match="a must be an integer"):
        post.update_counts(counts, torch.tensor([0]), torch.tensor([0.7]), torch.tensor([1]))
    assert post.update_counts(counts, torch.tensor([0]), torch.tensor([1]), torch.tensor([1])).sum() == 1
    buf = MultiTaskReplayBuffer(3, 10)
    with pytest.raises(ValueError, match="task ids must be integers"):
        buf.extend(torch.tensor([1.9]), TensorDict({"x": torch.zeros(1, 2)}, [1, 2]))
    with pytest.raises(ValueError, match="finite"):
        NormalGammaQTable(2, 2, mu0=math.nan)
