"""Exact reference values of the gridworld, computed from the env definition (never typed in)."""
from __future__ import annotations

from brl_torchrl.planning import goal_oracle_returns, goal_search_bayes_optimal, posterior_sampling_goal_returns


def reference_values(prior, horizon: int, episodes: int, eval_episodes: int) -> dict[str, list[float]]:
    """Per-episode expected undiscounted returns (episodes ``1 … eval_episodes``) of the oracle, the
    exact Bayes-optimal policy and exact posterior sampling. Episodes beyond the trained ``episodes``
    use the Bayes-optimal plan of an ``eval_episodes``-episode trial (on the gridworld the first
    ``episodes`` values are the same)."""
    oracle = float(goal_oracle_returns(prior, horizon).mean())
    bayes = goal_search_bayes_optimal(prior, horizon, episodes).episode_returns.tolist()
    if eval_episodes > episodes:
        bayes += goal_search_bayes_optimal(prior, horizon, eval_episodes).episode_returns[episodes:].tolist()
    ps = posterior_sampling_goal_returns(prior, horizon, eval_episodes).tolist()
    return {"oracle": [oracle] * eval_episodes, "bayes_optimal": bayes, "posterior_sampling": ps}
