"""The sizes every tabular structure reads off its successor table ``successors [S, A, K]``."""
from __future__ import annotations


class SuccessorSizes:
    """``num_states`` and ``num_actions`` of an object with a ``successors [S, A, K]`` tensor."""

    @property
    def num_states(self) -> int:
        return self.successors.shape[0]

    @property
    def num_actions(self) -> int:
        return self.successors.shape[1]
