"""TorchRL loss modules of the library."""
from .bayesian_q import BayesianQLearningLoss
from .pearl import PEARLLoss
from .varibad import KL_TARGETS, VariBADLoss, gaussian_kl
from .td import ExpectedSARSALoss, QLearningLoss, SARSALoss, TD0Loss, add_next_actions

__all__ = [
    "BayesianQLearningLoss", "QLearningLoss", "SARSALoss", "ExpectedSARSALoss", "TD0Loss",
    "add_next_actions", "VariBADLoss", "gaussian_kl", "KL_TARGETS", "PEARLLoss",
]
from .gradient_meta import (EMAMLLoss, ProMPLoss, TaskAdaptedPolicy, adapt, inner_objective,  # noqa: E402
                            make_gaussian_actor, task_advantages)

__all__ += ["EMAMLLoss", "ProMPLoss", "TaskAdaptedPolicy", "adapt", "inner_objective", "make_gaussian_actor",
            "task_advantages"]
