"""Env transforms that are not beliefs: RL²'s previous-transition inputs, and the helpers every
stateful transform of the library shares (attach-time env checks, state-spec declaration,
per-sub-env resets)."""
from .rl2 import RL2Inputs
from .utils import EnvCheckedTransform, add_state_specs, reset_where

__all__ = ["RL2Inputs", "EnvCheckedTransform", "add_state_specs", "reset_where"]
