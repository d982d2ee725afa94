"""Chain-shaped domains: Chain (Strens 2000), Double-loop, RiverSwim, and the BBRL Generalised
Chain / Double-Loop distributions (Castronovo et al. 2016). Definitions and exact values: ``docs/domains.md``."""
from __future__ import annotations

import math

import torch

from ..priors import DirichletMDPPrior, successor_form

__all__ = ["chain", "double_loop", "riverswim", "generalised_chain", "generalised_double_loop"]

_CHAIN_STATES = 5


def _chain_executed(s: int, executed: int) -> tuple[int, float]:
    """Result (next state, reward) of *executing* forward (0) or back (1) in Chain."""
    if executed == 1:
        return 0, 2.0
    if s == _CHAIN_STATES - 1:
        return s, 10.0
    return s + 1, 0.0


def chain(prior: str = "full", slip: float = 0.2, alpha: float = 1.0) -> DirichletMDPPrior:
    """Chain (Strens 2000): 5 states, forward/back, the other action executed w.p. ``slip``.

    ``prior`` selects the Dirichlet structure of Poupart et al. (2006): ``"tied"`` -- one slip
    probability for every (s, a) (1 free parameter); ``"semi"`` -- one per action (2);
    ``"full"`` -- an independent Dirichlet over the 5 next states of each (s, a) (40). ``alpha``
    is the symmetric pseudo-count. The true MDP (slip 0.2) has gain 3.6768 per step.

    Examples:
        >>> from brl_torchrl.planning import average_reward
        >>> round(average_reward(chain().true_mdp()).gain.item(), 4)
        3.6768
    """
    if prior not in ("tied", "semi", "full"):
        raise ValueError(f"chain: prior must be 'tied', 'semi' or 'full', got {prior!r}")
    if isinstance(slip, bool) or not isinstance(slip, (int, float)) or not 0 <= slip <= 1:  # (and NaN)
        raise ValueError(f"chain: slip must lie in [0, 1], got {slip!r}")
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not math.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"chain: alpha must be a finite number > 0, got {alpha!r}")
    S, A = _CHAIN_STATES, 2
    if prior == "full":
        succ = torch.arange(S).view(1, 1, S).expand(S, A, S).clone()
        rewards = torch.zeros(S, A, S, dtype=torch.float64)
        theta = torch.zeros(S * A, S, dtype=torch.float64)
        for s in range(S):
            for a in range(A):
                for executed, p in ((a, 1 - slip), (1 - a, slip)):
                    s2, r = _chain_executed(s, executed)
                    rewards[s, a, s2] = r
                    theta[s * A + a, s2] += p
        group = torch.arange(S * A).view(S, A)
        alpha_t = torch.full((S * A, S), float(alpha))
    else:
        # Outcome 0 = the intended action is executed, outcome 1 = the other one (a slip).
        succ = torch.zeros(S, A, 2, dtype=torch.long)
        rewards = torch.zeros(S, A, 2, dtype=torch.float64)
        for s in range(S):
            for a in range(A):
                for k, executed in enumerate((a, 1 - a)):
                    succ[s, a, k], rewards[s, a, k] = _chain_executed(s, executed)
        if prior == "tied":
            group = torch.zeros(S, A, dtype=torch.long)
        else:
            group = torch.arange(A).expand(S, A).clone()
        G = int(group.max()) + 1
        theta = torch.tensor([[1 - slip, slip]] * G, dtype=torch.float64)
        alpha_t = torch.full((G, 2), float(alpha))
    return DirichletMDPPrior(succ, group, alpha_t, rewards, true_theta=theta, initial=0,
                             discount=0.95, name=f"chain-{prior}")


def _full_prior_of_known(succ, probs, rewards, alpha, **kw) -> DirichletMDPPrior:
    """A known MDP with an independent Dirichlet(alpha) over each (s, a)'s true successor set."""
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)) or not math.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"{kw.get('name', 'prior')}: alpha must be a finite number > 0, got {alpha!r}")
    S, A, K = succ.shape
    support = probs > 0
    alpha_t = torch.where(support, float(alpha), 0.0).reshape(S * A, K)
    theta = probs.reshape(S * A, K)
    return DirichletMDPPrior(succ, torch.arange(S * A).view(S, A), alpha_t, rewards,
                             true_theta=theta, **kw)


def double_loop(alpha: float = 1.0) -> DirichletMDPPrior:
    """Double-loop (Strens' Loop, as in Guez et al. 2012): 9 states, 2 actions, deterministic.

    The prior is a Dirichlet(``alpha``) over each (s, a)'s reachable next states (here: one, so
    the truth is known); agents that learn the structure use their own belief prior.
    Gain 0.4 (400 per 1000 steps), V*(s0) = 7.201 at γ = 0.95.
    """
    t = []
    for a in range(2):
        t.append((0, a, 1 if a == 0 else 5, 1.0, 0.0))
        for s in (1, 2, 3):
            t.append((s, a, s + 1, 1.0, 0.0))
        t.append((4, a, 0, 1.0, 1.0))
        for s in (5, 6, 7):
            t.append((s, a, s + 1, 1.0, 0.0) if a == 1 else (s, a, 0, 1.0, 0.0))
        t.append((8, a, 0, 1.0, 2.0))
    succ, probs, rewards = successor_form(9, 2, t)
    return _full_prior_of_known(succ, probs, rewards, alpha, initial=0, discount=0.95,
                                name="double-loop")


def riverswim(alpha: float = 1.0) -> DirichletMDPPrior:
    """RiverSwim (Strehl & Littman 2008, version of Osband et al. 2013): 6 states, rewards
    0.005 (left at the left end) and 1 (right at the right end). Gain 0.42862."""
    S = 6
    t = []
    for s in range(S):
        t.append((s, 0, max(s - 1, 0), 1.0, 0.005 if s == 0 else 0.0))
        r = 1.0 if s == S - 1 else 0.0
        if s == 0:
            t += [(s, 1, 0, 0.4, r), (s, 1, 1, 0.6, r)]
        elif s == S - 1:
            t += [(s, 1, s - 1, 0.4, r), (s, 1, s, 0.6, r)]
        else:
            t += [(s, 1, s - 1, 0.05, r), (s, 1, s, 0.6, r), (s, 1, s + 1, 0.35, r)]
    succ, probs, rewards = successor_form(S, 2, t)
    return _full_prior_of_known(succ, probs, rewards, alpha, initial=0, discount=0.95,
                                name="riverswim")


def _bbrl(num_states, num_actions, outcomes, known, accurate: bool, name: str) -> DirichletMDPPrior:
    """BBRL distribution builder. ``outcomes[(s, a)]`` lists the structurally possible
    ``(s', r)`` of a random (s, a) (Dirichlet(1) over them); ``known[(s, a)] = (s', r)`` is
    deterministic. The inaccurate prior puts Dirichlet weight 1 on every next state of every
    (s, a); the test distribution (what ``sample`` draws) is always the accurate one, so the
    inaccurate variant only changes ``belief_alpha``."""
    S, A = num_states, num_actions
    succ = torch.arange(S).view(1, 1, S).expand(S, A, S).clone()
    rewards = torch.zeros(S, A, S, dtype=torch.float64)
    known_probs = torch.zeros(S, A, S, dtype=torch.float64)
    group = torch.full((S, A), -1, dtype=torch.long)
    alpha_rows = []
    for (s, a), outs in outcomes.items():
        group[s, a] = len(alpha_rows)
        row = torch.zeros(S, dtype=torch.float64)
        for s2, r in outs:
            row[s2] = 1.0
            rewards[s, a, s2] = r
        alpha_rows.append(row)
    for (s, a), (s2, r) in known.items():
        known_probs[s, a, s2] = 1.0
        rewards[s, a, s2] = r
    prior = DirichletMDPPrior(succ, group, torch.stack(alpha_rows), rewards,
                              known_probs=known_probs, initial=0, discount=0.95, name=name)
    # The prior the *agent* should start from (accurate = the test distribution's).
    prior.belief_alpha = (torch.ones(S, A, S, dtype=torch.float64) if not accurate else None)
    prior.accurate = accurate
    return prior


def generalised_chain(accurate: bool = True) -> DirichletMDPPrior:
    """BBRL Generalised Chain: 5 states × 3 actions; each (s, a) splits its mass between
    "advance" (s+1; 4 stays at 4) and "back to 0"; reward 2 on arriving in 0, 10 in 4."""
    S, A = 5, 3
    rew = lambda s2: 2.0 if s2 == 0 else (10.0 if s2 == S - 1 else 0.0)  # noqa: E731
    outcomes = {}
    for s in range(S):
        for a in range(A):
            adv = min(s + 1, S - 1)
            outcomes[(s, a)] = [(adv, rew(adv)), (0, rew(0))]
    return _bbrl(S, A, outcomes, {}, accurate, "generalised-chain")


def generalised_double_loop(accurate: bool = True) -> DirichletMDPPrior:
    """BBRL Generalised Double-Loop: 9 × 2; random at state 0 (→1 or →5) and at 5, 6, 7 (→next or
    →0), the rest deterministic as in Double-loop; rewards 1 on 4→0 and 2 on 8→0."""
    outcomes, known = {}, {}
    for a in range(2):
        outcomes[(0, a)] = [(1, 0.0), (5, 0.0)]
        for s in (1, 2, 3):
            known[(s, a)] = (s + 1, 0.0)
        known[(4, a)] = (0, 1.0)
        for s in (5, 6, 7):
            outcomes[(s, a)] = [(s + 1, 0.0), (0, 0.0)]
        known[(8, a)] = (0, 2.0)
    return _bbrl(9, 2, outcomes, known, accurate, "generalised-double-loop")
