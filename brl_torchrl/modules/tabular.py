"""Tabular value functions and action selectors usable as TorchRL modules."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import OneHot
from torchrl.envs.utils import ExplorationType, exploration_type

from brl_torchrl.encoding import decode_observation, discrete_size

__all__ = ["TabularQFunction", "TabularValueFunction", "BoltzmannActionSelector"]


def _check_size(name, v):
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise ValueError(f"{name} must be a positive integer, got {v!r}")
    return v


def _lookup(table: torch.Tensor, observation: torch.Tensor, batched: bool, spec=None) -> torch.Tensor:
    """Rows of ``table`` (``[S, X]``, or ``[N, S, X]`` with one table per run) for index or one-hot
    observations (see :func:`decode_observation`)."""
    return _rows(table, decode_observation(observation, table.shape[-2], spec), batched)


def _rows(table: torch.Tensor, observation: torch.Tensor, batched: bool) -> torch.Tensor:
    """Rows of ``table`` at state indices."""
    S = table.shape[-2]
    if bool(((observation < 0) | (observation >= S)).any()):
        raise ValueError(f"state indices must lie in [0, {S}), got {observation.min().item()}..."
                         f"{observation.max().item()}")
    if not batched:
        return table[observation]
    N = table.shape[0]
    if observation.shape[:1] != (N,):
        raise ValueError(f"a batch of {N} tables needs observations with leading dim {N}, got "
                         f"shape {tuple(observation.shape)}")
    run = torch.arange(N, device=observation.device).view(N, *([1] * (observation.ndim - 1)))
    return table[run.expand_as(observation), observation]


class _Table(nn.Module):
    def __init__(self, shape, init: float, num_tables: int | None, tie_noise: float,
                 generator: torch.Generator | None, observation_spec=None):
        super().__init__()
        if observation_spec is not None:
            n = discrete_size(observation_spec, f"{type(self).__name__}: observation", "observation")
            if n != shape[0]:
                raise ValueError(f"observation_spec has {n} states, the table {shape[0]}")
        self.observation_spec = observation_spec
        if num_tables is not None:
            _check_size("num_tables", num_tables)
            shape = (num_tables, *shape)
        table = torch.full(shape, float(init))
        if tie_noise:
            table += tie_noise * torch.rand(shape, generator=generator)
        self.table = nn.Parameter(table)
        self.batched = num_tables is not None

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return _lookup(self.table, observation, self.batched, self.observation_spec)

    def rows(self, states: torch.Tensor) -> torch.Tensor:
        """The table's rows at state indices (already decoded, e.g. by a loss)."""
        return _rows(self.table, states.long(), self.batched)


class TabularQFunction(_Table):
    """A table ``Q[s, a]`` (an ``nn.Parameter``): ``forward(observation) -> action_value [*, A]``
    for index or one-hot observations, read through ``observation_spec`` (the env's observation spec;
    recommended, and required for integer one-hot observations such as ``GymEnv``'s). With
    ``num_tables=N`` it holds one independent table per sub-env of an ``[N]``-batched env
    (observations ``[N, ...]``), so N runs learn in parallel.
    ``tie_noise`` adds ``U(0, tie_noise)`` to the initial values so that greedy ties are broken at
    random rather than towards action 0. Wrap it in ``torchrl.modules.QValueActor`` for a greedy
    policy and add ``EGreedyModule`` or :class:`BoltzmannActionSelector` for exploration.

    Examples:
        >>> q = TabularQFunction(5, 2)
        >>> q(torch.tensor([0, 4])).shape
        torch.Size([2, 2])
        >>> TabularQFunction(5, 2, num_tables=3)(torch.tensor([0, 1, 4])).shape
        torch.Size([3, 2])
    """

    def __init__(self, num_states: int, num_actions: int, init: float = 0.0, *,
                 num_tables: int | None = None, tie_noise: float = 0.0,
                 generator: torch.Generator | None = None, observation_spec=None):
        _check_size("num_states", num_states)
        _check_size("num_actions", num_actions)
        super().__init__((num_states, num_actions), init, num_tables, tie_noise, generator, observation_spec)


class TabularValueFunction(_Table):
    """A table ``V[s]``: ``forward(observation) -> state_value [*, 1]`` (``num_tables`` as in
    :class:`TabularQFunction`)."""

    def __init__(self, num_states: int, init: float = 0.0, *, num_tables: int | None = None,
                 observation_spec=None):
        _check_size("num_states", num_states)
        super().__init__((num_states, 1), init, num_tables, 0.0, None, observation_spec)


class BoltzmannActionSelector(TensorDictModuleBase):
    """Softmax (Boltzmann) exploration: ``π(a|s) ∝ exp(Q(s,a)/τ)``; greedy under
    ``ExplorationType.DETERMINISTIC``. Reads ``action_value``, writes ``action`` in the spec's
    encoding.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> sel = BoltzmannActionSelector(Categorical(3), temperature=0.5)
        >>> td = sel(TensorDict({"action_value": torch.tensor([[0.0, 5.0, 0.0]])}, [1]))
        >>> td["action"].shape
        torch.Size([1])
    """

    def __init__(self, spec, temperature: float = 1.0, *, action_value_key="action_value",
                 action_key="action", generator: torch.Generator | None = None):
        super().__init__()
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        self._action_spec, self.temperature = spec, float(temperature)
        self.in_keys, self.out_keys = [action_value_key], [action_key]
        self.generator = generator

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        q = tensordict.get(self.in_keys[0])
        if exploration_type() == ExplorationType.DETERMINISTIC:
            action = q.argmax(-1)
        else:
            probs = torch.softmax(q / self.temperature, -1)
            action = torch.multinomial(probs.reshape(-1, q.shape[-1]), 1,
                                       generator=self.generator).reshape(q.shape[:-1])
        if isinstance(self._action_spec, OneHot):
            action = torch.nn.functional.one_hot(action, q.shape[-1]).to(self._action_spec.dtype)
        tensordict.set(self.out_keys[0], action)
        return tensordict
