"""Env transforms that are not beliefs: RL²'s previous-transition inputs, :class:`TrialEnv` (trial
semantics -- k episodes per trial -- for any TorchRL env), and the helpers every stateful transform of
the library shares (attach-time env checks, state-spec declaration, per-sub-env resets, trial starts
and per-trial cumulative sums of stored trajectories)."""
from .rl2 import RL2Inputs
from .trial import TrialEnv, honours_partial_steps
from .utils import EnvCheckedTransform, add_state_specs, reset_where, segment_cumsum, trial_starts

__all__ = ["RL2Inputs", "TrialEnv", "honours_partial_steps", "EnvCheckedTransform", "add_state_specs",
           "reset_where", "trial_starts", "segment_cumsum"]
