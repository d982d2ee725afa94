"""Exact planners for tabular MDPs, batched over the MDPs' leading dimensions.

All solvers accept a :class:`~brl_torchrl.planning.TabularMDP` or
:class:`~brl_torchrl.planning.SparseTabularMDP` and compute in the MDP's dtype (float64 by default).
"""
from __future__ import annotations

import importlib.util
import logging
import math
from dataclasses import dataclass

import torch

from .mdp import MDPLike, SparseTabularMDP, _check_discount, _check_policy, _policy_probs

__all__ = [
    "ConvergenceError",
    "PlanningResult",
    "FiniteHorizonResult",
    "AverageRewardResult",
    "value_iteration",
    "policy_iteration",
    "policy_evaluation",
    "finite_horizon",
    "average_reward",
    "q_values",
    "greedy_policy",
    "evaluate_policy_finite_horizon",
]

logger = logging.getLogger(__name__)

ON_CAP = ("raise", "warn")
#: The stopping threshold of an iterative solver must be at least this many machine epsilons of the
#: problem's value scale (see :func:`value_iteration`): values are bounded by that scale, so a
#: sweep-to-sweep change smaller than ``eps * scale`` is below their float resolution and the rule
#: could only be met by luck (an exact floating-point fixed point).
RESOLUTION_ULPS = 1


class ConvergenceError(RuntimeError):
    """An iterative solver reached its sweep cap (``max_iterations``) without meeting its stopping
    rule. Pass ``on_cap="warn"`` to get the best-effort result (with ``converged`` False) instead."""


def _check_on_cap(on_cap) -> str:
    if on_cap not in ON_CAP:
        raise ValueError(f"on_cap must be one of {ON_CAP}, got {on_cap!r}")
    return on_cap


def _check_resolution(solver: str, epsilon: float, factor: torch.Tensor, scale: torch.Tensor,
                      dtype: torch.dtype) -> None:
    """Refuse ``epsilon`` when the stopping threshold ``epsilon * factor`` is below
    ``RESOLUTION_ULPS * eps(dtype) * scale`` for some MDP of the batch."""
    floor = RESOLUTION_ULPS * torch.finfo(dtype).eps * scale
    bad = epsilon * factor < floor
    if bool(bad.any()):
        smallest = float((floor / factor).max())
        raise ValueError(
            f"{solver}: epsilon={epsilon:g} gives a stopping threshold below what {dtype} can "
            f"resolve for this problem's value scale ({float(scale.max()):.3g}); the smallest "
            f"allowed epsilon is {smallest:.3g} (threshold >= {RESOLUTION_ULPS} * eps * scale)"
        )


def _on_cap(solver: str, on_cap: str, done: torch.Tensor, err: torch.Tensor, threshold,
            max_iterations: int) -> None:
    if bool(done.all()):
        return
    todo = ~done
    n = int(todo.sum())
    remaining = float(err[todo].max()) if err.ndim else float(err)
    thr = torch.as_tensor(threshold).expand(done.shape)
    thr_s = float(thr[todo].min()) if thr.ndim else float(thr)
    msg = (f"{solver}: {n} of {done.numel()} MDP(s) did not converge in max_iterations="
           f"{max_iterations} sweeps (remaining error {remaining:.3g}, stopping threshold "
           f"{thr_s:.3g})")
    if on_cap == "warn":
        logger.warning(msg)
        return
    raise ConvergenceError(msg + "; raise max_iterations, loosen epsilon, or pass on_cap='warn' "
                           "for the best-effort result")


BACKENDS = ("torch", "numba", "auto")


def numba_available() -> bool:
    """Whether the numba package (the compiled backends' compiler) is installed."""
    return importlib.util.find_spec("numba") is not None


def _numba_wanted(where: str, backend: str, device: torch.device) -> bool:
    """Whether to take a compiled (numba) path for data on ``device``: never for ``"torch"``; for
    ``"auto"`` where numba is installed and the data is on the CPU; for ``"numba"`` always, or a
    ``ValueError`` saying why it cannot."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "torch":
        return False
    ok = numba_available()
    if backend == "numba" and not ok:
        raise ValueError(f"{where}: backend='numba' needs the numba package (backend='auto' falls back to torch)")
    if torch.device(device).type != "cpu":
        if backend == "numba":
            raise ValueError(f"{where}: backend='numba' runs on the CPU; the data is on {device}")
        return False
    return ok


def _numba_form(mdp: MDPLike) -> str | None:
    """``None`` when the numba kernels can solve ``mdp`` (on the CPU), else why not."""
    if not isinstance(mdp, SparseTabularMDP):
        return "the MDP is not a SparseTabularMDP"
    if mdp.dtype != torch.float64:
        return f"the MDP is {mdp.dtype}, not float64"
    if len(mdp.batch_shape) != 1 or _shared_successors(mdp) is None:
        return "the kernels take one batch dimension and one successor table [S, A, K] shared by the batch"
    term = mdp.terminal.reshape(-1, mdp.num_states)
    if term.shape[0] > 1 and not bool((term == term[0]).all()):
        return "the terminal states differ across the batch"
    d = mdp.discount
    if isinstance(d, torch.Tensor) and d.numel() != 1:
        return "the discount is batched"
    if not 0 < float(d) < 1:
        return f"the discount {float(d)} is not in (0, 1)"
    return None


def _shared_successors(mdp: SparseTabularMDP) -> torch.Tensor | None:
    """The ``[S, A, K]`` successor table every MDP of the batch shares, or ``None``."""
    succ = mdp.successors
    if succ.ndim == 3:
        return succ
    flat = succ.reshape(-1, *succ.shape[-3:]) if succ.stride(0) else succ[(0,) * (succ.ndim - 3)].unsqueeze(0)
    if flat.shape[0] > 1 and not bool((flat == flat[0]).all()):
        return None
    return flat[0]


def _use_numba(solver: str, mdp: MDPLike, backend: str) -> bool:
    if not _numba_wanted(solver, backend, mdp.device):
        return False
    why = _numba_form(mdp)
    if why is not None and backend == "numba":
        raise ValueError(f"{solver}: backend='numba' cannot solve this MDP: {why} (use backend='auto' to fall "
                         f"back to torch)")
    return why is None


def _numba_arrays(mdp: SparseTabularMDP, initial_values: torch.Tensor | None, r_bar: torch.Tensor | None = None):
    """The kernels' inputs: contiguous float64 arrays (``values`` a fresh copy the kernel overwrites;
    ``r_bar``, the terminal-masked expected rewards, when the caller has them)."""
    shape = (*mdp.batch_shape, mdp.num_states)
    if initial_values is None:
        values = torch.zeros(shape, dtype=torch.float64)
    else:
        values = initial_values.detach().to(torch.float64).expand(shape).clone()
    if r_bar is None:
        r_bar = mdp.mask_terminal(mdp.expected_rewards())
    return (_shared_successors(mdp).contiguous().numpy(), mdp.probs.detach().contiguous().numpy(),
            r_bar.detach().contiguous().numpy(), float(mdp.discount),
            mdp.terminal.reshape(-1, mdp.num_states)[0].contiguous().numpy(), values)


def _vi_status(err, threshold: float, on_cap: str, max_iterations: int) -> torch.Tensor:
    """Converged flags of a compiled value iteration from its last spans (the cap handled as
    ``on_cap`` says)."""
    err = torch.from_numpy(err)
    done = err < threshold
    _on_cap("value_iteration", on_cap, done, err, threshold, max_iterations)
    return done


def _pi_status(evals, on_cap: str, max_iterations: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(evaluations, stable)`` of a compiled policy iteration from its codes (``-1``: a singular
    evaluation, refused; ``-2``: the cap, handled as ``on_cap`` says)."""
    evals = torch.from_numpy(evals)
    if bool((evals == -1).any()):
        raise ValueError("policy_evaluation: (I - γ P_π) is singular")
    stable = evals > 0
    if not bool(stable.all()):
        _on_cap("policy_iteration", on_cap, stable, (~stable).to(torch.float64), 0.0, max_iterations)
    return torch.where(evals == -2, max_iterations, evals), stable


def _keep_torch_threads(kernel, *args):
    """Run a parallel numba kernel and restore torch's thread count afterwards: numba's OpenMP
    threading layer sets the OpenMP thread count torch shares, and every later torch op of the
    process would oversubscribe the cores."""
    threads = torch.get_num_threads()
    try:
        return kernel(*args)
    finally:
        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)


@dataclass
class PlanningResult:
    """Values ``V[..., S]``, action values ``Q[..., S, A]``, a greedy policy ``[..., S]``,
    the number of sweeps/improvement steps per MDP ``[...]`` and whether each MDP converged."""

    values: torch.Tensor
    q_values: torch.Tensor
    policy: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor

    def value_from_start(self, mdp: MDPLike) -> torch.Tensor:
        """``Σ_s μ0(s) V(s)``: the expected value of the start distribution."""
        return (mdp.initial * self.values).sum(-1)


@dataclass
class FiniteHorizonResult:
    """``values[..., t, s]`` is the optimal value with ``H - t`` steps to go (``t = 0..H``),
    ``policy[..., t, s]`` the optimal action at step ``t``; with ``finite_horizon(..., return_q=True)``,
    ``q_values[..., t, s, a]`` the action values at step ``t`` (else ``None``)."""

    values: torch.Tensor
    policy: torch.Tensor
    q_values: torch.Tensor | None = None

    def value_from_start(self, mdp: MDPLike) -> torch.Tensor:
        return (mdp.initial * self.values[..., 0, :]).sum(-1)


@dataclass
class AverageRewardResult:
    """Optimal gain ``g[...]`` (reward per step), a bias ``h[..., S]`` with ``h`` at the reference
    state equal to 0, the greedy gain-optimal policy, sweeps, and convergence flags."""

    gain: torch.Tensor
    bias: torch.Tensor
    policy: torch.Tensor
    iterations: torch.Tensor
    converged: torch.Tensor


def _check_positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return value


def _check_epsilon(epsilon) -> float:
    if (isinstance(epsilon, bool) or not isinstance(epsilon, (int, float)) or not math.isfinite(epsilon)
            or epsilon <= 0):
        raise ValueError(f"epsilon must be a positive finite number, got {epsilon!r}")
    return float(epsilon)


def _broadcasts_to(shape, target) -> bool:
    """Whether a tensor of ``shape`` broadcasts to exactly ``target``."""
    try:
        return torch.broadcast_shapes(tuple(shape), tuple(target)) == tuple(target)
    except RuntimeError:
        return False


def _check_initial_values(solver: str, initial_values, mdp: MDPLike) -> torch.Tensor | None:
    """``initial_values`` as a tensor on the MDP's device, refused unless real, finite and of a shape
    that broadcasts to the values ``[..., S]`` of the MDP batch."""
    if initial_values is None:
        return None
    shape = (*mdp.batch_shape, mdp.num_states)
    try:
        v = torch.as_tensor(initial_values, device=mdp.device)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{solver}: initial_values must be a real tensor [..., {mdp.num_states}], got "
                         f"{initial_values!r}") from err
    if v.dtype == torch.bool or v.is_complex():
        raise ValueError(f"{solver}: initial_values must be real numbers, got dtype {v.dtype}")
    if not _broadcasts_to(v.shape, shape):
        raise ValueError(f"{solver}: initial_values has shape {tuple(v.shape)}, expected [..., {mdp.num_states}] "
                         f"broadcastable to the values' shape {tuple(shape)}")
    finite = torch.isfinite(v)
    if not bool(finite.all()):
        idx = tuple(torch.nonzero(~finite)[0].tolist())
        raise ValueError(f"{solver}: initial_values must be finite, got {v[idx].item()} at index {idx}")
    return v


def q_values(mdp: MDPLike, values: torch.Tensor) -> torch.Tensor:
    """One Bellman backup: ``Q(s,a) = r̄(s,a) + γ Σ_s' P(s'|s,a) V(s')`` (terminal states: 0)."""
    return mdp.bellman_q(values)


def greedy_policy(q: torch.Tensor, atol: float = 1e-10) -> torch.Tensor:
    """``argmax_a Q(s, a)`` with ties broken towards the lowest action index (up to ``atol``)."""
    best = q.max(-1, keepdim=True).values
    near = q >= best - atol * (1 + best.abs())
    return near.to(torch.int8).argmax(-1)


def value_iteration(
    mdp: MDPLike,
    *,
    epsilon: float = 1e-6,
    stop: str = "span",
    max_iterations: int = 100_000,
    initial_values: torch.Tensor | None = None,
    on_cap: str = "raise",
    backend: str = "torch",
) -> PlanningResult:
    """Value iteration ``V_{n+1} = max_a [r̄ + γ P V_n]`` for a batch of MDPs.

    Stopping rules (Puterman 1994, §6.6):

    * ``"span"`` -- stop when ``sp(V_{n+1} - V_n) < ε(1-γ)/γ``; the greedy policy is then
      ε-optimal. ``V_{n+1}`` itself can be far from ``V*`` (by a constant: the span ignores it), so
      the values returned are the midpoint of MacQueen's bounds
      ``V_{n+1} + γ/(1-γ) · [min_s, max_s](V_{n+1} - V_n)`` (Puterman 1994, Thm 6.6.3), which lie
      within ``ε/2`` of ``V*``; terminal states keep the value 0.
    * ``"sup"`` -- stop when ``‖V_{n+1} - V_n‖∞ < ε(1-γ)/(2γ)``, so ``‖V_{n+1} - V*‖∞ < ε/2``.

    With γ = 1 (episodic tasks with terminal states) both rules use ``ε`` itself as threshold.
    Each MDP of the batch is frozen once it has converged, so its result is the one a single solve
    would give.

    Bounds: at most ``max_iterations`` sweeps. Reaching that cap without meeting the rule raises
    :class:`ConvergenceError` (``on_cap="raise"``, the default) or logs a warning and returns the
    last iterate with ``converged`` False (``on_cap="warn"``). An ``epsilon`` whose threshold is
    below float resolution is refused up front with a :class:`ValueError`: the threshold must be
    at least ``RESOLUTION_ULPS · eps(dtype) · max(1, R/(1-γ))`` with ``RESOLUTION_ULPS = 1`` and
    ``R = max |r̄|`` (``max(1, R)`` when γ = 1): a bound on the values, below whose float resolution
    sweeps differ by rounding only. In float64 with γ = 0.95 and ``R = 1`` the sup rule thus needs
    ``epsilon >= 1.7e-13``.

    ``backend``: ``"torch"`` (batched tensor sweeps, any device), ``"numba"`` (a compiled sweep loop
    per MDP, MDPs in parallel over CPU cores: the same values up to the order of the sums; for a
    float64 :class:`SparseTabularMDP` on the CPU with one batch dimension, one successor table and
    a scalar γ in (0, 1), span rule) or ``"auto"`` (numba where it applies). Many small MDPs, such
    as a belief planner's per-step solves, are dispatch-bound in torch: 2000 random 5-state MDPs
    warm-started took 6.4 ms in numba against 30 ms in torch on 2 CPU cores (policy iteration:
    2.6 ms against 12 ms).

    Examples:
        >>> from brl_envs.domains import chain
        >>> res = value_iteration(chain().true_mdp(discount=0.95), stop="sup", epsilon=1e-9)
        >>> round(res.values[0].item(), 3)
        61.379
    """
    epsilon = _check_epsilon(epsilon)
    _check_positive_int("max_iterations", max_iterations)
    _check_on_cap(on_cap)
    if stop not in ("span", "sup"):
        raise ValueError(f"stop must be 'span' or 'sup', got {stop!r}")
    initial_values = _check_initial_values("value_iteration", initial_values, mdp)
    gamma = torch.as_tensor(mdp.discount, dtype=mdp.dtype, device=mdp.device)
    gamma_b = gamma.expand(mdp.batch_shape)
    safe = torch.where(gamma_b > 0, gamma_b, torch.ones_like(gamma_b))
    one = torch.ones_like(gamma_b)
    if stop == "span":
        factor = torch.where(gamma_b < 1, (1 - gamma_b) / safe, one)
    else:
        factor = torch.where(gamma_b < 1, (1 - gamma_b) / (2 * safe), one)
    threshold = epsilon * factor
    r_bar = mdp.mask_terminal(mdp.expected_rewards())
    r_max = r_bar.abs().amax((-2, -1))
    scale = torch.where(gamma_b < 1, r_max / torch.where(gamma_b < 1, 1 - gamma_b, one), r_max)
    _check_resolution("value_iteration", epsilon, factor, scale.clamp_min(1), mdp.dtype)
    if stop == "sup" and backend == "numba":
        raise ValueError("value_iteration: backend='numba' implements the span rule only (stop='span')")
    if _use_numba("value_iteration", mdp, backend) and stop == "span":
        from ._sparse_numba import sparse_value_iteration

        succ, probs, r_np, g, term, v = _numba_arrays(mdp, initial_values, r_bar)
        thr = float(threshold.reshape(-1)[0])
        q, sweeps, err = _keep_torch_threads(sparse_value_iteration, succ, probs, r_np, g, term, thr, v.numpy(),
                                             max_iterations)
        q = torch.from_numpy(q)
        done = _vi_status(err, thr, on_cap, max_iterations)
        return PlanningResult(v, q, greedy_policy(q), torch.from_numpy(sweeps), done)
    shape = (*mdp.batch_shape, mdp.num_states)
    v = (
        torch.zeros(shape, dtype=mdp.dtype, device=mdp.device)
        if initial_values is None
        else initial_values.to(mdp.dtype).expand(shape).clone()
    )
    iterations = torch.zeros(mdp.batch_shape, dtype=torch.long, device=mdp.device)
    done = torch.zeros(mdp.batch_shape, dtype=torch.bool, device=mdp.device)
    # the last sweep's [min, max] of V_{n+1} - V_n per MDP: MacQueen's bounds for the span rule
    lo = torch.zeros(mdp.batch_shape, dtype=mdp.dtype, device=mdp.device)
    hi = torch.zeros_like(lo)
    batched = len(mdp.batch_shape) > 0
    backup = mdp.q_operator()
    last_err = torch.full(mdp.batch_shape, float("inf"), dtype=mdp.dtype, device=mdp.device)
    for _ in range(max_iterations):
        v_new = backup(v).max(-1).values
        diff = v_new - v
        d_lo, d_hi = diff.min(-1).values, diff.max(-1).values
        err = d_hi - d_lo if stop == "span" else diff.abs().max(-1).values
        if batched:
            v = torch.where(done.unsqueeze(-1), v, v_new)
            lo, hi = torch.where(done, lo, d_lo), torch.where(done, hi, d_hi)
            last_err = torch.where(done, last_err, err)
            iterations = iterations + (~done).long()
            done = done | (err < threshold)
            if bool(done.all()):
                break
        else:
            v, lo, hi, last_err = v_new, d_lo, d_hi, err
            iterations += 1
            if bool(err < threshold):
                done = err < threshold
                break
    _on_cap("value_iteration", on_cap, done, last_err, threshold, max_iterations)
    if stop == "span":
        # V* lies in V + γ/(1-γ)·[lo, hi]: return the midpoint (the γ = 1 threshold is ε itself)
        shift = torch.where(gamma_b < 1, gamma_b / torch.where(gamma_b < 1, 1 - gamma_b, 1.0) * (lo + hi) / 2,
                            torch.zeros_like(lo))
        v = mdp.mask_terminal(v + shift.unsqueeze(-1))
    q = backup(v)
    return PlanningResult(v, q, greedy_policy(q), iterations, done)


def policy_evaluation(
    mdp: MDPLike,
    policy: torch.Tensor,
) -> torch.Tensor:
    """Exact ``V^π = (I - γ P_π)^{-1} r_π`` by a batched linear solve.

    ``policy`` is deterministic ``[..., S]`` (an integer tensor of actions) or stochastic
    ``[..., S, A]`` (a floating tensor of action probabilities, rows summing to 1); anything else --
    a bool or float ``[..., S]`` tensor, an action out of range, negative or unnormalised
    probabilities -- is refused with a :class:`ValueError`. Terminal states have value 0. With
    γ = 1 the policy must reach a terminal state with probability 1 (a proper policy); otherwise the
    system is singular and a :class:`ValueError` says so.
    """
    return _solve_policy(mdp, _check_policy(policy, mdp.num_states, mdp.num_actions))


def _solve_policy(mdp: MDPLike, policy: torch.Tensor) -> torch.Tensor:
    """:func:`policy_evaluation` of a policy known to be valid (no checks: policy iteration's loop)."""
    p_pi, r_pi = mdp.policy_matrix(policy, validate=False)
    term = mdp.terminal
    p_pi = p_pi.masked_fill(term.unsqueeze(-1), 0.0)
    r_pi = r_pi.masked_fill(term, 0.0)
    gamma = mdp.discount_tensor().unsqueeze(-1)
    eye = torch.eye(mdp.num_states, dtype=mdp.dtype, device=mdp.device)
    system = eye - gamma * p_pi
    try:
        v, info = torch.linalg.solve_ex(system, r_pi.unsqueeze(-1))
    except RuntimeError as err:  # pragma: no cover - depends on the backend
        raise ValueError(f"policy_evaluation: singular system ({err})") from err
    if bool((info != 0).any()) or not bool(torch.isfinite(v).all()):
        raise ValueError(
            "policy_evaluation: (I - γ P_π) is singular -- with γ = 1 the policy must reach a "
            "terminal state with probability 1"
        )
    return v.squeeze(-1)


def policy_iteration(
    mdp: MDPLike,
    *,
    initial_policy: torch.Tensor | None = None,
    max_iterations: int = 10_000,
    on_cap: str = "raise",
    initial_values: torch.Tensor | None = None,
    backend: str = "torch",
) -> PlanningResult:
    """Howard's policy iteration: exact evaluation by linear solve, then greedy improvement,
    until the policy is stable (for every MDP of the batch).

    Sparse MDPs are densified for the ``[S, S]`` solve. The default initial policy is greedy with
    respect to the immediate reward. Improvement keeps the current action unless another is strictly
    better (up to 1e-12 relative), so the loop terminates; should it still reach
    ``max_iterations`` improvement steps, :class:`ConvergenceError` is raised (``on_cap="warn"``:
    a warning and the current policy, ``converged`` False). ``initial_values`` (instead of
    ``initial_policy``) starts from the greedy policy of those values: a warm start from a previous
    solve.

    ``backend`` as in :func:`value_iteration`: ``"numba"`` evaluates each MDP's policy by Gaussian
    elimination in a compiled loop, MDPs in parallel over CPU cores (the dense ``S x S`` solve suits
    small ``S``).

    Examples:
        >>> from brl_envs.domains import chain
        >>> res = policy_iteration(chain().true_mdp(discount=0.95))
        >>> res.policy.tolist()
        [0, 0, 0, 0, 0]
    """
    _check_positive_int("max_iterations", max_iterations)
    _check_on_cap(on_cap)
    if initial_policy is not None and initial_values is not None:
        raise ValueError("policy_iteration: give initial_policy or initial_values, not both")
    initial_values = _check_initial_values("policy_iteration", initial_values, mdp)
    if initial_policy is not None:
        initial_policy = _check_policy(initial_policy, mdp.num_states, mdp.num_actions, "initial_policy",
                                       deterministic_only=True)
        shape = (*mdp.batch_shape, mdp.num_states)
        if not _broadcasts_to(initial_policy.shape, shape):
            raise ValueError(f"policy_iteration: initial_policy has shape {tuple(initial_policy.shape)}, expected "
                             f"[..., {mdp.num_states}] broadcastable to {tuple(shape)}")
    if _use_numba("policy_iteration", mdp, backend):
        from ._sparse_numba import sparse_policy_iteration

        succ, probs, r_bar, g, term, v = _numba_arrays(mdp, initial_values)
        greedy = initial_policy is None
        shape = (*mdp.batch_shape, mdp.num_states)
        policy = (torch.zeros(shape, dtype=torch.int64) if greedy
                  else initial_policy.long().expand(shape).contiguous().clone())
        q, evals = _keep_torch_threads(sparse_policy_iteration, succ, probs, r_bar, g, term, v.numpy(),
                                       policy.numpy(), greedy, max_iterations, 1e-12)
        iterations, stable = _pi_status(evals, on_cap, max_iterations)
        return PlanningResult(v, torch.from_numpy(q), policy, iterations, stable)
    dense = mdp.to_dense()
    if initial_values is not None:
        policy = greedy_policy(dense.bellman_q(initial_values.to(mdp.dtype)))
    elif initial_policy is None:
        policy = greedy_policy(dense.mask_terminal(dense.expected_rewards()))
    else:
        policy = initial_policy.long().expand(*mdp.batch_shape, mdp.num_states).clone()
    iterations = torch.zeros(mdp.batch_shape, dtype=torch.long, device=mdp.device)
    stable = torch.zeros(mdp.batch_shape, dtype=torch.bool, device=mdp.device)
    for _ in range(max_iterations):
        v = _solve_policy(dense, policy)
        q = dense.bellman_q(v)
        current = q.gather(-1, policy.unsqueeze(-1)).squeeze(-1)
        best, best_a = q.max(-1)
        better = best > current + 1e-12 * (1 + current.abs())
        new_policy = torch.where(better, best_a, policy)
        iterations = iterations + (~stable).long()
        stable = stable | ~better.any(-1)
        policy = torch.where(stable.unsqueeze(-1), policy, new_policy)
        if bool(stable.all()):
            break
    if not bool(stable.all()):
        n_better = better.sum(-1).to(mdp.dtype)
        _on_cap("policy_iteration", on_cap, stable, n_better, 0.0, max_iterations)
    v = _solve_policy(dense, policy)
    q = dense.bellman_q(v)
    return PlanningResult(v, q, policy, iterations, stable)


def finite_horizon(mdp: MDPLike, horizon: int, *, discount: float | None = None,
                   return_q: bool = False) -> FiniteHorizonResult:
    """Backward induction ``V_t = max_a [r̄ + γ P V_{t+1}]``, ``V_H = 0``, for ``t = H-1..0``.

    Undiscounted by default (``discount=None`` uses γ = 1, the "total reward over H steps"
    criterion of the Bayesian-RL literature); pass ``discount`` to override: a number in [0, 1] or,
    as for the MDP's own discount, a tensor of them broadcastable to the MDP batch shape (one γ per
    MDP; anything else is refused with a :class:`ValueError`). Terminal states keep
    value 0. Memory is ``O(H·S)``, or ``O(H·S·A)`` with ``return_q`` (the ``Q_t`` kept as well).

    Examples:
        >>> from brl_envs.domains import chain
        >>> res = finite_horizon(chain().true_mdp(), 1000)
        >>> round(res.value_from_start(chain().true_mdp()).item(), 2)
        3665.83
    """
    _check_positive_int("horizon", horizon)
    gamma = 1.0 if discount is None else _check_discount(discount, mdp.batch_shape)
    if isinstance(gamma, torch.Tensor):
        gamma = gamma.detach().to(dtype=mdp.dtype, device=mdp.device)
        gamma = gamma.reshape(gamma.shape + (1, 1)) if gamma.ndim else gamma  # over [..., S, A]
    r = mdp.mask_terminal(mdp.expected_rewards())
    shape = (*mdp.batch_shape, mdp.num_states)
    values = torch.zeros(*mdp.batch_shape, horizon + 1, mdp.num_states, dtype=mdp.dtype,
                         device=mdp.device)
    policy = torch.zeros(*mdp.batch_shape, horizon, mdp.num_states, dtype=torch.long,
                         device=mdp.device)
    q_values = None
    if return_q:
        q_values = torch.zeros(*mdp.batch_shape, horizon, mdp.num_states, mdp.num_actions, dtype=mdp.dtype,
                               device=mdp.device)
    v = torch.zeros(shape, dtype=mdp.dtype, device=mdp.device)
    for t in range(horizon - 1, -1, -1):
        q = mdp.mask_terminal(r + gamma * mdp.expected_next(mdp.mask_terminal(v)))
        v = q.max(-1).values
        values[..., t, :] = v
        policy[..., t, :] = greedy_policy(q)
        if q_values is not None:
            q_values[..., t, :, :] = q
    return FiniteHorizonResult(values, policy, q_values)


def average_reward(
    mdp: MDPLike,
    *,
    epsilon: float = 1e-10,
    max_iterations: int = 1_000_000,
    aperiodicity: float = 0.5,
    reference_state: int = 0,
    on_cap: str = "raise",
) -> AverageRewardResult:
    """Relative value iteration for the optimal gain ``g* = max_π lim (1/T) E Σ r`` (unichain or
    communicating MDPs).

    To converge on periodic MDPs (e.g. deterministic loops) it iterates the aperiodicity
    transform ``P_τ = τ P + (1 - τ) I`` (Puterman 1994, §8.5.4), which has the same gain and
    gain-optimal policies. Stops when ``sp(V_{n+1} - V_n) < ε``; the gain is the midpoint of the
    bracket ``[min, max] (V_{n+1} - V_n)`` (divided by τ, as the iteration runs on ``τ r``).
    Discount factors are ignored. MDPs with terminal states are refused (:class:`ValueError`): the
    average-reward criterion is for processes that run forever.

    Bounds: at most ``max_iterations`` sweeps; at the cap :class:`ConvergenceError` is raised
    (``on_cap="warn"``: a warning and the best-effort result, ``converged`` False). ``epsilon`` is
    refused when ``ε·τ < RESOLUTION_ULPS · eps(dtype) · max(1, max |r̄|)``.

    Examples:
        >>> from brl_envs.domains import chain
        >>> round(average_reward(chain().true_mdp()).gain.item(), 4)
        3.6768
    """
    epsilon = _check_epsilon(epsilon)
    _check_positive_int("max_iterations", max_iterations)
    _check_on_cap(on_cap)
    if isinstance(aperiodicity, bool) or not isinstance(aperiodicity, (int, float)) or not 0 < aperiodicity <= 1:
        raise ValueError(f"aperiodicity τ must lie in (0, 1], got {aperiodicity!r}")
    if (isinstance(reference_state, bool) or not isinstance(reference_state, int)
            or not 0 <= reference_state < mdp.num_states):
        raise ValueError(f"reference_state must be a state in [0, {mdp.num_states}), got {reference_state!r}")
    if bool(mdp.terminal.any()):
        idx = torch.nonzero(mdp.terminal)[0].tolist()
        where = f" of batch index {tuple(idx[:-1])}" if len(idx) > 1 else ""
        raise ValueError(
            f"average_reward: the MDP has a terminal state (state {idx[-1]}){where}; the average-reward "
            f"criterion assumes a process that runs forever, with no terminal states (use value_iteration "
            f"or finite_horizon for episodic tasks)"
        )
    tau = aperiodicity
    r = mdp.expected_rewards()
    scale = r.abs().amax((-2, -1)).clamp_min(1)
    _check_resolution("average_reward", epsilon, torch.full_like(scale, tau), scale, mdp.dtype)
    last_err = torch.full(mdp.batch_shape, float("inf"), dtype=mdp.dtype, device=mdp.device)
    shape = (*mdp.batch_shape, mdp.num_states)
    h = torch.zeros(shape, dtype=mdp.dtype, device=mdp.device)
    done = torch.zeros(mdp.batch_shape, dtype=torch.bool, device=mdp.device)
    iterations = torch.zeros(mdp.batch_shape, dtype=torch.long, device=mdp.device)
    gain = torch.zeros(mdp.batch_shape, dtype=mdp.dtype, device=mdp.device)
    for _ in range(max_iterations):
        q = tau * (r + mdp.expected_next(h)) + (1 - tau) * h.unsqueeze(-1)
        v = q.max(-1).values
        diff = v - h
        lo, hi = diff.min(-1).values, diff.max(-1).values
        converged_now = (hi - lo) < epsilon * tau
        new_h = v - v[..., reference_state : reference_state + 1]
        h = torch.where(done.unsqueeze(-1), h, new_h)
        gain = torch.where(done, gain, (lo + hi) / (2 * tau))
        last_err = torch.where(done, last_err, hi - lo)
        iterations = iterations + (~done).long()
        done = done | converged_now
        if bool(done.all()):
            break
    _on_cap("average_reward", on_cap, done, last_err, epsilon * tau, max_iterations)
    # h is the relative value of (τ r, P_τ), which equals the bias of (r, P).
    bias = h
    q = r + mdp.expected_next(bias)
    return AverageRewardResult(gain, bias, greedy_policy(q), iterations, done)


def evaluate_policy_finite_horizon(mdp: MDPLike, policy: torch.Tensor, horizon: int) -> torch.Tensor:
    """Expected undiscounted total reward of a stationary policy over ``horizon`` steps, ``[..., S]``
    (terminal states: 0). ``policy`` as in :func:`policy_evaluation` (checked the same way)."""
    _check_positive_int("horizon", horizon)
    policy = _check_policy(policy, mdp.num_states, mdp.num_actions)
    pi = _policy_probs(policy, mdp.num_actions, mdp.dtype)
    r = mdp.mask_terminal(mdp.expected_rewards())
    v = torch.zeros(*mdp.batch_shape, mdp.num_states, dtype=mdp.dtype, device=mdp.device)
    term = mdp.terminal
    for _ in range(horizon):
        v = (pi * (r + mdp.expected_next(v))).sum(-1).masked_fill(term, 0.0)
    return v
