"""Policies over beliefs: model-based planners, bandit policies and tabular action selectors."""
from ._base import BeliefReader, StatefulPolicy, random_argmax
from .bayesian_q import MyopicVPIPolicy, QValueSamplingPolicy, myopic_vpi
from .bamcp import BAMCPPolicy, depth_bound
from .beetle import BeetlePolicy
from .bfs3 import BFS3Policy
from .goal_search import BayesOptimalGoalPolicy, GoalOraclePolicy, PosteriorSamplingGoalPolicy
from .bandits import BayesOptimalBanditPolicy, GittinsPolicy, ThompsonSamplingPolicy, UCB1Policy
from .model_based import (
    PSRL_SAMPLERS,
    PSRL_SCHEDULES,
    SOLVERS,
    BEBPolicy,
    BeliefPlanningPolicy,
    ExploitPolicy,
    MBIEEBPolicy,
    OptimisticADPPolicy,
    PSRLPolicy,
    UCRL2Policy,
    known_rewards,
)

__all__ = [
    "StatefulPolicy",
    "BeliefReader",
    "random_argmax",
    "BeliefPlanningPolicy",
    "ExploitPolicy",
    "BEBPolicy",
    "MBIEEBPolicy",
    "PSRLPolicy",
    "UCRL2Policy",
    "OptimisticADPPolicy",
    "PSRL_SAMPLERS",
    "PSRL_SCHEDULES",
    "SOLVERS",
    "known_rewards",
    "ThompsonSamplingPolicy",
    "UCB1Policy",
    "BayesOptimalBanditPolicy",
    "GittinsPolicy",
    "MyopicVPIPolicy",
    "QValueSamplingPolicy",
    "myopic_vpi",
    "BAMCPPolicy",
    "depth_bound",
    "BFS3Policy",
    "BeetlePolicy",
    "GoalOraclePolicy",
    "PosteriorSamplingGoalPolicy",
    "BayesOptimalGoalPolicy",
]
