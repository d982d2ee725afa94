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
from .point_robot import POINT_ROBOT_VARIANTS, PointRobotEnv, point_robot_reward, semicircle_goals
from .mujoco_meta import (
    META_TASKS,
    AntDir,
    AntDirReference,
    AntGoal,
    AntSemicircle,
    AntSemicircleSparse,
    HalfCheetahDir,
    HalfCheetahVel,
    MetaTask,
    MujocoMetaEnv,
    MujocoMetaGymEnv,
)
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
    "MetaTask",
    "HalfCheetahVel",
    "HalfCheetahDir",
    "AntDir",
    "AntDirReference",
    "AntGoal",
    "AntSemicircle",
    "AntSemicircleSparse",
    "META_TASKS",
    "MujocoMetaEnv",
    "MujocoMetaGymEnv",
    "PointRobotEnv",
    "POINT_ROBOT_VARIANTS",
    "point_robot_reward",
    "semicircle_goals",
    "BRLTabularEnv",
    "GYM_IDS",
    "register_envs",
]
