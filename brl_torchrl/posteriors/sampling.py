"""The one sampler of Gamma, Dirichlet, Beta and Normal-Gamma draws used by priors, posteriors and
planners (float64, an optional ``torch.Generator``, zero concentrations meaning "impossible")."""
from __future__ import annotations

import torch

__all__ = ["sample_gamma", "sample_dirichlet", "sample_beta", "sample_normal_gamma"]


def sample_gamma(concentration: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """``Gamma(α, 1)`` draws, float64; ``α = 0`` gives exactly 0 (a structurally impossible outcome).

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> sample_gamma(torch.tensor([0.0, 2.0]), g)[0].item()
        0.0
    """
    conc = torch.as_tensor(concentration).to(torch.float64)
    positive = conc > 0
    out = torch._standard_gamma(torch.where(positive, conc, torch.ones_like(conc)), generator=generator)
    return torch.where(positive, out, torch.zeros_like(out))


def sample_dirichlet(concentration: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """``Dirichlet(α)`` draws over the last dim, float64 (``α_k = 0``: ``θ_k = 0``). Tiny
    concentrations can underflow every Gamma draw to 0: the draw then falls on the largest-α outcome.

    Examples:
        >>> theta = sample_dirichlet(torch.ones(3, 4), torch.Generator().manual_seed(0))
        >>> theta.shape, bool(torch.allclose(theta.sum(-1), torch.ones(3, dtype=torch.float64)))
        (torch.Size([3, 4]), True)
    """
    conc = torch.as_tensor(concentration)
    g = sample_gamma(conc, generator)
    total = g.sum(-1, keepdim=True)
    if bool((total > 0).all()):  # no row underflowed: the fallback is not needed
        return g / total
    fallback = torch.nn.functional.one_hot(conc.argmax(-1), conc.shape[-1]).to(g)
    return torch.where(total > 0, g / total.clamp_min(1e-300), fallback)


def sample_beta(a: torch.Tensor, b: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """``Beta(a, b)`` draws as ``X / (X + Y)`` with ``X ~ Gamma(a)``, ``Y ~ Gamma(b)`` (float64)."""
    x = sample_gamma(a, generator)
    y = sample_gamma(b, generator)
    return x / (x + y).clamp_min(1e-300)


def sample_normal_gamma(mu: torch.Tensor, lam: torch.Tensor, a: torch.Tensor, b: torch.Tensor,
                        generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Draws of ``(μ, τ)`` from a Normal-Gamma: ``τ ~ Gamma(a, rate b)``, ``μ | τ ~ N(mu, 1/(lam τ))``
    (float64; ``τ`` is clamped at ``1e-300`` before the square root)."""
    tau = sample_gamma(a, generator) / torch.as_tensor(b, dtype=torch.float64)
    mu = torch.as_tensor(mu, dtype=torch.float64)
    shape = torch.broadcast_shapes(mu.shape, tau.shape)
    z = torch.randn(shape, generator=generator, dtype=torch.float64, device=tau.device)
    return mu + z / torch.sqrt(torch.as_tensor(lam, dtype=torch.float64) * tau.clamp_min(1e-300)), tau
