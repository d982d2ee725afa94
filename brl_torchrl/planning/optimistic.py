"""Optimistic planners over tabular models: UCRL2's extended value iteration and the exploration-
function value iteration of active ADP. Batched over models, float64, successor form."""
from __future__ import annotations

import torch

from .mdp import SparseTabularMDP
from .solvers import _check_on_cap, _on_cap

__all__ = ["extended_value_iteration", "exploration_value_iteration"]


def extended_value_iteration(successors: torch.Tensor, valid: torch.Tensor, p_hat: torch.Tensor,
                             rewards: torch.Tensor, radius: torch.Tensor, threshold: torch.Tensor,
                             max_iterations: int = 5000, on_cap: str = "raise") -> torch.Tensor:
    """Extended value iteration (Jaksch, Ortner & Auer 2010, Fig. 2): undiscounted value iteration
    over every transition row within ``‖p − p̂(s,a)‖₁ ≤ radius(s,a)``; the inner maximisation puts
    ``radius/2`` extra mass on the best successor and removes it from the worst ones. Stops per
    model when ``sp(V' − V) < threshold``.

    Args:
        successors, valid: ``[S, A, K]`` successor structure and possible outcomes.
        p_hat: ``[m, S, A, K]`` empirical models; ``rewards``: ``[m, S, A]`` optimistic rewards.
        radius: ``[m, S, A]`` L1 radii; ``threshold``: ``[m]`` stopping thresholds.
        max_iterations: the sweep cap; a model still above its threshold there raises
            :class:`ConvergenceError` (``on_cap="raise"``), or is logged and returned as it stands
            (``on_cap="warn"``, what a per-step planner such as UCRL2 asks for).

    Returns optimistic ``Q [m, S, A]``.

    Examples:
        >>> succ = torch.tensor([[[0, 1]], [[1, 0]]]); valid = torch.ones(2, 1, 2, dtype=torch.bool)
        >>> p = torch.full((1, 2, 1, 2), 0.5, dtype=torch.float64)
        >>> r = torch.tensor([[[0.0], [1.0]]], dtype=torch.float64)
        >>> q = extended_value_iteration(succ, valid, p, r, torch.full((1, 2, 1), 1.0, dtype=torch.float64),
        ...                              torch.tensor([1e-6]))
        >>> round(float(q[0, 1, 0] - q[0, 0, 0]), 3)  # both rows go to 1 w.p. 1 (1/2 + radius/2): Q = [1, 2]
        1.0
    """
    on_cap = _check_on_cap(on_cap)
    m, S, A, K = p_hat.shape
    v = torch.zeros(m, S, dtype=torch.float64, device=p_hat.device)
    threshold = threshold.to(torch.float64)
    done = torch.zeros(m, dtype=torch.bool, device=p_hat.device)
    flat_succ = successors.reshape(-1)
    q = None
    span = torch.full((m,), float("inf"), dtype=torch.float64, device=p_hat.device)
    for _ in range(max_iterations):
        vals = v[:, flat_succ].reshape(m, S, A, K)
        vals = torch.where(valid, vals, torch.full((), -1e30, dtype=vals.dtype))
        order = vals.argsort(-1, descending=True)
        p_sorted = p_hat.gather(-1, order)
        top = (p_sorted[..., :1] + radius.unsqueeze(-1) / 2).clamp_max(1.0)
        rest = p_sorted[..., 1:]
        excess = top.squeeze(-1) + rest.sum(-1) - 1.0
        # remove the excess from the lowest-valued successors first
        tail = rest.flip(-1).cumsum(-1).flip(-1) - rest  # mass strictly below each entry
        take = (excess.unsqueeze(-1) - tail).clamp_min(0)
        rest = (rest - take).clamp_min(0)
        p_opt = torch.cat([top, rest], -1)
        ev = (p_opt * vals.gather(-1, order).clamp_min(-1e29)).sum(-1)
        q = rewards + ev
        v_new = q.max(-1).values
        diff = v_new - v
        span = torch.where(done, span, diff.max(-1).values - diff.min(-1).values)
        v_new = v_new - v_new.min(-1, keepdim=True).values  # keep the values bounded
        v = torch.where(done.unsqueeze(-1), v, v_new)
        done |= span < threshold
        if bool(done.all()):
            break
    _on_cap("extended_value_iteration", on_cap, done, span, threshold, max_iterations)
    return q


def exploration_value_iteration(mdp: SparseTabularMDP, optimistic: torch.Tensor, optimistic_value: float,
                                epsilon: float = 1e-3, max_iterations: int = 5000,
                                initial_values: torch.Tensor | None = None,
                                on_cap: str = "raise") -> tuple[torch.Tensor, torch.Tensor]:
    """Value iteration with Russell & Norvig's exploration function (AIMA §21.3):
    ``Q⁺(s,a) = R⁺`` where ``optimistic[..., s, a]`` (tried fewer than ``N_e`` times), else
    ``r̄(s,a) + γ Σ_s' P(s'|s,a) V⁺(s')``; span stopping rule ``sp(V_k − V_{k−1}) < ε(1−γ)/γ``, and the
    values returned are MacQueen's midpoint ``V_k + γ/(1−γ)·(max + min)(V_k − V_{k−1})/2``, within ``ε/2``
    of ``V⁺`` in sup norm (an optimistic pair read as a move to an absorbing state of fixed value
    ``R⁺``, whose difference 0 joins the max, the min and the span); ``Q⁺`` from them by one more
    backup. At ``max_iterations`` sweeps without meeting it: :class:`ConvergenceError`
    (``on_cap="raise"``) or a logged warning and the values as they stand (``on_cap="warn"``).

    Returns ``(Q⁺ [*B, S, A], V⁺ [*B, S])``.

    Examples:
        >>> from brl_envs.domains import chain
        >>> mdp = chain().true_mdp(discount=0.95)
        >>> q, v = exploration_value_iteration(mdp, torch.zeros(5, 2, dtype=torch.bool), 0.0, epsilon=1e-9)
        >>> int(q[0].argmax())  # nothing optimistic: the ordinary greedy action (forward)
        0
    """
    gamma = mdp.discount
    r_bar = mdp.expected_rewards()
    v = initial_values if initial_values is not None else torch.zeros(r_bar.shape[:-1], dtype=r_bar.dtype,
                                                                      device=r_bar.device)
    on_cap = _check_on_cap(on_cap)
    threshold = epsilon * (1 - gamma) / gamma
    # an optimistic pair is a move to an absorbing state worth R⁺ for ever, whose value never
    # changes: its difference 0 belongs in the span and the midpoint of every MDP that has one
    fixed = torch.broadcast_to(optimistic, r_bar.shape).flatten(-2).any(-1)
    q = None
    span = torch.full(v.shape[:-1], float("inf"), dtype=v.dtype, device=v.device)

    def backup(values):  # terminal states are worth 0, whatever their counts: the episode ends there
        backed_up = r_bar + gamma * mdp.expected_next(mdp.mask_terminal(values))
        return mdp.mask_terminal(torch.where(optimistic, optimistic_value, backed_up))

    for _ in range(max_iterations):
        q = backup(v)
        v_new = q.max(-1).values
        diff = v_new - v
        v = v_new
        lo, hi = diff.min(-1).values, diff.max(-1).values
        lo, hi = torch.where(fixed, lo.clamp_max(0), lo), torch.where(fixed, hi.clamp_min(0), hi)
        span = hi - lo
        if bool((span < threshold).all()):
            break
    _on_cap("exploration_value_iteration", on_cap, span < threshold, span, threshold, max_iterations)
    if q is None:  # max_iterations=0 with on_cap="warn": the initial values as they are
        return backup(v), v
    mid = gamma / (1 - gamma) * (hi + lo) / 2
    v = mdp.mask_terminal(v + mid.unsqueeze(-1))
    return backup(v), v
