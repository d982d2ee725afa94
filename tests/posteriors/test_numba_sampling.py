"""The compiled Dirichlet sampler (PSRL's ``sampler="numba"``): the Dirichlet's moments, the same
marginal law as torch's sampler (two-sample Kolmogorov-Smirnov), one stream per seed, impossible
outcomes and tiny concentrations."""
import numpy as np
import pytest
import torch

pytest.importorskip("numba")

from brl_torchrl.posteriors import sample_dirichlet  # noqa: E402
from brl_torchrl.posteriors._sampling_numba import dirichlet_draws  # noqa: E402

N = 40_000


def draws(alpha, n=N, first_seed=1):
    a = np.repeat(np.asarray(alpha, dtype=np.float64)[None, None], n, 0)
    return dirichlet_draws(a, np.arange(first_seed, first_seed + n, dtype=np.uint64))[:, 0]


@pytest.mark.parametrize("alpha", [[0.2, 1.2, 3.0, 10.2], [0.01, 0.05, 0.3], [1.0, 1.0], [25.0, 0.5, 4.0]])
def test_the_draws_have_the_dirichlets_moments(alpha):
    th = draws(alpha)
    a = np.asarray(alpha)
    mean = a / a.sum()
    var = mean * (1 - mean) / (a.sum() + 1)
    np.testing.assert_allclose(th.sum(-1), 1.0, atol=1e-12)
    se_mean = np.sqrt(var / N)
    assert np.all(np.abs(th.mean(0) - mean) < 5 * se_mean + 1e-12)
    np.testing.assert_allclose(th.var(0), var, rtol=0.05)


@pytest.mark.parametrize("alpha", [[0.2, 1.2, 3.0], [0.05, 0.5], [4.0, 9.0]])
def test_the_marginals_match_torchs_sampler(alpha):
    ours = torch.from_numpy(draws(alpha, 20_000))
    ref = sample_dirichlet(torch.tensor(alpha, dtype=torch.float64).expand(20_000, -1),
                           torch.Generator().manual_seed(0))
    for k in range(len(alpha)):
        x, y = torch.sort(ours[:, k]).values, torch.sort(ref[:, k]).values
        grid = torch.cat([x, y])
        d = (torch.searchsorted(x, grid, right=True) / 20_000 - torch.searchsorted(y, grid, right=True) / 20_000)
        assert d.abs().max() < 1.95 * (2 / 20_000) ** 0.5  # KS two-sample, level 0.001


def test_each_element_has_its_own_stream_and_impossible_outcomes_get_zero():
    a = np.array([[[0.5, 0.0, 2.0], [1.0, 1.0, 0.0]]] * 3)
    seeds = np.array([7, 8, 9], dtype=np.uint64)
    th = dirichlet_draws(a, seeds)
    assert th[:, 0, 1].max() == 0 and th[:, 1, 2].max() == 0
    again = dirichlet_draws(a[1:], seeds[1:])  # the same seed, another position in the batch
    np.testing.assert_array_equal(again, th[1:])
    assert not np.array_equal(th[0], th[1])


def test_tiny_concentrations_do_not_underflow():
    th = draws([1e-3] * 100, n=2000)
    assert np.isfinite(th).all()
    np.testing.assert_allclose(th.sum(-1), 1.0, atol=1e-12)
    assert (th.max(-1) > 0.5).mean() > 0.9  # almost all mass on one outcome, as Dirichlet(1e-3) puts it
