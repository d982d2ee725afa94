"""PEARL's permutation-invariant context encoder (Rakelly, Zhou, Quillen, Finn & Levine, ICML 2019).

Each transition ``c_n = (s, a, r[, s′])`` of a task's context gives a Gaussian factor
``Ψ(z | c_n) = N(μ_n, diag σ²_n)``; the posterior is their product with the prior ``N(0, I)``:

    precision  1/σ² = 1 + Σ_n 1/σ²_n,     mean  μ = σ² Σ_n μ_n / σ²_n,

which does not depend on the order of the context and depends on it only through the two sums (the
sufficient statistics :class:`~brl_torchrl.beliefs.PEARLPosterior` carries online).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from brl_torchrl.modules.varibad import _check_size, mlp

__all__ = ["ContextEncoder", "product_of_gaussians", "posterior_from_statistics", "prior_kl", "sample_latent"]


def posterior_from_statistics(precision: torch.Tensor, weighted_mean: torch.Tensor, *, prior: bool = True
                              ) -> tuple[torch.Tensor, torch.Tensor]:
    """``(mean, var)`` of the product of Gaussian factors from their sums ``Σ 1/σ²_n`` (``precision``) and
    ``Σ μ_n/σ²_n`` (``weighted_mean``), times the prior ``N(0, I)`` when ``prior`` (PEARL's reference
    leaves the prior out of the product; then an empty context gives the prior).

    Examples:
        >>> mean, var = posterior_from_statistics(torch.tensor([3.0]), torch.tensor([6.0]))
        >>> mean.item(), var.item()
        (1.5, 0.25)
    """
    total = precision + 1.0 if prior else precision
    empty = total <= 0
    var = torch.where(empty, torch.ones_like(total), 1.0 / torch.where(empty, torch.ones_like(total), total))
    mean = torch.where(empty, torch.zeros_like(weighted_mean), var * weighted_mean)
    return mean, var


def product_of_gaussians(mean: torch.Tensor, var: torch.Tensor, mask: torch.Tensor | None = None, *,
                         prior: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """The product of the factors ``N(mean[..., n, :], var[..., n, :])`` over the context dim ``-2``
    (where ``mask[..., n]``, if given), with the prior ``N(0, I)`` when ``prior``: ``(mean, var)`` of
    shape ``[..., latent_dim]``.

    Examples:
        >>> m, v = product_of_gaussians(torch.tensor([[1.0], [3.0]]), torch.tensor([[1.0], [1.0]]))
        >>> round(m.item(), 4), round(v.item(), 4)     # precision 1 + 1 + 1, mean (1 + 3) / 3
        (1.3333, 0.3333)
    """
    if mean.shape != var.shape or mean.ndim < 2:
        raise ValueError(f"product_of_gaussians: mean and var must have the same shape [..., C, D], got "
                         f"{tuple(mean.shape)} and {tuple(var.shape)}")
    precision = 1.0 / var
    if mask is not None:
        if mask.shape != mean.shape[:-1]:
            raise ValueError(f"product_of_gaussians: mask must have shape {tuple(mean.shape[:-1])}, got "
                             f"{tuple(mask.shape)}")
        precision = precision * mask.unsqueeze(-1).to(precision.dtype)
    return posterior_from_statistics(precision.sum(-2), (precision * mean).sum(-2), prior=prior)


def prior_kl(mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """``KL(N(mean, diag var) || N(0, I)) = ½ Σ_d (var + mean² − 1 − log var)``, summed over the last dim.

    Examples:
        >>> prior_kl(torch.tensor([1.0, 0.0]), torch.tensor([1.0, 1.0])).item()
        0.5
    """
    return 0.5 * (var + mean.pow(2) - 1.0 - var.log()).sum(-1)


def sample_latent(mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
    """``z = mean + sqrt(var) · ε``, ``ε ~ N(0, I)``: a reparameterised sample (gradients reach ``mean`` and
    ``var``).

    Examples:
        >>> sample_latent(torch.zeros(3, 5), torch.ones(3, 5)).shape
        torch.Size([3, 5])
    """
    return mean + var.sqrt() * torch.randn_like(mean)


class ContextEncoder(nn.Module):
    """PEARL's context encoder: an MLP from one transition to a Gaussian factor over the task latent ``z``,
    and their product (:func:`product_of_gaussians`) as the posterior ``q(z | c)``.

    The factor of ``c_n = [s, a, r(, s′)]`` is ``(μ_n, σ²_n) = (f(c_n)[:D], softplus(f(c_n)[D:]))``
    (``σ²_n ≥ min_var``). Discrete actions given as indices are one-hot encoded.

    Args:
        obs_dim, action_dim: sizes of ``s`` and of ``a`` (the number of actions when discrete).
        latent_dim: ``D`` (PEARL: 5).
        layers: the MLP's hidden widths (PEARL: 200-200-200).
        discrete_actions: actions arrive as indices (or one-hot vectors) of ``action_dim`` actions.
        next_observation: whether ``s′`` is part of a transition (PEARL feeds it for the tasks whose
            reward depends on it alone, e.g. Walker/Hopper random parameters).
        prior: multiply the prior ``N(0, I)`` into the posterior (``False``: the reference's product of
            the factors alone).
        min_var: the factors' variance floor.

    Examples:
        >>> enc = ContextEncoder(obs_dim=2, action_dim=2, latent_dim=5, layers=[32])
        >>> ctx = enc.features(torch.zeros(4, 10, 2), torch.zeros(4, 10, 2), torch.zeros(4, 10, 1))
        >>> mean, var = enc(ctx)          # 4 tasks, 10 transitions each
        >>> mean.shape, bool((var <= 1).all())
        (torch.Size([4, 5]), True)
    """

    def __init__(self, obs_dim: int, action_dim: int, latent_dim: int = 5, layers: Sequence[int] = (200, 200, 200),
                 *, discrete_actions: bool = False, next_observation: bool = False, prior: bool = True,
                 min_var: float = 1e-7):
        super().__init__()
        self.obs_dim = _check_size("obs_dim", obs_dim, 1)
        self.action_dim = _check_size("action_dim", action_dim, 1)
        self.latent_dim = _check_size("latent_dim", latent_dim, 1)
        if not min_var > 0:
            raise ValueError(f"min_var must be > 0, got {min_var!r}")
        self.discrete_actions, self.next_observation, self.prior = discrete_actions, next_observation, prior
        self.min_var = float(min_var)
        self.in_dim = obs_dim * (2 if next_observation else 1) + action_dim + 1
        self.net = mlp(self.in_dim, layers, 2 * latent_dim)

    # ------------------------------------------------------------------ inputs
    def features(self, observation: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
                 next_observation: torch.Tensor | None = None) -> torch.Tensor:
        """The transition vectors ``[..., in_dim]`` (``reward`` is ``[..., 1]``)."""
        batch = observation.shape[:-1]
        index = action.shape == batch or (action.shape == (*batch, 1) and self.action_dim > 1)
        if self.discrete_actions and index and not action.is_floating_point():
            action = nn.functional.one_hot(action.reshape(batch).long(), self.action_dim)
        parts = [observation.float(), action.float().reshape(*batch, self.action_dim),
                 reward.float().reshape(*batch, 1)]
        if self.next_observation:
            if next_observation is None:
                raise ValueError("ContextEncoder(next_observation=True) needs the next observation")
            parts.append(next_observation.float())
        x = torch.cat(parts, -1)
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"ContextEncoder: a transition has {x.shape[-1]} features, the encoder was built for "
                             f"{self.in_dim} (obs_dim={self.obs_dim}, action_dim={self.action_dim}"
                             f"{', with s′' if self.next_observation else ''})")
        return x

    def features_of(self, transitions: TensorDictBase, *, observation_key="observation", action_key="action",
                    reward_key="reward", next_observation_key=None) -> torch.Tensor:
        """:meth:`features` of a tensordict of transitions (``("next", reward_key)``; ``s′`` from
        ``("next", "final_observation")`` when present, else ``("next", observation_key)``)."""
        nxt = transitions.get("next")
        s2 = None
        if self.next_observation:
            nk = next_observation_key or ("final_observation" if "final_observation" in nxt.keys()
                                          else observation_key)
            s2 = nxt.get(nk)
        return self.features(transitions.get(observation_key), transitions.get(action_key), nxt.get(reward_key),
                             s2)

    # ------------------------------------------------------------------ factors and posterior
    def factors(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each transition's factor ``(μ_n, σ²_n)``, ``[..., D]`` each."""
        out = self.net(context)
        mean, raw = out.split(self.latent_dim, -1)
        return mean, nn.functional.softplus(raw).clamp_min(self.min_var)

    def statistics(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each transition's contribution ``(1/σ²_n, μ_n/σ²_n)`` to the posterior's sufficient statistics."""
        mean, var = self.factors(context)
        return 1.0 / var, mean / var

    def forward(self, context: torch.Tensor, mask: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """The posterior ``q(z | c)`` of a context ``[..., C, in_dim]``: ``(mean, var)``, ``[..., D]``."""
        mean, var = self.factors(context)
        return product_of_gaussians(mean, var, mask, prior=self.prior)

    def posterior(self, precision: torch.Tensor, weighted_mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, var)`` from summed statistics (see :func:`posterior_from_statistics`)."""
        return posterior_from_statistics(precision, weighted_mean, prior=self.prior)
