"""Passive reinforcement learning (Russell & Norvig, AIMA §21.2): estimating ``V^π`` of the
policy that generated a batch of trajectories.

* :func:`direct_utility_estimation` -- average the observed returns-to-go of every visit.
* :class:`PassiveADP` -- learn the maximum-likelihood model from the transitions and solve the
  Bellman equations of ``π`` on it exactly.
(TD(0) is :class:`brl_torchrl.losses.TD0Loss`.)

Trajectories are ``[B, T]`` TensorDicts from a :class:`~brl_envs.TabularBAMDPEnv` or any env with
index observations: ``observation``, ``action``, ``("next", "reward")`` and an episode-end flag
(``("next", "inner_done")`` when present, else ``("next", "done")``); model learning reads the state
actually reached from ``("next", "final_observation")`` when present.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from brl_torchrl.encoding import check_indices
from brl_torchrl.planning import TabularMDP, policy_evaluation
from brl_torchrl.planning.solvers import _check_positive_int

__all__ = ["direct_utility_estimation", "PassiveADP"]


def _episode_end(td: TensorDictBase) -> torch.Tensor:
    key = ("next", "inner_done") if ("next", "inner_done") in td.keys(True) else ("next", "done")
    return td.get(key).reshape(td.batch_size).bool()


def direct_utility_estimation(trajectories: TensorDictBase, num_states: int, gamma: float = 1.0
                              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Every-visit Monte-Carlo estimate of ``V^π``: the mean over visits of ``s`` of the
    discounted return to the end of the episode (Widrow & Hoff 1960, as in AIMA §21.2.1).

    Steps after the last episode end of a trajectory (an unfinished episode) are ignored. Returns
    ``(values [S], visits [S])``; unvisited states have value NaN.

    Examples:
        >>> from tensordict import TensorDict
        >>> episode = TensorDict({  # one episode 0 -> 1 -> 2, reward 1 per step
        ...     "observation": torch.tensor([[0, 1]]), "action": torch.tensor([[0, 0]]),
        ...     "next": {"observation": torch.tensor([[1, 2]]), "reward": torch.ones(1, 2, 1),
        ...              "done": torch.tensor([[[False], [True]]])}}, batch_size=[1, 2])
        >>> values, visits = direct_utility_estimation(episode, num_states=3, gamma=0.5)
        >>> values.tolist(), visits.tolist()  # V(0) = 1 + 0.5 * 1; state 2 is never left
        ([1.5, 1.0, nan], [1.0, 1.0, 0.0])
    """
    if not 0 <= gamma <= 1:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    _check_positive_int("direct_utility_estimation: num_states", num_states)
    obs = trajectories.get("observation").long()
    check_indices("direct_utility_estimation", obs, num_states, "states")
    r = trajectories.get(("next", "reward")).reshape(obs.shape).to(torch.float64)
    end = _episode_end(trajectories)
    B, T = obs.shape
    g = torch.zeros(B, dtype=torch.float64)
    returns = torch.zeros(B, T, dtype=torch.float64)
    complete = torch.zeros(B, T, dtype=torch.bool)
    finished = torch.zeros(B, dtype=torch.bool)
    for t in range(T - 1, -1, -1):
        g = torch.where(end[:, t], torch.zeros_like(g), gamma * g) + r[:, t]
        finished |= end[:, t]
        returns[:, t], complete[:, t] = g, finished
    s = obs[complete]
    visits = torch.bincount(s, minlength=num_states).to(torch.float64)
    total = torch.zeros(num_states, dtype=torch.float64).index_add_(0, s, returns[complete])
    values = torch.where(visits > 0, total / visits.clamp_min(1), torch.full((), float("nan")))
    return values, visits


class PassiveADP:
    """Adaptive dynamic programming for a fixed policy: counts ``N(s, a, s')`` and mean rewards
    ``r̂(s, a, s')`` from experience, then ``V^π = (I − γ P̂_π)⁻¹ r̂_π`` (exact linear solve).

    ``terminal`` marks absorbing states (value 0), as in :class:`~brl_torchrl.planning.TabularMDP`.

    Examples:
        >>> from tensordict import TensorDict
        >>> episode = TensorDict({  # one episode 0 -> 1 -> 2 (absorbing), reward 1 per step
        ...     "observation": torch.tensor([[0, 1]]), "action": torch.tensor([[0, 0]]),
        ...     "next": {"observation": torch.tensor([[1, 2]]), "reward": torch.ones(1, 2, 1),
        ...              "done": torch.tensor([[[False], [True]]])}}, batch_size=[1, 2])
        >>> adp = PassiveADP(num_states=3, num_actions=1, terminal=torch.tensor([False, False, True]))
        >>> adp.update(episode)
        >>> adp.model().transitions[0, 0].tolist()  # the maximum-likelihood P(. | s=0, a=0)
        [0.0, 1.0, 0.0]
        >>> adp.values(torch.zeros(3, dtype=torch.long)).tolist()
        [2.0, 1.0, 0.0]
    """

    def __init__(self, num_states: int, num_actions: int, gamma: float = 1.0,
                 terminal: torch.Tensor | None = None):
        if not 0 <= gamma <= 1:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
        _check_positive_int("PassiveADP: num_states", num_states)
        _check_positive_int("PassiveADP: num_actions", num_actions)
        self.S, self.A, self.gamma = num_states, num_actions, gamma
        self.counts = torch.zeros(num_states, num_actions, num_states, dtype=torch.float64)
        self.reward_sum = torch.zeros_like(self.counts)
        self.terminal = terminal

    def update(self, trajectories: TensorDictBase) -> None:
        """Add the transitions ``(s, a, s', r)`` of ``[B, T]`` trajectories to the counts and reward
        sums (see the class example)."""
        s = trajectories.get("observation").long().reshape(-1)
        a = trajectories.get("action").long().reshape(-1)
        key = ("next", "final_observation") if ("next", "final_observation") in trajectories.keys(True) \
            else ("next", "observation")
        s2 = trajectories.get(key).long().reshape(-1)
        r = trajectories.get(("next", "reward")).reshape(-1).to(torch.float64)
        check_indices("PassiveADP.update", s, self.S, "states")
        check_indices("PassiveADP.update", a, self.A, "actions")
        check_indices("PassiveADP.update", s2, self.S, "next states")
        idx = (s * self.A + a) * self.S + s2
        self.counts.view(-1).index_add_(0, idx, torch.ones_like(r))
        self.reward_sum.view(-1).index_add_(0, idx, r)

    def model(self) -> TabularMDP:
        """The maximum-likelihood MDP; unvisited ``(s, a)`` stay in place with reward 0."""
        n = self.counts.sum(-1, keepdim=True)
        eye = torch.eye(self.S, dtype=torch.float64).unsqueeze(1).expand_as(self.counts)
        P = torch.where(n > 0, self.counts / n.clamp_min(1), eye)
        R = torch.where(self.counts > 0, self.reward_sum / self.counts.clamp_min(1), torch.zeros(()))
        return TabularMDP(P, R, terminal=self.terminal, discount=self.gamma)

    def values(self, policy: torch.Tensor) -> torch.Tensor:
        """``V^π`` of the learned model for a deterministic ``[S]`` policy. States whose action
        ``π(s)`` was never tried have no estimate: they are NaN (and count as absorbing for the rest)."""
        policy = torch.as_tensor(policy).long()
        model = self.model()
        tried = self.counts.sum(-1).gather(-1, policy.unsqueeze(-1)).squeeze(-1) > 0
        unknown = ~tried
        if self.terminal is not None:
            unknown &= ~torch.as_tensor(self.terminal, dtype=torch.bool)
        base = model.terminal | unknown
        evaluated = TabularMDP(model.transitions, model.rewards, terminal=base, discount=self.gamma,
                               validate=False)
        v = policy_evaluation(evaluated, policy)
        return torch.where(unknown, torch.full((), float("nan"), dtype=v.dtype), v)
