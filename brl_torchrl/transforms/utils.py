"""What the library's stateful transforms (belief transforms, RL² inputs) do the same way: validate
the env when attached, declare the keys they carry between steps in the env's state spec (as
``StepCounter`` does), and reset them per sub-env."""
from __future__ import annotations

import torch
from torchrl.data import Composite
from torchrl.envs.transforms import Transform

__all__ = ["EnvCheckedTransform", "add_state_specs", "reset_where"]


def add_state_specs(input_spec: Composite, specs: Composite) -> Composite:
    """Add ``specs`` (keys carried in the tensordict) to ``input_spec["full_state_spec"]``."""
    state_spec = input_spec["full_state_spec"]
    if state_spec is None:
        state_spec = Composite(shape=input_spec.shape, device=input_spec.device)
    state_spec.update(specs)
    input_spec["full_state_spec"] = state_spec
    return input_spec


class EnvCheckedTransform(Transform):
    """A transform whose ``_check_env(parent)`` runs as soon as it is attached to an env, so a wrong
    env fails at ``TransformedEnv`` construction rather than at the first step."""

    def set_container(self, container) -> None:
        super().set_container(container)
        parent = self.parent
        if parent is not None:
            self._check_env(parent)

    def _check_env(self, parent) -> None:  # pragma: no cover - overridden
        pass


def reset_where(reset: torch.Tensor, old: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
    """``fresh`` for the sub-envs flagged in ``reset`` (the ``[*B]`` mask of ``_get_reset``), ``old``
    for the others: a per-sub-env reset of a carried statistic (TorchRL keeps the values of sub-envs
    that were not reset)."""
    keep = (~reset).reshape(*reset.shape, *([1] * (old.ndim - reset.ndim))).to(old.device)
    return torch.where(keep, old, fresh.to(old.device))
