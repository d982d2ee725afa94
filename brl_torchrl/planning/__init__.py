"""Exact, batched planners over tabular MDPs (float64 by default)."""
from .goal_search import (
    GoalSearchResult,
    goal_distances,
    goal_oracle_returns,
    goal_plan_returns,
    goal_search_bayes_optimal,
    posterior_sampling_goal_returns,
)
from .mdp import MDPLike, SparseTabularMDP, TabularMDP
from .solvers import (
    AverageRewardResult,
    FiniteHorizonResult,
    PlanningResult,
    average_reward,
    evaluate_policy_finite_horizon,
    finite_horizon,
    greedy_policy,
    policy_evaluation,
    policy_iteration,
    q_values,
    value_iteration,
)

__all__ = [
    "GoalSearchResult",
    "goal_distances",
    "goal_oracle_returns",
    "goal_plan_returns",
    "goal_search_bayes_optimal",
    "posterior_sampling_goal_returns",
    "MDPLike",
    "TabularMDP",
    "SparseTabularMDP",
    "PlanningResult",
    "FiniteHorizonResult",
    "AverageRewardResult",
    "value_iteration",
    "policy_iteration",
    "policy_evaluation",
    "finite_horizon",
    "average_reward",
    "q_values",
    "greedy_policy",
    "evaluate_policy_finite_horizon",
]
