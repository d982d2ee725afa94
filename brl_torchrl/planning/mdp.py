"""Tabular MDP containers, batched over leading dimensions.

Two storage forms share one interface (``expected_rewards``, ``expected_next``, ``to_dense``):

* :class:`TabularMDP` -- dense transitions ``P[..., s, a, s']``;
* :class:`SparseTabularMDP` -- successor lists ``succ[..., s, a, k]`` with probabilities
  ``prob[..., s, a, k]`` (``K`` successors per state-action, zero-probability padding allowed), the
  form used for large MDPs such as Garnets, Taxi or Dearden's maze.

Rewards are either ``r[..., s, a]`` or ``r[..., s, a, s']`` (``r[..., s, a, k]`` in the sparse form).
``terminal[..., s]`` marks absorbing states whose value is 0: entering one ends the episode (a
reward earned on the way in is part of ``r(s, a, s')``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["TabularMDP", "SparseTabularMDP", "MDPLike"]

# Absolute tolerance on each probability row's sum (independent of the number of states: a
# correctly normalised row is off by a few ulps, whatever S is).
_ROW_ATOL = {torch.float64: 1e-6, torch.float32: 1e-4, torch.float16: 1e-2, torch.bfloat16: 1e-2}


def _row_atol(dtype: torch.dtype) -> float:
    return _ROW_ATOL.get(dtype, 1e-6)


def _check_finite_nonneg(name: str, t: torch.Tensor) -> None:
    if torch.isnan(t).any():
        idx = torch.nonzero(torch.isnan(t))[0].tolist()
        raise ValueError(f"{name} contains NaN at index {tuple(idx)}")
    if name != "rewards" and (t < 0).any():
        idx = torch.nonzero(t < 0)[0].tolist()
        raise ValueError(f"{name} has a negative entry {t[tuple(idx)].item():.4g} at index {tuple(idx)}")
    if torch.isinf(t).any():
        idx = torch.nonzero(torch.isinf(t))[0].tolist()
        raise ValueError(f"{name} contains inf at index {tuple(idx)}")


def _check_rows(name: str, probs: torch.Tensor, batch_ndim: int) -> None:
    sums = probs.sum(-1)
    bad = (sums - 1).abs() > _row_atol(probs.dtype)
    if bad.any():
        idx = torch.nonzero(bad)[0].tolist()
        b, (s, a) = idx[:batch_ndim], idx[batch_ndim:]
        where = f"batch index {tuple(b)}, " if b else ""
        raise ValueError(
            f"{name}: the next-state distribution of {where}(s={s}, a={a}) sums to "
            f"{sums[tuple(idx)].item():.6g}, expected 1 (within {_row_atol(probs.dtype):g})"
        )


def _check_discount(discount, batch_shape: torch.Size | None = None):
    """Validate γ: a real number or tensor in [0, 1] whose shape broadcasts to the MDP batch
    (a batched ``[...]`` discount is supported by every solver). Returns the value to store."""
    if isinstance(discount, (str, bytes, bool)) or discount is None:
        raise ValueError(f"discount must be a number in [0, 1] (or a tensor of them), got {discount!r}")
    try:
        d = torch.as_tensor(discount, dtype=torch.float64) if not isinstance(discount, torch.Tensor) \
            else discount.detach()
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"discount must be a number in [0, 1] (or a tensor of them), got {discount!r}") from err
    if d.dtype == torch.bool or d.is_complex():
        raise ValueError(f"discount must be a real number in [0, 1], got dtype {d.dtype}")
    if not bool(torch.isfinite(d).all()):
        raise ValueError(f"discount must be finite and lie in [0, 1], got {discount}")
    if (d < 0).any() or (d > 1).any():
        raise ValueError(f"discount must lie in [0, 1], got {discount}")
    if batch_shape is not None and d.ndim:
        try:
            ok = torch.broadcast_shapes(d.shape, batch_shape) == batch_shape
        except RuntimeError:
            ok = False
        if not ok:
            raise ValueError(
                f"discount has shape {tuple(d.shape)}, which does not broadcast to the MDP batch "
                f"shape {tuple(batch_shape)} (use a scalar or a tensor of the batch shape)"
            )
    if isinstance(discount, torch.Tensor):
        return discount
    return float(discount) if d.ndim == 0 else d


class _MDPBase:
    transitions: torch.Tensor | None
    rewards: torch.Tensor
    initial: torch.Tensor
    terminal: torch.Tensor

    @property
    def discount(self) -> float | torch.Tensor:
        """γ in [0, 1]: a float, or a tensor broadcastable to ``batch_shape``. Assignments are
        validated (``ValueError`` otherwise)."""
        return self._discount

    @discount.setter
    def discount(self, value) -> None:
        batch = self.batch_shape if hasattr(self, "_batch_ndim") and hasattr(self, "rewards") else None
        self._discount = _check_discount(value, batch)

    @property
    def num_states(self) -> int:
        return self.rewards.shape[self._batch_ndim]

    @property
    def num_actions(self) -> int:
        return self.rewards.shape[self._batch_ndim + 1]

    @property
    def batch_shape(self) -> torch.Size:
        return self.rewards.shape[: self._batch_ndim]

    @property
    def dtype(self) -> torch.dtype:
        return self.rewards.dtype

    @property
    def device(self) -> torch.device:
        return self.rewards.device

    def discount_tensor(self) -> torch.Tensor:
        """The discount as a tensor broadcastable to ``[..., S]`` values."""
        d = torch.as_tensor(self.discount, dtype=self.dtype, device=self.device)
        return d.reshape(d.shape + (1,)) if d.ndim else d

    def _setup_common(self, probs: torch.Tensor, rewards, initial, terminal, discount, last: str):
        """Shared set-up of both forms: ``probs`` is ``[..., S, A, X]`` (``X`` = ``S`` or ``K``)."""
        *batch, num_states, num_actions, width = probs.shape
        self._batch_ndim = len(batch)
        rewards = torch.as_tensor(rewards, device=probs.device).to(probs.dtype)
        sa = (num_states, num_actions)
        if rewards.ndim >= 3 and rewards.shape[-3:] == (*sa, width) and (
            rewards.ndim == probs.ndim or rewards.shape[-2:] != sa
        ):
            rewards = _expand("rewards", rewards, probs.shape, len(batch))
        elif rewards.shape[-2:] == sa:
            rewards = _expand("rewards", rewards, (*batch, *sa), len(batch))
        else:
            raise ValueError(
                f"rewards must have shape [..., {num_states}, {num_actions}] or "
                f"[..., {num_states}, {num_actions}, {last}], got {tuple(rewards.shape)}"
            )
        self.rewards = rewards
        state_shape = (*batch, num_states)
        self.initial = _initial(initial, state_shape, probs.dtype, probs.device)
        self.terminal = _broadcast_terminal(terminal, state_shape, probs.device)
        self.discount = discount

    @property
    def rewards_depend_on_next_state(self) -> bool:
        return self.rewards.ndim == self._batch_ndim + 3

    def mask_terminal(self, values: torch.Tensor) -> torch.Tensor:
        """Zero the value of terminal (absorbing) states: ``values[..., s]`` or ``[..., s, a]``."""
        term = self.terminal
        if values.ndim == term.ndim + 1:
            term = term.unsqueeze(-1)
        return values.masked_fill(term, 0.0)

    def bellman_q(self, values: torch.Tensor) -> torch.Tensor:
        """``Q(s,a) = r(s,a) + γ Σ_s' P(s'|s,a) V(s')`` with terminal states fixed at 0."""
        return self.q_operator()(values)

    def q_operator(self):
        """The Bellman backup ``V ↦ Q`` as a closure, with ``r̄``, ``γ`` and the terminal mask
        computed once (what iterative solvers call every sweep)."""
        gamma = self.discount_tensor().unsqueeze(-1)
        r_bar = self.mask_terminal(self.expected_rewards())
        if not bool(self.terminal.any()):
            return lambda values: r_bar + gamma * self.expected_next(values)
        term, term_q = self.terminal, self.terminal.unsqueeze(-1)

        def backup(values: torch.Tensor) -> torch.Tensor:
            q = r_bar + gamma * self.expected_next(values.masked_fill(term, 0.0))
            return q.masked_fill(term_q, 0.0)

        return backup


def _expand(name: str, t: torch.Tensor, shape, batch_ndim: int) -> torch.Tensor:
    """``t.expand(shape)`` with a ValueError naming ``name`` when its batch does not match."""
    try:
        if t.ndim > len(shape):
            raise RuntimeError
        return t.expand(shape)
    except RuntimeError:
        event = len(shape) - batch_ndim
        raise ValueError(
            f"{name} has batch shape {tuple(t.shape[:-event]) if t.ndim > event else ()}, which does "
            f"not broadcast to the MDP batch shape {tuple(shape[:batch_ndim])} (full shape "
            f"{tuple(t.shape)}, expected [{', '.join(map(str, shape))}] or a broadcastable shape)"
        ) from None


def _broadcast_terminal(terminal, shape, device) -> torch.Tensor:
    if terminal is None:
        return torch.zeros(shape, dtype=torch.bool, device=device)
    terminal = torch.as_tensor(terminal, device=device)
    if terminal.dtype != torch.bool:
        raise ValueError(f"terminal must be a bool mask over states, got dtype {terminal.dtype}")
    if terminal.shape[-1:] != shape[-1:]:
        raise ValueError(f"terminal has shape {tuple(terminal.shape)}, expected [..., {shape[-1]}]")
    return _expand("terminal", terminal, shape, len(shape) - 1)


def _initial(initial, shape, dtype, device) -> torch.Tensor:
    num_states = shape[-1]
    if initial is None:
        init = torch.zeros(num_states, dtype=dtype, device=device)
        init[0] = 1
        return init.expand(shape)
    if isinstance(initial, int) and not isinstance(initial, bool):
        if not 0 <= initial < num_states:
            raise ValueError(f"initial state {initial} out of range [0, {num_states})")
        init = torch.zeros(num_states, dtype=dtype, device=device)
        init[initial] = 1
        return init.expand(shape)
    init = torch.as_tensor(initial, dtype=dtype, device=device)
    if init.shape[-1:] != shape[-1:]:
        raise ValueError(f"initial has shape {tuple(init.shape)}, expected [..., {num_states}]")
    _check_finite_nonneg("initial", init)
    sums = init.sum(-1)
    if ((sums - 1).abs() > _row_atol(dtype)).any():
        bad = sums[(sums - 1).abs() > _row_atol(dtype)].flatten()[0].item()
        raise ValueError(f"initial: the initial-state distribution must sum to 1, got a sum of {bad:.6g}")
    return _expand("initial", init, shape, len(shape) - 1)


@dataclass(init=False, repr=False)
class TabularMDP(_MDPBase):
    """A batch of finite MDPs with dense transition tensors.

    ``P[..., s, a, s']`` transitions, ``r[..., s, a]`` or ``r[..., s, a, s']`` rewards,
    ``initial[..., s]`` start distribution (or an int start state; default state 0),
    ``terminal[..., s]`` absorbing zero-value states, ``discount`` γ in [0, 1] (float or ``[...]``).

    Validation happens here: rows that do not sum to 1, negative/NaN entries and mismatched shapes
    raise :class:`ValueError` naming the tensor and the offending ``(s, a)``.

    Examples:
        >>> import torch
        >>> from brl_torchrl.planning import TabularMDP, value_iteration
        >>> P = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]]])
        >>> r = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
        >>> mdp = TabularMDP(P, r, discount=0.9)
        >>> round(value_iteration(mdp, stop="sup", epsilon=1e-10).values[0].item(), 4)
        9.0
    """

    def __init__(
        self,
        transitions,
        rewards,
        *,
        initial=None,
        terminal=None,
        discount: float | torch.Tensor = 1.0,
        dtype: torch.dtype | None = torch.float64,
        validate: bool = True,
    ):
        transitions = torch.as_tensor(transitions)
        dtype = dtype or (transitions.dtype if transitions.is_floating_point() else torch.float64)
        transitions = transitions.to(dtype)
        if transitions.ndim < 3 or transitions.shape[-1] != transitions.shape[-3]:
            raise ValueError(
                f"transitions must have shape [..., S, A, S], got {tuple(transitions.shape)}"
            )
        self.transitions = transitions
        self._setup_common(transitions, rewards, initial, terminal, discount, "S")
        if validate:
            self.validate()

    def validate(self) -> None:
        _check_finite_nonneg("transitions", self.transitions)
        _check_finite_nonneg("rewards", self.rewards)
        _check_rows("transitions", self.transitions, self._batch_ndim)
        _check_discount(self.discount, self.batch_shape)

    def expected_rewards(self) -> torch.Tensor:
        """``r̄(s, a) = Σ_s' P(s'|s,a) r(s,a,s')`` as ``[..., S, A]``."""
        if self.rewards_depend_on_next_state:
            return (self.transitions * self.rewards).sum(-1)
        return self.rewards

    def expected_next(self, values: torch.Tensor) -> torch.Tensor:
        """``Σ_s' P(s'|s,a) V(s')`` for ``values[..., S]`` → ``[..., S, A]``."""
        return torch.einsum("...sat,...t->...sa", self.transitions, values)

    def to_dense(self) -> "TabularMDP":
        return self

    def policy_matrix(self, policy: torch.Tensor, *, validate: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """``(P_π[..., s, s'], r_π[..., s])`` for a deterministic ``[..., S]`` (integer actions) or
        stochastic ``[..., S, A]`` (floating action probabilities) policy. The policy is checked (see
        :func:`_check_policy`) unless ``validate=False`` (a solver's own, already valid, policies)."""
        if validate:
            policy = _check_policy(policy, self.num_states, self.num_actions)
        pi = _policy_probs(policy, self.num_actions, self.dtype)
        p_pi = torch.einsum("...sa,...sat->...st", pi, self.transitions)
        r_pi = (pi * self.expected_rewards()).sum(-1)
        return p_pi, r_pi

    def to(self, *args, **kwargs) -> "TabularMDP":
        t = self.transitions.to(*args, **kwargs)
        return TabularMDP(
            t,
            self.rewards.to(*args, **kwargs),
            initial=self.initial.to(*args, **kwargs),
            terminal=self.terminal.to(t.device),
            discount=self.discount,
            dtype=t.dtype,
            validate=False,
        )

    def __getitem__(self, index) -> "TabularMDP":
        """Index the batch dimensions."""
        t = self.transitions[index]
        out = TabularMDP.__new__(TabularMDP)
        out.transitions = t
        out._batch_ndim = t.ndim - 3
        out.rewards = self.rewards[index]
        out.initial = self.initial[index]
        out.terminal = self.terminal[index]
        d = torch.as_tensor(self.discount)
        out.discount = d[index] if d.ndim else self.discount
        return out

    def __repr__(self) -> str:
        return (
            f"TabularMDP(batch={tuple(self.batch_shape)}, S={self.num_states}, "
            f"A={self.num_actions}, discount={self.discount}, dtype={self.dtype})"
        )


def _check_policy(policy, num_states: int, num_actions: int, name: str = "policy",
                  deterministic_only: bool = False) -> torch.Tensor:
    """Refuse what is not a policy of an MDP with ``num_states`` states and ``num_actions`` actions:
    a deterministic policy is an integer tensor ``[..., S]`` of actions in ``[0, A)``; a stochastic
    one a floating tensor ``[..., S, A]`` of finite, non-negative probabilities whose rows sum to 1
    (within the dtype's row tolerance). Returns the policy as a tensor."""
    kinds = (f"a deterministic policy is an integer tensor of actions [..., {num_states}]"
             + ("" if deterministic_only else
                f", a stochastic one a floating tensor of action probabilities "
                f"[..., {num_states}, {num_actions}]"))
    if not isinstance(policy, torch.Tensor):
        try:
            policy = torch.as_tensor(policy)
        except (TypeError, ValueError, RuntimeError) as err:
            raise ValueError(f"{name} must be a tensor ({kinds}), got {policy!r}") from err
    if policy.dtype == torch.bool or policy.is_complex():
        raise ValueError(f"{name} has dtype {policy.dtype}: {kinds}")
    if not policy.is_floating_point():
        if policy.shape[-1:] != (num_states,):
            raise ValueError(f"{name}: a deterministic policy must have shape [..., {num_states}] (one action "
                             f"per state), got {tuple(policy.shape)}")
        bad = (policy < 0) | (policy >= num_actions)
        if bool(bad.any()):
            idx = tuple(torch.nonzero(bad)[0].tolist())
            raise ValueError(f"{name}: action {policy[idx].item()} at index {idx} is not an action in "
                             f"[0, {num_actions})")
        return policy
    if deterministic_only:
        raise ValueError(f"{name} has dtype {policy.dtype}: {kinds}")
    if policy.shape[-2:] != (num_states, num_actions):
        raise ValueError(f"{name}: a stochastic policy must have shape [..., {num_states}, {num_actions}] "
                         f"(a deterministic policy is an integer tensor of actions [..., {num_states}]), got "
                         f"{tuple(policy.shape)}")
    finite = torch.isfinite(policy)
    if not bool(finite.all()):
        idx = tuple(torch.nonzero(~finite)[0].tolist())
        raise ValueError(f"{name}: a stochastic policy must be finite, got {policy[idx].item()} at index {idx}")
    if bool((policy < 0).any()):
        idx = tuple(torch.nonzero(policy < 0)[0].tolist())
        raise ValueError(f"{name}: a stochastic policy has a negative entry {policy[idx].item():.4g} at "
                         f"index {idx}")
    sums = policy.sum(-1)
    atol = _row_atol(policy.dtype)
    bad = (sums - 1).abs() > atol
    if bool(bad.any()):
        idx = tuple(torch.nonzero(bad)[0].tolist())
        raise ValueError(f"{name}: the action distribution at index {idx} (state s={idx[-1]}) sums to "
                         f"{sums[idx].item():.6g}, expected 1 (within {atol:g})")
    return policy


def _policy_probs(policy: torch.Tensor, num_actions: int, dtype) -> torch.Tensor:
    """``[..., S, A]`` action probabilities of a policy that :func:`_check_policy` accepts."""
    if not policy.is_floating_point():
        return torch.nn.functional.one_hot(policy.long(), num_actions).to(dtype)
    return policy.to(dtype)


@dataclass(init=False, repr=False)
class SparseTabularMDP(_MDPBase):
    """A batch of finite MDPs in successor-list form.

    ``successors[..., s, a, k]`` (long) are the ``K`` possible next states of ``(s, a)`` with
    probabilities ``probs[..., s, a, k]`` (pad with probability 0); rewards ``[..., s, a]`` or
    per successor ``[..., s, a, k]``. Backups cost ``O(S·A·K)`` instead of ``O(S²·A)``.

    Examples:
        >>> import torch
        >>> from brl_torchrl.planning import SparseTabularMDP, value_iteration
        >>> succ = torch.tensor([[[0], [1]], [[1], [1]]])
        >>> prob = torch.ones(2, 2, 1)
        >>> mdp = SparseTabularMDP(succ, prob, torch.tensor([[0.0, 0.0], [1.0, 1.0]]), discount=0.9)
        >>> round(value_iteration(mdp, stop="sup", epsilon=1e-10).values[0].item(), 4)
        9.0
    """

    def __init__(
        self,
        successors,
        probs,
        rewards,
        *,
        initial=None,
        terminal=None,
        discount: float | torch.Tensor = 1.0,
        dtype: torch.dtype | None = torch.float64,
        validate: bool = True,
    ):
        probs = torch.as_tensor(probs)
        dtype = dtype or (probs.dtype if probs.is_floating_point() else torch.float64)
        probs = probs.to(dtype)
        successors = torch.as_tensor(successors, device=probs.device)
        if successors.dtype not in (torch.int64, torch.int32):
            raise ValueError(f"successors must be an integer tensor, got dtype {successors.dtype}")
        successors = successors.long()
        if probs.ndim < 3:
            raise ValueError(f"probs must have shape [..., S, A, K], got {tuple(probs.shape)}")
        if successors.shape != probs.shape:
            successors = _expand("successors", successors, probs.shape, probs.ndim - 3)
        self.successors = successors
        self.probs = probs
        self.transitions = None
        self._setup_common(probs, rewards, initial, terminal, discount, "K")
        if validate:
            self.validate()

    @property
    def num_successors(self) -> int:
        return self.probs.shape[-1]

    def validate(self) -> None:
        _check_finite_nonneg("probs", self.probs)
        _check_finite_nonneg("rewards", self.rewards)
        bad = (self.successors < 0) | (self.successors >= self.num_states)
        if bad.any():
            idx = torch.nonzero(bad)[0].tolist()
            raise ValueError(
                f"successors: entry {self.successors[tuple(idx)].item()} at index {tuple(idx)} is "
                f"not a state in [0, {self.num_states})"
            )
        _check_rows("probs", self.probs, self._batch_ndim)
        _check_discount(self.discount, self.batch_shape)

    def expected_rewards(self) -> torch.Tensor:
        if self.rewards_depend_on_next_state:
            return (self.probs * self.rewards).sum(-1)
        return self.rewards

    def _gather(self, values: torch.Tensor) -> torch.Tensor:
        # values[..., S] -> values[..., succ[..., s, a, k]] as [..., S, A, K]
        batch = values.shape[:-1]
        succ = self.successors
        flat = values.reshape(-1, values.shape[-1]) if values.ndim > 1 else values.unsqueeze(0)
        if succ.ndim == 3:
            out = flat[:, succ.reshape(-1)].reshape(*batch, *succ.shape)
        else:
            succ = succ.expand(*batch, *succ.shape[-3:]).reshape(flat.shape[0], -1)
            out = torch.gather(flat, 1, succ).reshape(*batch, *self.successors.shape[-3:])
        return out

    def expected_next(self, values: torch.Tensor) -> torch.Tensor:
        return (self.probs * self._gather(values)).sum(-1)

    def to_dense(self) -> TabularMDP:
        shape = (*self.probs.shape[:-1], self.num_states)
        P = torch.zeros(shape, dtype=self.dtype, device=self.device)
        P.scatter_add_(-1, self.successors.expand(self.probs.shape), self.probs)
        if self.rewards_depend_on_next_state:
            R = torch.zeros(shape, dtype=self.dtype, device=self.device)
            R.scatter_add_(-1, self.successors.expand(self.probs.shape), self.probs * self.rewards)
            rewards = torch.where(P > 0, R / P.clamp_min(1e-300), torch.zeros_like(R))
        else:
            rewards = self.rewards
        return TabularMDP(
            P, rewards, initial=self.initial, terminal=self.terminal, discount=self.discount,
            dtype=self.dtype, validate=False,
        )

    def policy_matrix(self, policy: torch.Tensor, *, validate: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        return self.to_dense().policy_matrix(policy, validate=validate)

    def to(self, *args, **kwargs) -> "SparseTabularMDP":
        p = self.probs.to(*args, **kwargs)
        return SparseTabularMDP(
            self.successors.to(p.device),
            p,
            self.rewards.to(*args, **kwargs),
            initial=self.initial.to(*args, **kwargs),
            terminal=self.terminal.to(p.device),
            discount=self.discount,
            dtype=p.dtype,
            validate=False,
        )

    def __repr__(self) -> str:
        return (
            f"SparseTabularMDP(batch={tuple(self.batch_shape)}, S={self.num_states}, "
            f"A={self.num_actions}, K={self.num_successors}, discount={self.discount}, "
            f"dtype={self.dtype})"
        )


MDPLike = TabularMDP | SparseTabularMDP
