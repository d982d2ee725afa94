"""BEETLE (Poupart, Vlassis, Hoey & Regan 2006): point-based value iteration for Bayesian RL with
α-functions that are multivariate polynomials in the unknown transition parameters.

The Bayes-optimal value at hyper-state ``(s, n)`` (state, Dirichlet counts) is the upper envelope
``V(s, n) = max_{α ∈ Γ_s} E_{θ ~ Dir(α0 + n)}[α(θ)]`` of polynomials ``α(θ) = Σ_m c_m Π θ^{e_m}``;
the expectation of a monomial under a Dirichlet is closed form,
``E[Π_k θ_k^{e_k}] = Γ(Σ a) / Γ(Σ a + Σ e) · Π_k Γ(a_k + e_k) / Γ(a_k)`` per group. A point-based
backup at ``(s, n)`` builds for every action ``α_a(θ) = Σ_k θ_{g,k} [r(s,a,k) + γ α*_{s'_k}(θ)]``
with ``α*`` the best α-function of the next hyper-state, which raises degrees by one; the result is
projected back onto a fixed basis of monomials (all exponents of total degree ``≤ max_degree``
per group) by least squares over parameters drawn from the point's posterior.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch

from brl_torchrl.posteriors import DirichletPosterior, sample_dirichlet

__all__ = ["BeetleSolver", "monomial_basis", "dirichlet_moments"]


def monomial_basis(num_groups: int, outcomes: list[int], max_degree: int) -> torch.Tensor:
    """Exponent vectors ``[M, G·K]`` of all monomials with total degree ``≤ max_degree`` in each group
    (``outcomes[g]`` possible outcomes in group ``g``; other entries stay 0)."""
    K = max(outcomes)
    per_group = []
    for g in range(num_groups):
        kg = outcomes[g]
        exps = [e for e in itertools.product(range(max_degree + 1), repeat=kg) if sum(e) <= max_degree]
        per_group.append([tuple(e) + (0,) * (K - kg) for e in exps])
    rows = [sum(combo, ()) for combo in itertools.product(*per_group)]
    return torch.tensor(rows, dtype=torch.float64)


def dirichlet_moments(alpha: torch.Tensor, exponents: torch.Tensor) -> torch.Tensor:
    """``E[Π θ^e]`` under independent Dirichlets ``alpha [*, G, K]`` (0 = impossible outcome) for
    monomials ``exponents [M, G·K]``; returns ``[*, M]``."""
    G, K = alpha.shape[-2:]
    e = exponents.view(-1, G, K)
    a = alpha.unsqueeze(-3)  # [*, 1, G, K]
    valid = a > 0
    a_safe = torch.where(valid, a, torch.ones_like(a))
    log_num = torch.where(valid, torch.lgamma(a_safe + e) - torch.lgamma(a_safe), torch.zeros_like(a + e))
    total = alpha.sum(-1).unsqueeze(-2)  # [*, 1, G]
    log_norm = torch.lgamma(total) - torch.lgamma(total + e.sum(-1))
    return torch.exp((log_num.sum(-1) + log_norm).sum(-1))


@dataclass
class _Alpha:
    coeffs: torch.Tensor  # [M]
    action: int


class BeetleSolver:
    """Point-based value iteration over polynomial α-functions on a :class:`DirichletPosterior`.

    Args:
        posterior: the posterior model (tying structure and prior pseudo-counts); rewards are known.
        rewards: ``[S, A, K]`` on ``posterior.successors``.
        discount: γ < 1.
        max_degree: the projection basis: all monomials of total degree ``≤ max_degree`` per group.
        num_points: belief points (count vectors), collected by simulating a random policy on MDPs
            drawn from the prior (``points_horizon`` steps per trajectory: many short trajectories
            cover the belief space far better than a few long ones, which all concentrate on their
            own θ); each is paired with every state.
        num_iterations: sweeps of point-based backups over all points.
        projection_samples: parameter draws per point for the least-squares projection.
        points_per_batch: belief points backed up as one batch of tensor operations (it bounds a
            sweep's memory, ``points_per_batch · projection_samples`` draws at a time); the result does
            not depend on it.

    Examples:
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.policies import known_rewards
        >>> prior = chain(prior="tied"); posterior = DirichletPosterior.from_prior(prior)
        >>> solver = BeetleSolver(posterior, posterior.known_rewards(prior), discount=0.95, max_degree=6,
        ...                       num_points=30, num_iterations=5, seed=0)
        >>> solver.solve()  # doctest: +ELLIPSIS
        <...BeetleSolver object at ...>
    """

    def __init__(self, posterior: DirichletPosterior, rewards: torch.Tensor, *, discount: float = 0.95,
                 max_degree: int = 10, num_points: int = 200, points_horizon: int = 10,
                 num_iterations: int = 60, projection_samples: int = 256, points_per_batch: int = 64,
                 seed: int | None = None):
        if not isinstance(posterior, DirichletPosterior):
            raise TypeError(f"posterior must be a DirichletPosterior (a DirichletBelief's .posterior), "
                            f"got {type(posterior).__name__}")
        if not 0 < discount < 1:
            raise ValueError(f"discount must lie in (0, 1), got {discount}")
        for name, v in (("max_degree", max_degree), ("num_points", num_points),
                        ("points_horizon", points_horizon), ("num_iterations", num_iterations),
                        ("projection_samples", projection_samples), ("points_per_batch", points_per_batch)):
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        self.posterior = posterior
        S, A, K = posterior.successors.shape
        rewards = posterior.reward_table(rewards)
        G = posterior.num_groups
        if G > 4:
            raise ValueError(f"BEETLE's polynomial basis grows exponentially with the number of "
                             f"parameter groups; {G} groups is too many (use a tied prior)")
        self.rewards, self.discount = rewards, float(discount)
        self.alpha0 = posterior.prior_alpha.to(torch.float64)
        # on the simplex θ_last = 1 − Σ θ_others, so monomials in all K_g outcomes are linearly
        # dependent: the basis uses the first K_g − 1 possible outcomes of each group only
        order = [torch.nonzero(self.alpha0[g] > 0).squeeze(-1).tolist()[:-1] for g in range(G)]
        outcomes = [max(len(o), 1) for o in order]
        compact = monomial_basis(G, outcomes, max_degree).view(-1, G, max(outcomes))
        full = torch.zeros(compact.shape[0], G, K, dtype=torch.float64)
        for g in range(G):
            for j, k in enumerate(order[g]):
                full[:, g, k] = compact[:, g, j]
        basis = full.view(-1, G * K)
        self.basis = torch.unique(basis, dim=0)  # groups with one free outcome less may repeat rows
        self.index = {tuple(row.tolist()): i for i, row in enumerate(self.basis.long())}
        self.num_points, self.points_horizon = num_points, points_horizon
        self.num_iterations, self.projection_samples = num_iterations, projection_samples
        self.points_per_batch = points_per_batch
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.solved = False
        r_min = float(rewards[posterior.valid].min())
        self.gamma_sets: list[list[_Alpha]] = [
            [_Alpha(self._constant(r_min / (1 - self.discount)), 0)] for _ in range(S)]

    # ------------------------------------------------------------------ polynomials
    def _constant(self, value: float) -> torch.Tensor:
        c = torch.zeros(self.basis.shape[0], dtype=torch.float64)
        c[self.index[(0,) * self.basis.shape[1]]] = value
        return c

    def _evaluate(self, coeffs: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """Polynomial values at parameters ``theta [L, G, K]``: ``[L]`` (or ``[L, P]`` for ``[P, M]``)."""
        logs = torch.log(theta.clamp_min(1e-300)).reshape(theta.shape[0], -1)
        mono = torch.exp(logs @ self.basis.T)  # [L, M]
        return mono @ coeffs.T

    def act(self, states: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        """The action of the best α-function for a batch of hyper-states (``[n]``, ``[n, G, K]``)."""
        moments = dirichlet_moments(self.alpha0 + counts.to(torch.float64), self.basis)  # [n, M]
        actions = torch.zeros(states.shape[0], dtype=torch.long)
        for s in states.unique().tolist():
            rows = (states == s).nonzero().squeeze(-1)
            coeffs = torch.stack([a.coeffs for a in self.gamma_sets[s]])
            best = (moments[rows] @ coeffs.T).argmax(-1)
            acts = torch.tensor([a.action for a in self.gamma_sets[s]])
            actions[rows] = acts[best]
        return actions

    def value(self, state: int, counts: torch.Tensor) -> tuple[float, int]:
        """``(V(s, n), action)`` of the best α-function at hyper-state ``(state, counts)``."""
        moments = dirichlet_moments(self.alpha0 + counts, self.basis)
        coeffs = torch.stack([a.coeffs for a in self.gamma_sets[state]])
        scores = coeffs @ moments
        i = int(scores.argmax())
        return float(scores[i]), self.gamma_sets[state][i].action

    # ------------------------------------------------------------------ point-based backups
    def _sample_theta(self, counts: torch.Tensor, n: int) -> torch.Tensor:
        a = (self.alpha0 + counts).expand(n, *self.alpha0.shape)
        return sample_dirichlet(a, self.generator)

    def _backups(self, states: torch.Tensor, counts: torch.Tensor, cands: torch.Tensor,
                 present: torch.Tensor) -> list[_Alpha]:
        """Point-based backups at hyper-states ``(states [P], counts [P, G, K])`` against the α-sets
        ``cands [S, N, M]`` (``present [S, N]``: which rows are real), as one batch of tensor
        operations: the same parameter draws, in the same order, as backing them up one by one."""
        b, L = self.posterior, self.projection_samples
        P, (G, K), A = states.shape[0], self.alpha0.shape, b.num_actions
        # α-functions are global functions of θ (they compete at every belief), so the projection
        # is fitted on draws from the prior's support (Dirichlet(1) on the possible outcomes) mixed
        # with draws from the point's posterior, where its accuracy matters most
        broad = ((1.0 - self.alpha0) * (self.alpha0 > 0)).expand(P, L // 2, G, K)
        own = counts.unsqueeze(1).expand(P, L - L // 2, G, K)
        theta = sample_dirichlet(self.alpha0 + torch.cat([broad, own], 1), self.generator)  # [P, L, G, K]
        mono = torch.exp(torch.log(theta.clamp_min(1e-300)).reshape(P, L, -1) @ self.basis.T)  # [P, L, M]
        moments = dirichlet_moments(self.alpha0 + counts, self.basis)  # [P, M]
        # every (action, outcome) of each point: the next hyper-state's counts and its best α-function
        groups = b.group[states]  # [P, A]
        live = b.valid[states] & (self.alpha0[groups] > 0)  # [P, A, K]
        bumped = counts[:, None, None] + torch.nn.functional.one_hot(groups, G).to(counts)[:, :, None, :, None] \
            * torch.eye(K, dtype=counts.dtype)[:, None, :]  # [P, A, K, G, K]: counts + e_{g(a), k}
        moments2 = dirichlet_moments(self.alpha0 + bumped, self.basis)  # [P, A, K, M]
        nxt_states = b.successors[states].remainder(b.num_states)  # [P, A, K] (impossible ones masked)
        scores = torch.einsum("pakm,snm->pakns", moments2, cands)  # every next state's α-set at once
        scores = scores.gather(-1, nxt_states[..., None, None].expand(P, A, K, cands.shape[1], 1)).squeeze(-1)
        scores = scores.masked_fill(~present[nxt_states], -float("inf"))  # [P, A, K, N]
        nxt = cands[nxt_states, scores.argmax(-1)]  # [P, A, K, M]: α* of the next hyper-state
        future = torch.einsum("plm,pakm->palk", mono, nxt)  # α*_{s'}(θ) at each draw
        theta_ak = torch.gather(theta, 2, groups[:, None, :, None].expand(P, L, A, K)).permute(0, 2, 1, 3)
        rewards = self.rewards[states]  # [P, A, K]
        terms = theta_ak * (rewards[:, :, None] + self.discount * future)  # [P, A, L, K]
        target = torch.where(live[:, :, None], terms, torch.zeros_like(terms)).sum(-1)  # impossible k: none
        # least-squares projection of Σ_k θ_gk (r + γ α*) onto the basis, at each point's posterior
        sol = self._project(mono, target.transpose(1, 2))  # [P, M, A]
        best = torch.einsum("pma,pm->pa", sol, moments).argmax(-1)  # the first best action, as a loop's ">"
        coeffs = sol.gather(2, best[:, None, None].expand(P, sol.shape[1], 1)).squeeze(2)  # [P, M]
        return [_Alpha(c, a) for c, a in zip(coeffs.unbind(0), best.tolist(), strict=True)]

    def _padded_sets(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The α-sets' coefficients padded to one size, ``[S, N, M]``, and which rows are real."""
        n = max(len(lst) for lst in self.gamma_sets)
        cands = torch.zeros(len(self.gamma_sets), n, self.basis.shape[0], dtype=torch.float64)
        present = torch.zeros(len(self.gamma_sets), n, dtype=torch.bool)
        for s, lst in enumerate(self.gamma_sets):
            cands[s, :len(lst)] = torch.stack([x.coeffs for x in lst])
            present[s, :len(lst)] = True
        return cands, present

    def _project(self, mono: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Ridge-regularised least squares ``argmin_c ‖mono c − target‖² + λ‖c‖²`` (λ tiny: keeps
        the fit well-posed when the posterior is concentrated and monomials are nearly collinear)."""
        M = mono.shape[-1]
        mono_t = mono.transpose(-1, -2)
        scale = mono.pow(2).sum((-1, -2))[..., None, None]
        gram = mono_t @ mono + 1e-8 * torch.eye(M, dtype=mono.dtype) * scale / M
        return torch.linalg.solve(gram, mono_t @ target)

    def collect_points(self) -> list[tuple[int, torch.Tensor]]:
        """Belief points from a random policy on MDPs drawn from the prior."""
        b = self.posterior
        pts = []
        S = b.num_states
        while len(pts) < self.num_points:
            theta = self._sample_theta(torch.zeros_like(self.alpha0), 1)[0]
            s, counts = 0, torch.zeros_like(self.alpha0)
            for _ in range(self.points_horizon):
                pts.append((s, counts.clone()))
                a = int(torch.randint(b.num_actions, (1,), generator=self.generator))
                g = int(b.group[s, a])
                p = theta[g] * b.valid[s, a]
                k = int(torch.multinomial(p / p.sum(), 1, generator=self.generator))
                counts[g, k] += 1
                s = int(b.successors[s, a, k]) % S
                if len(pts) >= self.num_points:
                    break
        return pts

    def solve(self, points: list[tuple[int, torch.Tensor]] | None = None) -> "BeetleSolver":
        """Run the point-based backups. ``points``: ``(state, counts [G, K])`` pairs; by default
        the sampled beliefs paired with every state (a random policy rarely reaches the far states,
        and a state without points would keep the initial lower bound)."""
        if points is None:
            beliefs = [c for _, c in self.collect_points()]
            points = [(s, c) for c in beliefs for s in range(self.posterior.num_states)]
        states = torch.tensor([s for s, _ in points], dtype=torch.long)
        counts = torch.stack([c.to(torch.float64).reshape(self.alpha0.shape) for _, c in points])
        for _ in range(self.num_iterations):
            new_sets = [[] for _ in self.gamma_sets]
            cands, present = self._padded_sets()  # every backup of a sweep uses the previous sweep's sets
            for lo in range(0, len(points), self.points_per_batch):  # one batch of backups per chunk
                hi = lo + self.points_per_batch
                backups = self._backups(states[lo:hi], counts[lo:hi], cands, present)
                for s, alpha in zip(states[lo:hi].tolist(), backups, strict=True):
                    new_sets[s].append(alpha)
            for s, lst in enumerate(new_sets):
                if lst:
                    self.gamma_sets[s] = lst
        self.solved = True
        return self
