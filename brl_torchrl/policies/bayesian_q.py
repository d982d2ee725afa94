"""Action selection for Bayesian Q-learning (Dearden, Friedman & Russell 1998)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import OneHot

from brl_torchrl.modules.bayesian_q import NormalGammaQTable, expected_excess
from brl_torchrl.posteriors import sample_gamma

from ._base import random_argmax

__all__ = ["MyopicVPIPolicy", "QValueSamplingPolicy", "myopic_vpi"]


def myopic_vpi(mu, lam, alpha, beta) -> torch.Tensor:
    """Myopic value of perfect information of every action, ``[..., A]``.

    With ``a₁``, ``a₂`` the actions of highest and second-highest mean, learning ``μ_{a}`` exactly
    is worth ``E[(E[μ_{a₂}] − μ_{a₁})⁺]`` for ``a₁`` and ``E[(μ_a − E[μ_{a₁}])⁺]`` for the others; the
    marginal of ``μ_a`` is Student-t(2α, μ, √(β/(λα)))."""
    scale = torch.sqrt(beta / (lam * alpha))
    nu = 2 * alpha
    top2 = mu.topk(2, dim=-1)
    first, second = top2.values[..., :1], top2.values[..., 1:2]
    is_best = torch.zeros_like(mu, dtype=torch.bool).scatter_(-1, top2.indices[..., :1], True)
    gain_best = expected_excess(mu, scale, nu, second.expand_as(mu), upper=False)
    gain_other = expected_excess(mu, scale, nu, first.expand_as(mu), upper=True)
    return torch.where(is_best, gain_best, gain_other)


class _BQLPolicy(TensorDictModuleBase):
    def __init__(self, table: NormalGammaQTable, action_spec, *, seed=None,
                 observation_key="observation", action_key="action"):
        super().__init__()
        if not isinstance(table, NormalGammaQTable):
            raise TypeError(f"table must be a NormalGammaQTable, got {type(table).__name__}")
        if table.mu.shape[-1] < 2:
            raise ValueError("Bayesian Q-learning action selection needs at least two actions")
        self.table, self._action_spec = table, action_spec
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.in_keys, self.out_keys = [observation_key], [action_key]

    def scores(self, mu, lam, alpha, beta):
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        rows = [self.table.rows(n, obs) for n in ("mu", "lam", "alpha", "beta")]
        action = random_argmax(self.scores(*rows), self.generator)
        if isinstance(self._action_spec, OneHot):
            action = torch.nn.functional.one_hot(action, rows[0].shape[-1]).to(self._action_spec.dtype)
        tensordict.set(self.out_keys[0], action)
        return tensordict


class MyopicVPIPolicy(_BQLPolicy):
    """Pick ``argmax_a E[μ_Q(s, a)] + VPI(s, a)`` (myopic VPI selection)."""

    def scores(self, mu, lam, alpha, beta):
        return mu + myopic_vpi(mu, lam, alpha, beta)


class QValueSamplingPolicy(_BQLPolicy):
    """Q-value sampling: draw ``μ_Q(s, a)`` from each marginal and pick the largest."""

    def scores(self, mu, lam, alpha, beta):
        tau = sample_gamma(alpha, self.generator) / beta
        z = torch.randn(mu.shape, generator=self.generator, dtype=mu.dtype)
        return mu + z / torch.sqrt(lam * tau)
