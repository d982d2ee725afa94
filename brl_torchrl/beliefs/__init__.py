"""Belief-augmenting env transforms."""
from .bonus import BONUS_KINDS, ExplorationBonus, exploration_bonus
from .dirichlet import BELIEF_OUTPUTS, REWARD_MODELS, DirichletBelief, TransitionTying
from .vae import RL2Inputs, VAEBelief

__all__ = [
    "DirichletBelief",
    "TransitionTying",
    "REWARD_MODELS",
    "BELIEF_OUTPUTS",
    "ExplorationBonus",
    "exploration_bonus",
    "BONUS_KINDS",
    "VAEBelief",
    "RL2Inputs",
]
