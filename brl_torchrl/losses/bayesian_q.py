"""Bayesian Q-learning (Dearden, Friedman & Russell 1998) as a TorchRL loss module."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from brl_torchrl.modules.bayesian_q import NormalGammaQTable

__all__ = ["BayesianQLearningLoss"]


class BayesianQLearningLoss(LossModule):
    """Moment updating of Normal-Gamma Q-value distributions.

    For a transition ``(s, a, r, s')`` the return ``R = r + γ R_{s', a*}`` (``a*`` the action of
    highest posterior mean at ``s'``; ``R = r`` if ``terminated``) has moments
    ``M1 = r + γ E[R_{s'}]`` and ``M2 = r² + 2γ r E[R_{s'}] + γ² E[R²_{s'}]``; the Normal-Gamma of
    ``(s, a)`` is updated as if one observation with these moments had been seen:
    ``μ' = (λμ + M1)/(λ+1)``, ``λ' = λ+1``, ``α' = α + ½``,
    ``β' = β + ½ (M2 − M1²) + λ (M1 − μ)² / (2(λ+1))``.

    The update is closed form, so ``forward`` applies it to the table's buffers (transitions of a
    batch are applied in order) and returns ``loss_bql``, the mean squared difference between the
    prior means and ``M1`` (a detached diagnostic: there is nothing to back-propagate). Keys as in
    :mod:`brl_torchrl.losses.td`.

    Examples:
        >>> table = NormalGammaQTable(2, 2)
        >>> loss = BayesianQLearningLoss(table, gamma=0.9)
        >>> td = TensorDict({"observation": torch.tensor([0]), "action": torch.tensor([1]),
        ...     "next": {"observation": torch.tensor([1]), "reward": torch.ones(1, 1),
        ...              "terminated": torch.ones(1, 1, dtype=torch.bool)}}, [1])
        >>> _ = loss(td)
        >>> table.mu[0, 1].item()  # (1 * 0 + 1) / 2
        0.5
    """

    @dataclass
    class _AcceptedKeys:
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys

    def __init__(self, table: NormalGammaQTable, gamma: float):
        super().__init__()
        if not isinstance(table, NormalGammaQTable):
            raise TypeError(f"table must be a NormalGammaQTable, got {type(table).__name__}")
        if not 0 <= gamma < 1:
            raise ValueError(f"gamma must lie in [0, 1), got {gamma}")
        self.table, self.gamma = table, float(gamma)

    @staticmethod
    def _index(value: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        if value.ndim > len(batch) and value.shape[-1] > 1:
            return value.argmax(-1)
        return value.long().reshape(batch)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k, t = self.tensor_keys, self.table
        batch = tensordict.batch_size
        s = self._index(tensordict.get(k.observation), batch)
        a = self._index(tensordict.get(k.action), batch)
        s2 = self._index(tensordict.get(("next", k.observation)), batch)
        r = tensordict.get(("next", k.reward)).reshape(batch).to(torch.float64)
        term = tensordict.get(("next", k.terminated)).reshape(batch)
        if t.batched:  # [N, ...]: one table per sub-env, transitions of each applied in order
            flat = lambda x: x.reshape(x.shape[0], -1) if x.ndim > 1 else x.unsqueeze(-1)  # noqa: E731
            s, a, s2, r, term = (flat(x) for x in (s, a, s2, r, term))
            run = torch.arange(s.shape[0]).unsqueeze(-1).expand_as(s)
        else:
            s, a, s2, r, term = (x.reshape(1, -1) for x in (s, a, s2, r, term))
            run = None
        errs = []
        for j in range(s.shape[1]):
            idx = (s[:, j], a[:, j]) if run is None else (run[:, j], s[:, j], a[:, j])
            nidx = (s2[:, j],) if run is None else (run[:, j], s2[:, j])
            mu_next = t.mu[nidx]
            best = mu_next.argmax(-1, keepdim=True)
            m, lam, al, be = (x[nidx].gather(-1, best).squeeze(-1) for x in (t.mu, t.lam, t.alpha, t.beta))
            e_r = m
            e_r2 = m * m + (lam + 1) * be / (lam * (al - 1))
            live = (~term[:, j]).to(torch.float64)
            g = self.gamma * live
            m1 = r[:, j] + g * e_r
            m2 = r[:, j] ** 2 + 2 * g * r[:, j] * e_r + g * g * e_r2
            mu, lam0 = t.mu[idx], t.lam[idx]
            errs.append((mu - m1) ** 2)
            spread = 0.5 * (m2 - m1 * m1).clamp_min(0)
            t.beta[idx] = t.beta[idx] + spread + lam0 * (m1 - mu) ** 2 / (2 * (lam0 + 1))
            t.mu[idx] = (lam0 * mu + m1) / (lam0 + 1)
            t.lam[idx] = lam0 + 1
            t.alpha[idx] = t.alpha[idx] + 0.5
        loss = torch.stack(errs).mean().to(torch.float32)
        return TensorDict({"loss_bql": loss}, batch_size=[])
