"""PEARL's context encoder: the product-of-Gaussians posterior against its closed form, order invariance,
the online statistics, the KL to the prior."""
import math

import pytest
import torch

from brl_torchrl.modules import ContextEncoder, posterior_from_statistics, prior_kl, product_of_gaussians


def test_product_of_gaussians_closed_form():
    mean = torch.tensor([[1.0], [3.0]])
    var = torch.tensor([[1.0], [0.5]])
    m, v = product_of_gaussians(mean, var)  # precision 1 (prior) + 1 + 2 = 4; mean (0 + 1 + 3*2) / 4
    assert m.item() == pytest.approx(7 / 4) and v.item() == pytest.approx(1 / 4)
    m, v = product_of_gaussians(mean, var, prior=False)  # the reference's: the factors alone
    assert m.item() == pytest.approx(7 / 3) and v.item() == pytest.approx(1 / 3)


def test_masked_context_is_the_product_of_the_kept_factors():
    g = torch.Generator().manual_seed(0)
    mean, var = torch.randn(3, 6, 4, generator=g), torch.rand(3, 6, 4, generator=g) + 0.1
    mask = torch.tensor([[1, 0, 1, 1, 0, 1]] * 3, dtype=torch.bool)
    m, v = product_of_gaussians(mean, var, mask)
    keep = mask[0]
    m2, v2 = product_of_gaussians(mean[:, keep], var[:, keep])
    torch.testing.assert_close(m, m2)
    torch.testing.assert_close(v, v2)


def test_empty_context_is_the_prior():
    m, v = posterior_from_statistics(torch.zeros(2, 3), torch.zeros(2, 3), prior=False)
    assert bool((m == 0).all()) and bool((v == 1).all())
    m, v = product_of_gaussians(torch.ones(1, 2, 3), torch.ones(1, 2, 3), torch.zeros(1, 2, dtype=torch.bool))
    assert bool((m == 0).all()) and bool((v == 1).all())


def test_posterior_does_not_depend_on_the_context_order():
    torch.manual_seed(0)
    enc = ContextEncoder(obs_dim=3, action_dim=2, latent_dim=5, layers=[16, 16])
    ctx = torch.randn(4, 12, enc.in_dim)
    m, v = enc(ctx)
    perm = torch.randperm(12)
    m2, v2 = enc(ctx[:, perm])
    torch.testing.assert_close(m, m2)
    torch.testing.assert_close(v, v2)
    assert not torch.allclose(m[0], m[1])  # the context matters


def test_summed_statistics_give_the_batch_posterior():
    torch.manual_seed(1)
    enc = ContextEncoder(obs_dim=2, action_dim=2, latent_dim=3, layers=[8])
    ctx = torch.randn(5, 7, enc.in_dim)
    p, w = enc.statistics(ctx)
    torch.testing.assert_close(enc.posterior(p.sum(1), w.sum(1)), enc(ctx))


def test_prior_kl_of_a_hand_made_posterior():
    # 1/2 [(0.5 + 1 - 1 - log 0.5) + (2 + 0 - 1 - log 2)] = 0.75
    assert prior_kl(torch.tensor([1.0, 0.0]), torch.tensor([0.5, 2.0])).item() == pytest.approx(0.75)
    assert prior_kl(torch.zeros(5), torch.ones(5)).item() == 0.0
    # against torch.distributions
    mean, var = torch.tensor([0.3, -1.2, 2.0]), torch.tensor([0.2, 1.5, 0.9])
    ref = torch.distributions.kl_divergence(torch.distributions.Normal(mean, var.sqrt()),
                                            torch.distributions.Normal(0.0, 1.0)).sum()
    assert prior_kl(mean, var).item() == pytest.approx(ref.item(), rel=1e-6)


def test_features_of_discrete_and_continuous_transitions():
    enc = ContextEncoder(obs_dim=2, action_dim=5, discrete_actions=True, next_observation=True, layers=[4])
    x = enc.features(torch.zeros(3, 2), torch.tensor([0, 4, 2]), torch.ones(3, 1), torch.ones(3, 2))
    assert x.shape == (3, 2 + 5 + 1 + 2)
    assert x[1, 2:7].tolist() == [0, 0, 0, 0, 1]
    with pytest.raises(ValueError, match="needs the next observation"):
        enc.features(torch.zeros(3, 2), torch.tensor([0, 4, 2]), torch.ones(3, 1))
    cont = ContextEncoder(obs_dim=2, action_dim=2, layers=[4])
    with pytest.raises(ValueError, match="built for 5"):
        cont.features(torch.zeros(3, 3), torch.zeros(3, 2), torch.zeros(3, 1))


@pytest.mark.parametrize("kwargs, match", [({"obs_dim": 0, "action_dim": 2}, "obs_dim"),
                                           ({"obs_dim": 2, "action_dim": 2, "latent_dim": 0}, "latent_dim"),
                                           ({"obs_dim": 2, "action_dim": 2, "min_var": 0.0}, "min_var")])
def test_bad_sizes_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ContextEncoder(**kwargs)


def test_variance_floor():
    enc = ContextEncoder(obs_dim=1, action_dim=1, latent_dim=1, layers=[], min_var=1e-3)
    with torch.no_grad():
        enc.net[-1].bias.fill_(-100.0)
        enc.net[-1].weight.zero_()
    _, var = enc.factors(torch.zeros(1, enc.in_dim))
    assert var.item() == pytest.approx(1e-3) and math.isfinite(var.item())
