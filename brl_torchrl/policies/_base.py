"""What the belief policies share: reading a :class:`~brl_torchrl.beliefs.DirichletBelief`'s entries
from the tensordict, and carrying their own per-sub-env state in it.

Policy state lives in the tensordict, never in the policy object: a policy reads its state at
time ``t`` from the root of the tensordict and writes the state for ``t + 1`` under ``"next"``, as
TorchRL's recurrent modules do. The env declares and zero-initialises the state through the primer
of :meth:`StatefulPolicy.make_tensordict_primer`, and ``is_init`` (TorchRL's ``InitTracker``) marks
a trial start, where the state is started afresh. ``Collector(..., auto_register_policy_transforms=True)``
adds both transforms; by hand, ``env.append_transform(get_env_transforms_from_module(policy))``.
The policy therefore runs unchanged in multi-process collectors and under partial resets.
"""
from __future__ import annotations

import functools

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import TensorDictPrimer

from brl_torchrl.beliefs.dirichlet import DirichletBelief
from brl_torchrl.encoding import from_index, to_index
from brl_torchrl.planning.solvers import numba_available
from brl_torchrl.posteriors import DirichletPosterior

__all__ = ["BeliefReader", "StatefulPolicy", "random_argmax", "greedy_at", "positive_int"]


def positive_int(name, v):
    if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
        raise ValueError(f"{name} must be a positive integer, got {v!r}")
    return v


def random_argmax(q: torch.Tensor, generator: torch.Generator | None, atol: float = 1e-9) -> torch.Tensor:
    """argmax over the last dim with ties broken uniformly at random."""
    best = q.max(-1, keepdim=True).values
    floor = torch.where(torch.isinf(best), best, best - atol * (1 + best.abs()))
    ties = q >= floor
    noise = torch.rand(q.shape, generator=generator, dtype=torch.float32, device=q.device)
    return torch.where(ties, noise + 1, noise.new_zeros(())).argmax(-1)


def greedy_at(q: torch.Tensor, s: torch.Tensor, generator: torch.Generator | None, *,
              compiled: bool = True) -> torch.Tensor:
    """``random_argmax(q[i, s[i]])`` for ``q [n, S, A]`` and states ``s [n]``: the same uniforms and
    the same actions; float64 ``q`` on the CPU takes one compiled loop where numba is installed
    (``compiled=False``: the tensor ops)."""
    n = s.numel()
    kernel = _compiled_greedy() if compiled and q.device.type == "cpu" and q.dtype == torch.float64 else None
    if kernel is None:
        return random_argmax(q[torch.arange(n, device=q.device), s], generator)
    noise = torch.rand((n, q.shape[-1]), generator=generator, dtype=torch.float32)
    actions, bad = kernel(q.contiguous().numpy(), s.long().contiguous().numpy(), noise.numpy(), 1e-9) \
        if q.shape[0] == n else (None, 0)
    if actions is None or bad >= 0:  # the kernel checks each state as it reads it: no pass of its own
        raise IndexError(f"greedy_at: states {tuple(s.shape)} in [0, {q.shape[1]}) for q of shape "
                         f"{tuple(q.shape)} (one state per row), got states in [{int(s.min())}, {int(s.max())}]")
    return torch.from_numpy(actions)


@functools.cache
def _compiled_greedy():
    if not numba_available():
        return None
    from ._greedy_numba import greedy_actions

    return greedy_actions


class BeliefReader:
    """The posterior, keys and encodings a policy needs from a :class:`DirichletBelief`, read once
    from its public attributes when the policy is built. A belief not yet attached to an env has no
    encodings: states and actions are then indices."""

    def __init__(self, belief: DirichletBelief, what: str):
        if not isinstance(belief, DirichletBelief):
            raise TypeError(f"{what}: belief must be a DirichletBelief, got {type(belief).__name__}")
        if not belief.built:
            raise ValueError(f"{what}: the belief transform must be attached to an env (or be given "
                             f"num_states and num_actions) before building a policy on it")
        self.posterior: DirichletPosterior = belief.posterior
        self.observation_key = belief.observation_key
        self.counts_key = belief.counts_key
        self.reward_stats_key = belief.reward_stats_key if belief.reward_model != "none" else None
        self.observation_encoding = belief.observation_encoding
        self.action_encoding = belief.action_encoding

    @property
    def in_keys(self) -> list:
        return [self.observation_key, self.counts_key] + ([self.reward_stats_key] if self.reward_stats_key else [])

    def state_index(self, value: torch.Tensor) -> torch.Tensor:
        """Flat state indices ``[n]`` of observations in the env's encoding."""
        return to_index(value, self.observation_encoding).reshape(-1)

    def states(self, td: TensorDictBase) -> torch.Tensor:
        """Flat state indices ``[n]`` of the current observations."""
        return self.state_index(td.get(self.observation_key))

    def counts(self, td: TensorDictBase, n: int) -> torch.Tensor:
        p = self.posterior
        return td.get(self.counts_key).reshape(n, p.num_groups, p.num_outcomes).to(torch.float64)

    def reward_stats(self, td: TensorDictBase, n: int) -> torch.Tensor | None:
        if self.reward_stats_key is None:
            return None
        p = self.posterior
        return td.get(self.reward_stats_key).reshape(n, p.num_states, p.num_actions, -1)

    def write_action(self, td: TensorDictBase, action: torch.Tensor, action_key) -> None:
        td.set(action_key, from_index(action, self.action_encoding, td.batch_size, td.device))


class StatefulPolicy(TensorDictModuleBase):
    """Base of the policies that carry per-sub-env state in the tensordict.

    Subclasses list their state in :meth:`state_spec` (``{key: (shape, dtype)}``, per sub-env);
    :meth:`read_state` returns it flattened to ``[n, *shape]`` with the ``[n]`` trial-start mask, and
    :meth:`write_state` stores the next state under ``("next", key)``.
    """

    init_key = "is_init"

    def state_spec(self) -> dict:
        return {}

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The env transform that declares and zero-initialises this policy's state (add
        ``InitTracker()`` too, or let ``Collector(auto_register_policy_transforms=True)`` add both)."""
        specs = {key: Unbounded(shape=shape, dtype=dtype) for key, (shape, dtype) in self.state_spec().items()}
        return TensorDictPrimer(specs, expand_specs=True)

    def _missing(self, key) -> RuntimeError:
        return RuntimeError(
            f"{type(self).__name__} keeps its per-sub-env state in the tensordict, but {key!r} is missing: "
            f"add InitTracker() and policy.make_tensordict_primer() to the env "
            f"(env.append_transform(torchrl.modules.utils.get_env_transforms_from_module(policy))), or "
            f"collect with Collector(..., auto_register_policy_transforms=True)")

    def read_state(self, td: TensorDictBase, n: int) -> tuple[dict, torch.Tensor]:
        state = {}
        for key, (shape, dtype) in self.state_spec().items():
            value = td.get(key, None)
            if value is None:
                raise self._missing(key)
            state[key] = value.reshape(n, *shape).to(dtype)
        init = td.get(self.init_key, None)
        if init is None:
            raise self._missing(self.init_key)
        return state, init.reshape(n).to(torch.bool)

    def write_state(self, td: TensorDictBase, state: dict) -> None:
        batch = td.batch_size
        for key, value in state.items():
            td.set(("next", key), value.reshape(*batch, *value.shape[1:]))
