"""PSRL with the compiled Dirichlet sampler (``sampler="numba"``): the same returns as torch's
sampler in distribution (not draw for draw), repeatable for a seed, and refused where it cannot
serve."""
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.policies import PSRLPolicy, known_rewards
from brl_torchrl.posteriors import SparseDirichletPrior

pytest.importorskip("numba")


def totals(sampler, runs=400, steps=200, seed=0, **kw):
    prior = chain(prior="full", alpha=0.2)
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=seed), belief)
    policy = PSRLPolicy(belief, schedule="steps", every=5, rewards=known_rewards(prior, belief), seed=seed,
                        sampler=sampler, **kw)
    env = env.append_transform(get_env_transforms_from_module(policy))
    return env.rollout(steps, policy, break_when_any_done=False)["next", "reward"].sum((1, 2))


def test_the_compiled_sampler_gives_the_returns_of_torchs_in_distribution():
    ours, ref = totals("numba"), totals("torch")
    assert not torch.equal(ours, ref)  # other draws
    se = (ours.var() / ours.numel() + ref.var() / ref.numel()).sqrt()
    assert (ours.mean() - ref.mean()).abs() < 4 * se, (ours.mean(), ref.mean(), se)


def test_the_compiled_sampler_repeats_for_a_seed():
    assert torch.equal(totals("numba", runs=16, steps=60), totals("numba", runs=16, steps=60))
    assert not torch.equal(totals("numba", runs=16, steps=60), totals("numba", runs=16, steps=60, seed=1))


def test_bad_sampler_settings_are_refused():
    with pytest.raises(ValueError, match="sampler must be one of"):
        totals("mersenne", runs=2, steps=1)
    with pytest.raises(ValueError, match="sampler='numba' draws from the belief's Dirichlet posterior"):
        totals("numba", runs=2, steps=1, support_prior=SparseDirichletPrior())
