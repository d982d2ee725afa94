"""TorchRL loss modules of the library."""
from .td import ExpectedSARSALoss, QLearningLoss, SARSALoss, TD0Loss, add_next_actions

__all__ = ["QLearningLoss", "SARSALoss", "ExpectedSARSALoss", "TD0Loss", "add_next_actions"]
