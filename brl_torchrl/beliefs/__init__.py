"""Belief-augmenting env transforms: each carries a posterior's sufficient statistics in the
tensordict and resets them only at trial start. The posterior maths is in
:mod:`brl_torchrl.posteriors`; RL²'s inputs are in :mod:`brl_torchrl.transforms` and the policy-side
variBAD encoder in :mod:`brl_torchrl.modules`."""
from .bonus import BONUS_KINDS, ExplorationBonus, check_beta, exploration_bonus
from .dirichlet import BELIEF_OUTPUTS, REWARD_MODELS, DirichletBelief, TransitionTying
from .goal_posterior import GOAL_OBSERVATION_MODES, GoalPosterior, cells_from_observation, goal_prior_probs
from .pearl import PEARLPosterior
from .vae import VAEBelief

__all__ = [
    "DirichletBelief",
    "BELIEF_OUTPUTS",
    "TransitionTying",
    "REWARD_MODELS",
    "ExplorationBonus",
    "exploration_bonus",
    "check_beta",
    "BONUS_KINDS",
    "VAEBelief",
    "PEARLPosterior",
    "GoalPosterior",
    "GOAL_OBSERVATION_MODES",
    "goal_prior_probs",
    "cells_from_observation",
]
