"""brl_envs: the environment suite of brl-torchrl (task priors, a batched BAMDP env, gymnasium
registration under the ``brl/`` namespace)."""
from .priors import (
    BetaRewards,
    DirichletMDPPrior,
    GoalPrior,
    NormalGammaRewards,
    TabularPrior,
    successor_form,
)
from .tabular_env import OBSERVATION_MODES, TabularBAMDPEnv
from .gym_env import GYM_IDS, BRLTabularEnv, register_envs

register_envs()

__all__ = [
    "TabularPrior",
    "DirichletMDPPrior",
    "GoalPrior",
    "BetaRewards",
    "NormalGammaRewards",
    "successor_form",
    "TabularBAMDPEnv",
    "OBSERVATION_MODES",
    "BRLTabularEnv",
    "GYM_IDS",
    "register_envs",
]
