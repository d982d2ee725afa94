"""Belief-augmenting env transforms."""
from .bonus import BONUS_KINDS, ExplorationBonus, exploration_bonus
from .dirichlet import BELIEF_OUTPUTS, REWARD_MODELS, DirichletBelief, TransitionTying  # noqa: F401
from .goal_posterior import GOAL_OBSERVATION_MODES, GoalPosterior, goal_prior_probs
from .vae import RL2Inputs, VAEBelief, VAEBeliefModule

__all__ = [
    "DirichletBelief",
    "TransitionTying",
    "REWARD_MODELS",
    "BELIEF_OUTPUTS",
    "ExplorationBonus",
    "exploration_bonus",
    "BONUS_KINDS",
    "VAEBelief",
    "VAEBeliefModule",
    "GoalPosterior",
    "GOAL_OBSERVATION_MODES",
    "goal_prior_probs",
    "RL2Inputs",
]
