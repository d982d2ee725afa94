"""TorchRL loss modules of the library."""
from .bayesian_q import BayesianQLearningLoss
from .episode_entropy import EpisodeEntropyPPOLoss
from .gradient_meta import (EMAMLLoss, ProMPLoss, TaskAdaptedPolicy, adapt, inner_objective, make_gaussian_actor,
                            task_advantages)
from .pearl import PEARLLoss
from .td import ExpectedSARSALoss, QLearningLoss, SARSALoss, TD0Loss, add_next_actions
from .varibad import KL_TARGETS, KL_TRIAL_REDUCTIONS, VariBADLoss, gaussian_kl

__all__ = [
    "BayesianQLearningLoss", "QLearningLoss", "SARSALoss", "ExpectedSARSALoss", "TD0Loss",
    "add_next_actions", "VariBADLoss", "gaussian_kl", "KL_TARGETS", "KL_TRIAL_REDUCTIONS", "PEARLLoss",
    "EMAMLLoss", "ProMPLoss", "TaskAdaptedPolicy", "adapt", "inner_objective", "make_gaussian_actor",
    "task_advantages", "EpisodeEntropyPPOLoss",
]
