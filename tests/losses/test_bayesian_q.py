"""Bayesian Q-learning: Student-t maths, the moment update, VPI selection."""
import pytest
import torch
from tensordict import TensorDict

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.losses import BayesianQLearningLoss
from brl_torchrl.modules import NormalGammaQTable
from brl_torchrl.modules.bayesian_q import expected_excess, student_t_cdf
from brl_torchrl.policies import MyopicVPIPolicy, QValueSamplingPolicy, myopic_vpi


def test_student_t_cdf_closed_forms():
    z = torch.tensor([-3.0, -0.7, 0.0, 0.4, 2.5], dtype=torch.float64)
    # ν = 1 (Cauchy) and ν = 2 have closed forms
    torch.testing.assert_close(student_t_cdf(z, torch.tensor(1.0)), 0.5 + torch.atan(z) / torch.pi)
    torch.testing.assert_close(student_t_cdf(z, torch.tensor(2.0)), 0.5 + z / (2 * torch.sqrt(2 + z * z)))


def test_expected_excess_matches_monte_carlo():
    g = torch.Generator().manual_seed(0)
    nu, loc, scale, c = 4.0, 1.0, 2.0, 2.5
    chi = torch._standard_gamma(torch.full((400_000,), nu / 2, dtype=torch.float64), generator=g) * 2
    x = loc + scale * torch.randn(400_000, generator=g, dtype=torch.float64) / torch.sqrt(chi / nu)
    up, down = (x - c).clamp_min(0).mean().item(), (c - x).clamp_min(0).mean().item()
    assert expected_excess(loc, scale, nu, c, True).item() == pytest.approx(up, rel=0.02)
    assert expected_excess(loc, scale, nu, c, False).item() == pytest.approx(down, rel=0.02)


def _transition(s, a, r, s2, term=False):
    return TensorDict({"observation": torch.tensor([s]), "action": torch.tensor([a]),
                       "next": {"observation": torch.tensor([s2]), "reward": torch.tensor([[r]]),
                                "terminated": torch.tensor([[term]])}}, [1])


def test_moment_update_closed_form():
    table = NormalGammaQTable(2, 2, mu0=1.0, lam0=2.0, alpha0=3.0, beta0=4.0)
    BayesianQLearningLoss(table, gamma=0.5)(_transition(0, 1, 2.0, 1))
    # next state: all actions NG(1, 2, 3, 4): E[R] = 1, E[R²] = 1 + 3 * 4 / (2 * 2) = 4
    m1 = 2.0 + 0.5 * 1.0
    m2 = 4.0 + 2 * 0.5 * 2.0 * 1.0 + 0.25 * 4.0
    assert table.mu[0, 1].item() == pytest.approx((2 * 1.0 + m1) / 3)
    assert table.lam[0, 1].item() == 3.0 and table.alpha[0, 1].item() == 3.5
    assert table.beta[0, 1].item() == pytest.approx(4.0 + 0.5 * (m2 - m1**2) + 2 * (m1 - 1.0) ** 2 / 6)
    assert table.mu[0, 0].item() == 1.0  # other entries untouched


def test_vpi_prefers_uncertain_actions_with_close_means():
    mu = torch.tensor([[1.0, 0.9, 0.0]], dtype=torch.float64)
    lam = torch.tensor([[50.0, 1.0, 50.0]], dtype=torch.float64)
    alpha = torch.full_like(mu, 3.0)
    beta = torch.full_like(mu, 1.0)
    vpi = myopic_vpi(mu, lam, alpha, beta)
    assert (vpi >= 0).all()
    assert vpi[0, 1] > vpi[0, 2]  # uncertain and close to the best: worth learning about
    assert torch.argmax(mu + vpi).item() == 1


def test_bayesian_q_learning_runs_in_a_batched_env():
    N = 8
    env = TabularBAMDPEnv(chain(), N, seed=0)
    table = NormalGammaQTable(5, 2, num_tables=N)
    loss = BayesianQLearningLoss(table, 0.95)
    for policy in (MyopicVPIPolicy(table, env.action_spec, seed=0),
                   QValueSamplingPolicy(table, env.action_spec, seed=0)):
        td = env.reset()
        for _ in range(30):
            td = env.step(policy(td))
            out = loss(td)
            td = env.step_mdp(td)
        assert torch.isfinite(out["loss_bql"])
    assert (table.lam > 1).any() and torch.isfinite(table.mu).all()


def test_bad_bayesian_q_arguments():
    with pytest.raises(ValueError, match="alpha0 > 1"):
        NormalGammaQTable(2, 2, alpha0=0.5)
    with pytest.raises(ValueError, match="gamma must lie in"):
        BayesianQLearningLoss(NormalGammaQTable(2, 2), gamma=1.0)
    with pytest.raises(TypeError, match="NormalGammaQTable"):
        MyopicVPIPolicy(torch.zeros(2, 2), None)
