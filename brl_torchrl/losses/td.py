"""Tabular temporal-difference losses: Q-learning, SARSA, expected SARSA and TD(0).

Each loss is ``½ (V_θ(x) − y)²`` with a detached target ``y``. With the default ``reduction="sum"``
each transition is weighted by ``1 / k(x)``, where ``k(x)`` is how often its entry ``x`` (the
``(s, a)`` pair, or ``s`` for TD(0), of the same table) occurs in the batch, so **one
``torch.optim.SGD(lr=α)`` step is one tabular update per entry in the batch**:
``V(x) ← V(x) + α (ȳ(x) − V(x))`` with ``ȳ(x)`` the mean target of its copies (Sutton & Barto 2018,
ch. 6). A replay batch that repeats a pair therefore never moves it by ``k·α`` (which overshoots the
target once ``k·α > 1``); a batch of distinct entries (one transition per run of a batched env) is
the plain update. ``"mean"`` and ``"none"`` are the unweighted mean / per-transition losses.
Inputs follow TorchRL's layout:
``observation``, ``action``, ``("next", "reward")``, ``("next", "observation")``,
``("next", "terminated")``; keys are configurable with ``set_keys``. Bootstrapping stops only at
``terminated``: a trial truncated by a time limit, or an inner-episode end of a BAMDP env, still
bootstraps from the next observation.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from brl_torchrl.encoding import index_in_batch
from brl_torchrl.modules.tabular import TabularQFunction, TabularValueFunction

__all__ = ["QLearningLoss", "SARSALoss", "ExpectedSARSALoss", "TD0Loss", "add_next_actions"]


def _check_gamma(gamma):
    if not 0 <= gamma <= 1:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    return float(gamma)


class _TabularTDLoss(LossModule):
    @dataclass
    class _AcceptedKeys:
        """Keys: ``observation``, ``action``, ``reward``, ``next_observation``, ``next_action``
        (SARSA), ``terminated`` (read under ``"next"``)."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        next_action: NestedKey = ("next", "action")

    default_keys = _AcceptedKeys

    def __init__(self, table, gamma: float, reduction: str = "sum"):
        super().__init__()
        if reduction not in ("sum", "mean", "none"):
            raise ValueError(f"reduction must be 'sum', 'mean' or 'none', got {reduction!r}")
        self.table_module = table
        self.gamma = _check_gamma(gamma)
        self.reduction = reduction

    @staticmethod
    def _index(value: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        """Indices from index (``[*B]`` / ``[*B, 1]``) or one-hot (``[*B, n]``, any dtype) values."""
        return index_in_batch(value, batch)

    def _entry_weights(self, entry: torch.Tensor) -> torch.Tensor:
        """``1 / k`` per transition, ``k`` = copies of its table entry in the batch (per table
        when the module holds one table per run: the runs are the leading batch dim)."""
        if self.table_module.batched:
            n_entries = int(entry.max()) + 1 if entry.numel() else 1
            run = torch.arange(entry.shape[0], device=entry.device).view(-1, *([1] * (entry.ndim - 1)))
            entry = run * n_entries + entry
        _, inverse, counts = torch.unique(entry.reshape(-1), return_inverse=True, return_counts=True)
        return (1.0 / counts.to(self.table_module.table.dtype))[inverse].reshape(entry.shape)

    def _parts(self, td: TensorDictBase):
        k = self.tensor_keys
        s = self._index(td.get(k.observation), td.batch_size)
        s2 = self._index(td.get(("next", k.observation)), td.batch_size)
        r = td.get(("next", k.reward)).reshape(s.shape).to(self.table_module.table.dtype)
        if self.table_module.batched and td.batch_dims == 0:
            raise ValueError("a batch of tables needs tensordicts with the env batch as leading dim")
        term = td.get(("next", k.terminated)).reshape(s.shape)
        return s, s2, r, term

    def _out(self, estimate, target, td, entry) -> TensorDict:
        err = estimate - target.detach()
        per = 0.5 * err.pow(2)
        if self.reduction == "sum":
            per = per * self._entry_weights(entry)
        loss = self._reduce_loss(per, tensordict=td)
        return TensorDict({"loss_td": loss, "td_error": err.detach().abs().mean()}, batch_size=[])


class QLearningLoss(_TabularTDLoss):
    """Q-learning (Watkins 1989): ``y = r + γ (1 − terminated) max_a' Q(s', a')``.

    Examples:
        >>> from tensordict import TensorDict
        >>> q = TabularQFunction(2, 2)
        >>> loss = QLearningLoss(q, gamma=0.9)
        >>> td = TensorDict({"observation": torch.tensor([0]), "action": torch.tensor([1]),
        ...     "next": {"observation": torch.tensor([1]), "reward": torch.ones(1, 1),
        ...              "terminated": torch.zeros(1, 1, dtype=torch.bool)}}, [1])
        >>> loss(td)["loss_td"].item()
        0.5
    """

    def __init__(self, qfunction: TabularQFunction, gamma: float, reduction: str = "sum"):
        if not isinstance(qfunction, TabularQFunction):
            raise TypeError(f"qfunction must be a TabularQFunction, got {type(qfunction).__name__}")
        super().__init__(qfunction, gamma, reduction)

    def _next_value(self, q_next, td):
        return q_next.max(-1).values

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        s, s2, r, term = self._parts(tensordict)
        q = self.table_module
        a = self._index(tensordict.get(self.tensor_keys.action), tensordict.batch_size)
        estimate = q.rows(s).gather(-1, a.unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            nxt = self._next_value(q.rows(s2), tensordict)
        target = r + self.gamma * (~term).to(r.dtype) * nxt
        return self._out(estimate, target, tensordict, s * q.table.shape[-1] + a)


class SARSALoss(QLearningLoss):
    """SARSA (Rummery & Niranjan 1994): ``y = r + γ (1 − terminated) Q(s', a')`` with the action
    ``a'`` actually taken next (``("next", "action")``; :func:`add_next_actions` fills it from
    ``[B, T]`` trajectories and masks the last step)."""

    def _next_value(self, q_next, td):
        a2 = self._index(td.get(self.tensor_keys.next_action), td.batch_size)
        return q_next.gather(-1, a2.reshape(*q_next.shape[:-1], 1)).squeeze(-1)


class ExpectedSARSALoss(QLearningLoss):
    """Expected SARSA (van Seijen et al. 2009): ``y = r + γ (1 − terminated) Σ_a' π(a'|s') Q(s', a')``
    under the ε-greedy policy (``epsilon``) or the Boltzmann policy (``temperature``)."""

    def __init__(self, qfunction, gamma, *, epsilon: float | None = None, temperature: float | None = None,
                 reduction: str = "sum"):
        super().__init__(qfunction, gamma, reduction)
        if (epsilon is None) == (temperature is None):
            raise ValueError("give exactly one of epsilon (ε-greedy) or temperature (Boltzmann)")
        if epsilon is not None and not 0 <= epsilon <= 1:
            raise ValueError(f"epsilon must lie in [0, 1], got {epsilon}")
        if temperature is not None and not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self.epsilon, self.temperature = epsilon, temperature

    def _next_value(self, q_next, td):
        A = q_next.shape[-1]
        if self.temperature is not None:
            pi = torch.softmax(q_next / self.temperature, -1)
        else:
            greedy = torch.nn.functional.one_hot(q_next.argmax(-1), A).to(q_next.dtype)
            pi = self.epsilon / A + (1 - self.epsilon) * greedy
        return (pi * q_next).sum(-1)


class TD0Loss(_TabularTDLoss):
    """TD(0) policy evaluation (Sutton 1988): ``y = r + γ (1 − terminated) V(s')`` on a
    :class:`TabularValueFunction`, for transitions collected under the policy being evaluated."""

    def __init__(self, value: TabularValueFunction, gamma: float, reduction: str = "sum"):
        if not isinstance(value, TabularValueFunction):
            raise TypeError(f"value must be a TabularValueFunction, got {type(value).__name__}")
        super().__init__(value, gamma, reduction)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        s, s2, r, term = self._parts(tensordict)
        v = self.table_module
        target = r + self.gamma * (~term).to(r.dtype) * v.rows(s2).squeeze(-1).detach()
        return self._out(v.rows(s).squeeze(-1), target, tensordict, s)


def add_next_actions(trajectories: TensorDictBase, action_key: NestedKey = "action",
                     mask_key: NestedKey = "sarsa_mask") -> TensorDictBase:
    """For ``[B, T]`` trajectories, set ``("next", action_key)`` to the action of step ``t+1``
    and a boolean ``mask_key`` that is False where it is unknown (the last step, and steps after
    which the env was reset). Pass ``loss.loss_mask_key = mask_key`` (or reduce by hand)."""
    a = trajectories.get(action_key)
    nxt = torch.cat([a[:, 1:], a[:, -1:]], 1)
    trajectories.set(("next", action_key), nxt)
    done = trajectories.get(("next", "done")).reshape(a.shape[:2])
    mask = torch.ones(a.shape[:2], dtype=torch.bool, device=a.device)
    mask[:, -1] = False
    mask &= ~done
    trajectories.set(mask_key, mask)
    return trajectories
