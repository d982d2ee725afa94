"""What every belief transform does the same way: validate the env when attached, and declare the
keys it carries between steps in the env's state spec (as ``StepCounter`` does)."""
from __future__ import annotations

from torchrl.data import Composite
from torchrl.envs.transforms import Transform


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
