"""Taxi (from gymnasium's ``Taxi-v3`` tables), Bernoulli bandits and random Dirichlet MDPs."""
from __future__ import annotations

import math

import torch

from ..priors import BetaRewards, DirichletMDPPrior, NormalGammaRewards, successor_form
from .chains import _full_prior_of_known

__all__ = ["taxi", "bernoulli_bandit", "random_dirichlet_mdp"]


def _taxi_tables():
    from gymnasium.envs.toy_text.taxi import TaxiEnv

    # gymnasium >= 1.3 registers only Taxi-v4, whose deterministic tables (is_rainy=False,
    # fickle_passenger=False) are Taxi-v3's; v4 only fixed the stochastic variants.
    env = TaxiEnv(is_rainy=False, fickle_passenger=False)
    S, A = env.observation_space.n, env.action_space.n
    t, terminal = [], torch.zeros(S, dtype=torch.bool)
    for s in range(S):
        for a in range(A):
            for p, s2, r, done in env.P[s][a]:
                t.append((s, a, int(s2), float(p), float(r)))
                if done:
                    terminal[int(s2)] = True
    initial = torch.as_tensor(env.initial_state_distrib, dtype=torch.float64)
    env.close()
    return S, A, t, terminal, initial


# taxi moves of the navigation actions 0-3 (south, north, east, west) and the "stay" outcome
_TAXI_MOVES = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))


def _taxi_encode(row, col, passenger, destination):
    return ((row * 5 + col) * 5 + passenger) * 4 + destination


def taxi(prior: str = "structural", alpha: float = 1.0) -> DirichletMDPPrior:
    """Taxi (Dietterich 1998) built from gymnasium's ``Taxi-v3`` transition tables: 500 states,
    6 actions, +20 delivery, −10 illegal pickup/drop-off, −1 otherwise. A delivery enters a
    terminal state (passenger at its destination); the start distribution is gymnasium's.

    ``prior="structural"``: a Dirichlet(``alpha``) over each (s, a)'s true successor (the model is
    known). ``prior="factored"``: the navigation factoring of the seed slides -- the 4 moves from a
    taxi cell share one Dirichlet over {stay, south, north, east, west} across all 20
    passenger/destination configurations (100 navigation groups instead of 400 · 4 rows), while
    pick-up and drop-off have a Dirichlet over the passenger's next location per (s, a).
    """
    if prior not in ("structural", "factored"):
        raise ValueError(f"taxi: prior must be 'structural' or 'factored', got {prior!r}")
    S, A, t, terminal, initial = _taxi_tables()
    if prior == "structural":
        succ, probs, rewards = successor_form(S, A, t)
        return _full_prior_of_known(succ, probs, rewards, alpha, initial=initial, terminal=terminal,
                                    discount=0.95, name="taxi")
    K = 5
    succ = torch.full((S, A, K), -1, dtype=torch.long)
    group = torch.zeros(S, A, dtype=torch.long)
    for row in range(5):
        for col in range(5):
            for p in range(5):
                for d in range(4):
                    s = _taxi_encode(row, col, p, d)
                    for a in range(A):
                        if a < 4:
                            group[s, a] = (row * 5 + col) * 4 + a
                            for k, (dr, dc) in enumerate(_TAXI_MOVES):
                                r2, c2 = row + dr, col + dc
                                if 0 <= r2 < 5 and 0 <= c2 < 5:
                                    succ[s, a, k] = _taxi_encode(r2, c2, p, d)
                        else:
                            group[s, a] = 100 + s * 2 + (a - 4)
                            for k in range(K):
                                succ[s, a, k] = _taxi_encode(row, col, k, d)
    G = 100 + 2 * S
    rewards = torch.zeros(S, A, K, dtype=torch.float64)
    theta = torch.zeros(G, K, dtype=torch.float64)
    for s, a, s2, _p, r in t:
        ks = (succ[s, a] == s2).nonzero()
        if len(ks) != 1:
            raise AssertionError(f"taxi tables: ({s}, {a}) -> {s2} is outside the factoring")
        k = int(ks[0])
        rewards[s, a, k] = r
        g = int(group[s, a])
        if theta[g].sum() > 0 and theta[g, k] != 1:
            raise AssertionError("taxi tables: navigation differs across passenger configurations")
        theta[g, k] = 1.0
    possible = torch.zeros(G, K, dtype=torch.bool)
    possible.index_put_((group.reshape(-1),), (succ >= 0).reshape(-1, K), accumulate=True)
    alpha_t = torch.where(possible, float(alpha), 0.0)
    succ = torch.where(succ >= 0, succ, torch.arange(S).view(S, 1, 1).expand(S, A, K))
    return DirichletMDPPrior(succ, group, alpha_t, rewards, true_theta=theta, initial=initial,
                             terminal=terminal, discount=0.95, name="taxi-factored")


def bernoulli_bandit(num_arms: int = 2, alpha: float = 1.0, beta: float = 1.0,
                     means=None) -> DirichletMDPPrior:
    """k-armed Bernoulli bandit with independent Beta(``alpha``, ``beta``) priors on the arm means:
    one state, ``num_arms`` actions, reward 1 w.p. ``θ_a``. ``means`` fixes the true arm means."""
    if isinstance(num_arms, bool) or not isinstance(num_arms, int) or num_arms < 1:
        raise ValueError(f"bernoulli_bandit: num_arms must be a positive integer, got {num_arms!r}")
    succ = torch.zeros(1, num_arms, 1, dtype=torch.long)
    group = torch.full((1, num_arms), -1)
    true_means = None
    if means is not None:
        true_means = torch.as_tensor(means, dtype=torch.float64)
        if true_means.numel() != num_arms or true_means.ndim > 2:
            raise ValueError(f"bernoulli_bandit: means must give one mean per arm ({num_arms}), got "
                             f"{true_means.numel()} (shape {tuple(true_means.shape)})")
        true_means = true_means.reshape(1, num_arms)
        if not bool(((true_means >= 0) & (true_means <= 1)).all()):  # (NaN too)
            raise ValueError(f"bernoulli_bandit: means must lie in [0, 1], got {true_means.flatten().tolist()}")
    return DirichletMDPPrior(
        succ, group, torch.zeros(0, 1), torch.zeros(1, num_arms, 1),
        known_probs=torch.ones(1, num_arms, 1),
        reward_prior=BetaRewards(torch.full((1, num_arms), float(alpha)),
                                 torch.full((1, num_arms), float(beta))),
        true_reward_means=true_means, discount=1.0, name=f"bernoulli-bandit-{num_arms}",
    )


def random_dirichlet_mdp(num_states: int = 10, num_actions: int = 5,
                         concentration: float | None = None, reward_mu0: float = 1.0, reward_lam: float = 1.0,
                         reward_a: float = 1.0, reward_b: float = 1.0) -> DirichletMDPPrior:
    """Osband et al.'s (2013) random MDPs: transitions ``Dirichlet(1/S)`` for every (s, a) (or
    ``concentration``), Gaussian rewards with a Normal-Gamma prior (μ0 = 1, λ = 1, a = b = 1 by
    default: precision ``τ ~ Gamma(a, rate b)``, mean ``μ ~ N(μ0, 1/(λτ))``). Large equal ``a = b``
    fix the noise variance at 1 (``τ ≈ 1``), so that only the means are unknown."""
    for field, value in (("num_states", num_states), ("num_actions", num_actions)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"random_dirichlet_mdp: {field} must be a positive integer, got {value!r}")
    S, A = num_states, num_actions
    c = 1.0 / S if concentration is None else concentration
    if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or c <= 0:
        raise ValueError(f"random_dirichlet_mdp: concentration must be a finite number > 0, got {c!r}")
    succ = torch.arange(S).view(1, 1, S).expand(S, A, S).clone()
    return DirichletMDPPrior(
        succ, torch.arange(S * A).view(S, A), torch.full((S * A, S), float(c)),
        torch.zeros(S, A, S), reward_prior=NormalGammaRewards(reward_mu0, reward_lam, reward_a, reward_b),
        initial=0,
        discount=0.95, name=f"random-mdp-{S}x{A}",
    )
