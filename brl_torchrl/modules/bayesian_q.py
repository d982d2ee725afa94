"""Normal-Gamma distributions over Q-values (Dearden, Friedman & Russell 1998)."""
from __future__ import annotations

import math

import torch
from torch import nn

from .tabular import _check_size, _lookup

__all__ = ["NormalGammaQTable", "student_t_cdf", "expected_excess"]


def _betacf(a: torch.Tensor, b: torch.Tensor, x: torch.Tensor, iters: int = 200) -> torch.Tensor:
    """Continued fraction of the regularised incomplete beta function (modified Lentz)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c = torch.ones_like(x)
    d = 1.0 - qab * x / qap
    d = torch.where(d.abs() < tiny, torch.full_like(d, tiny), d)
    d = 1.0 / d
    h = d.clone()
    for m in range(1, iters + 1):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = torch.where(d.abs() < tiny, torch.full_like(d, tiny), d)
        c = 1.0 + aa / c
        c = torch.where(c.abs() < tiny, torch.full_like(c, tiny), c)
        d = 1.0 / d
        h = h * d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = torch.where(d.abs() < tiny, torch.full_like(d, tiny), d)
        c = 1.0 + aa / c
        c = torch.where(c.abs() < tiny, torch.full_like(c, tiny), c)
        d = 1.0 / d
        delta = d * c
        h = h * delta
        if bool(((delta - 1.0).abs() < 1e-12).all()):
            break
    return h


def _betainc(a: torch.Tensor, b: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Regularised incomplete beta ``I_x(a, b)`` (Numerical Recipes §6.4), vectorised."""
    x = x.clamp(0.0, 1.0)
    lbeta = torch.lgamma(a + b) - torch.lgamma(a) - torch.lgamma(b)
    front = torch.exp(lbeta + a * torch.log(x.clamp_min(1e-300)) + b * torch.log((1 - x).clamp_min(1e-300)))
    direct = x < (a + 1.0) / (a + b + 2.0)
    xs = torch.where(direct, x, 1 - x)
    aa, bb = torch.where(direct, a, b), torch.where(direct, b, a)
    cf = _betacf(aa, bb, xs)
    out = torch.where(direct, front * cf / a, 1.0 - front * cf / b)
    out = torch.where(x <= 0, torch.zeros_like(out), out)
    return torch.where(x >= 1, torch.ones_like(out), out)


def student_t_cdf(z: torch.Tensor, nu: torch.Tensor) -> torch.Tensor:
    """CDF of the standard Student-t with ``nu`` degrees of freedom."""
    z, nu = torch.broadcast_tensors(z.to(torch.float64), torch.as_tensor(nu, dtype=torch.float64))
    x = nu / (nu + z * z)
    tail = 0.5 * _betainc(nu / 2, torch.full_like(nu, 0.5), x)
    return torch.where(z > 0, 1 - tail, tail)


def _student_t_pdf(z, nu):
    logc = torch.lgamma((nu + 1) / 2) - torch.lgamma(nu / 2) - 0.5 * torch.log(nu * math.pi)
    return torch.exp(logc - (nu + 1) / 2 * torch.log1p(z * z / nu))


def expected_excess(loc, scale, nu, c, upper: bool) -> torch.Tensor:
    """``E[(X − c)⁺]`` (``upper``) or ``E[(c − X)⁺]`` for ``X ~ t_ν(loc, scale)``, ``ν > 1``:
    ``(μ − c)(1 − F(z)) + σ (ν + z²)/(ν − 1) f(z)`` with ``z = (c − μ)/σ``."""
    loc, scale, nu, c = (torch.as_tensor(v, dtype=torch.float64) for v in (loc, scale, nu, c))
    z = (c - loc) / scale
    F = student_t_cdf(z, nu)
    spread = scale * (nu + z * z) / (nu - 1) * _student_t_pdf(z, nu)
    if upper:
        return (loc - c) * (1 - F) + spread
    return (c - loc) * F + spread


class NormalGammaQTable(nn.Module):
    """Per ``(s, a)``: a Normal-Gamma ``NG(μ, λ, α, β)`` over the mean ``μ_Q`` and precision ``τ`` of
    the return of taking ``a`` in ``s`` (Dearden, Friedman & Russell 1998). Stored as buffers
    ``mu, lam, alpha, beta`` of shape ``[S, A]`` (or ``[N, S, A]`` with ``num_tables=N``).

    ``E[μ_Q] = μ``; the marginal of ``μ_Q`` is Student-t with ``2α`` degrees of freedom, location
    ``μ`` and scale ``√(β / (λ α))``; ``E[R²] = μ² + (λ + 1) β / (λ (α − 1))``.
    """

    def __init__(self, num_states: int, num_actions: int, *, mu0: float = 0.0, lam0: float = 1.0,
                 alpha0: float = 1.1, beta0: float = 1.0, num_tables: int | None = None):
        super().__init__()
        _check_size("num_states", num_states)
        _check_size("num_actions", num_actions)
        if not (lam0 > 0 and alpha0 > 1 and beta0 > 0):
            raise ValueError(f"NormalGammaQTable needs lam0 > 0, alpha0 > 1, beta0 > 0; got "
                             f"{lam0}, {alpha0}, {beta0}")
        if not all(math.isfinite(float(v)) for v in (mu0, lam0, alpha0, beta0)):
            raise ValueError(f"NormalGammaQTable needs finite mu0, lam0, alpha0, beta0; got "
                             f"{mu0}, {lam0}, {alpha0}, {beta0}")
        shape = (num_states, num_actions) if num_tables is None else (num_tables, num_states, num_actions)
        for name, v in (("mu", mu0), ("lam", lam0), ("alpha", alpha0), ("beta", beta0)):
            self.register_buffer(name, torch.full(shape, float(v), dtype=torch.float64))
        self.batched = num_tables is not None

    def rows(self, name: str, observation: torch.Tensor) -> torch.Tensor:
        return _lookup(getattr(self, name), observation, self.batched)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """Posterior mean Q-values ``E[μ_Q(s, ·)]``."""
        return self.rows("mu", observation)
