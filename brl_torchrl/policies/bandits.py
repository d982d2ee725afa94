"""Bandit policies over the Beta posteriors of a :class:`DirichletBelief` with
``reward_model="beta"`` on a one-state (bandit) env."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from brl_torchrl.beliefs.dirichlet import DirichletBelief
from brl_torchrl.planning import bernoulli_bandit_dp, gittins_table
from brl_torchrl.posteriors import sample_beta

from ._base import BeliefReader, random_argmax

__all__ = ["ThompsonSamplingPolicy", "UCB1Policy", "BayesOptimalBanditPolicy", "GittinsPolicy"]


class _BanditPolicy(TensorDictModuleBase):
    def __init__(self, belief: DirichletBelief, *, seed: int | None = None, action_key="action"):
        super().__init__()
        self.reader = BeliefReader(belief, type(self).__name__)
        self.posterior = self.reader.posterior
        if belief.reward_model != "beta" or belief.num_states != 1:
            raise ValueError("bandit policies need a one-state env and a DirichletBelief with "
                             f"reward_model='beta' (got {belief.num_states} states, "
                             f"reward_model={belief.reward_model!r})")
        self.reward_prior = self.posterior.reward_prior
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.in_keys, self.out_keys = [belief.reward_stats_key], [action_key]

    def scores(self, successes: torch.Tensor, failures: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        stats = tensordict.get(self.reader.reward_stats_key).to(torch.float64)
        stats = stats.reshape(-1, self.posterior.num_actions, 2)
        action = random_argmax(self.scores(stats[..., 0], stats[..., 1]), self.generator)
        self.reader.write_action(tensordict, action, self.out_keys[0])
        return tensordict


class ThompsonSamplingPolicy(_BanditPolicy):
    """Thompson sampling (Thompson 1933): pull ``argmax_a θ̃_a`` with ``θ̃_a ~ Beta(a0+s_a, b0+f_a)``."""

    def scores(self, successes, failures):
        a0, b0 = self.reward_prior
        return sample_beta(a0 + successes, b0 + failures, self.generator)


class UCB1Policy(_BanditPolicy):
    """UCB1 (Auer, Cesa-Bianchi & Fischer 2002): ``x̄_a + √(2 ln t / n_a)``; untried arms first."""

    def scores(self, successes, failures):
        n = successes + failures
        t = n.sum(-1, keepdim=True).clamp_min(1)
        bonus = torch.sqrt(2 * torch.log(t) / n.clamp_min(1))
        return torch.where(n > 0, successes / n.clamp_min(1) + bonus, torch.full((), math.inf))


class BayesOptimalBanditPolicy(_BanditPolicy):
    """The Bayes-optimal policy of a two-armed Bernoulli bandit over ``horizon`` pulls, by exact
    belief-space DP (:func:`~brl_torchrl.planning.bernoulli_bandit_dp`) from the belief's
    Beta prior; the pull index is the number of rewards observed so far."""

    def __init__(self, belief, horizon: int, **kwargs):
        super().__init__(belief, **kwargs)
        if belief.num_actions != 2:
            raise ValueError("BayesOptimalBanditPolicy is the two-armed DP")
        self.dp = bernoulli_bandit_dp(horizon, [self.reward_prior, self.reward_prior])
        self.horizon = horizon

    def scores(self, successes, failures):
        t = (successes + failures).sum(-1).long()
        if bool((t >= self.horizon).any()):
            raise ValueError(f"BayesOptimalBanditPolicy was built for {self.horizon} pulls")
        s, f = successes.long(), failures.long()
        q = torch.stack([self.dp.q(int(ti), s[i, 0], f[i, 0], s[i, 1]) for i, ti in enumerate(t)]) \
            if t.unique().numel() > 1 else self.dp.q(int(t[0]), s[:, 0], f[:, 0], s[:, 1])
        return q


class GittinsPolicy(_BanditPolicy):
    """Gittins-index policy (Gittins 1979), Bayes-optimal for the discounted (γ) bandit: pull the arm
    of largest index, looked up in a table of every posterior reachable in ``max_pulls`` pulls."""

    def __init__(self, belief, gamma: float, max_pulls: int, **kwargs):
        super().__init__(belief, **kwargs)
        a0, b0 = self.reward_prior
        self.table = gittins_table(a0, b0, gamma, max_pulls)
        self.max_pulls = max_pulls

    def scores(self, successes, failures):
        s, f = successes.long(), failures.long()
        if bool(((s + f) > self.max_pulls).any()):
            raise ValueError(f"GittinsPolicy was built for {self.max_pulls} pulls per arm")
        return self.table[s, f]
