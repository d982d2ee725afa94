"""Exact, batched planners over tabular MDPs (float64 by default) and over beliefs: value and policy
iteration, finite-horizon and average-reward solutions, optimistic planners (UCRL2's extended value
iteration, active ADP), bandit dynamic programming and Gittins indices, exact Bayes-adaptive search,
BEETLE and the exact references of goal search."""
from .bandits import TwoArmBanditDP, bayes_optimal_bandit_value, bernoulli_bandit_dp, gittins_index, gittins_table
from .bayes_adaptive import ExactBayesAdaptivePlanner
from .beetle import BeetleSolver, dirichlet_moments, monomial_basis
from .goal_search import (
    GoalSearchResult,
    goal_distances,
    goal_oracle_returns,
    goal_plan_returns,
    goal_search_bayes_optimal,
    posterior_sampling_goal_returns,
)
from .mdp import MDPLike, SparseTabularMDP, TabularMDP
from .optimistic import exploration_value_iteration, extended_value_iteration
from .solvers import (
    AverageRewardResult,
    ConvergenceError,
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
    "MDPLike",
    "TabularMDP",
    "SparseTabularMDP",
    "PlanningResult",
    "FiniteHorizonResult",
    "AverageRewardResult",
    "ConvergenceError",
    "value_iteration",
    "policy_iteration",
    "policy_evaluation",
    "finite_horizon",
    "average_reward",
    "q_values",
    "greedy_policy",
    "evaluate_policy_finite_horizon",
    "extended_value_iteration",
    "exploration_value_iteration",
    "TwoArmBanditDP",
    "bernoulli_bandit_dp",
    "bayes_optimal_bandit_value",
    "gittins_index",
    "gittins_table",
    "ExactBayesAdaptivePlanner",
    "BeetleSolver",
    "monomial_basis",
    "dirichlet_moments",
    "GoalSearchResult",
    "goal_distances",
    "goal_oracle_returns",
    "goal_plan_returns",
    "goal_search_bayes_optimal",
    "posterior_sampling_goal_returns",
]
