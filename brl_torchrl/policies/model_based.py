"""Model-based agents that plan on a model built from a :class:`DirichletBelief`.

Each is a ``TensorDictModuleBase`` policy: it reads the current state and the belief statistics
from the tensordict, plans one batched solve over all sub-envs (float64 value iteration from
:mod:`brl_torchrl.planning`, warm-started from the previous step), and writes the greedy action
(ties broken at random) in the env's action encoding.

* :class:`ExploitPolicy` -- certainty equivalence: plan on the posterior mean.
* :class:`BEBPolicy` -- posterior mean plus ``β/(1+n(s,a))`` (Kolter & Ng 2009).
* :class:`MBIEEBPolicy` -- posterior mean plus ``β/√n(s,a)`` (Strehl & Littman 2008).
* :class:`PSRLPolicy` -- posterior sampling (Strens 2000; Osband et al. 2013): sample an MDP,
  act optimally for it, resample every inner episode, every ``k`` steps, or when a count doubles.
* :class:`UCRL2Policy` -- optimism in the face of uncertainty with extended value iteration
  (Jaksch, Ortner & Auer 2010), the frequentist reference.
* :class:`OptimisticADPPolicy` -- active ADP with Russell & Norvig's exploration function.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from brl_torchrl.beliefs.bonus import check_beta, exploration_bonus
from brl_torchrl.beliefs.dirichlet import DirichletBelief
from brl_torchrl.planning import SparseTabularMDP, value_iteration

__all__ = [
    "BeliefPlanningPolicy",
    "ExploitPolicy",
    "BEBPolicy",
    "MBIEEBPolicy",
    "PSRLPolicy",
    "UCRL2Policy",
    "OptimisticADPPolicy",
    "PSRL_SCHEDULES",
    "known_rewards",
]

PSRL_SCHEDULES = ("episode", "steps", "doubling")


def known_rewards(prior, belief: DirichletBelief) -> torch.Tensor:
    """The prior's known reward table ``r(s, a, s')`` laid out on ``belief.successors``,
    ``[S, A, K]`` (for agents that are told the rewards and learn the transitions)."""
    S, A = prior.num_states, prior.num_actions
    dense = torch.zeros(S, A, S, dtype=torch.float64)
    dense.scatter_(-1, prior.successors, prior.rewards.to(torch.float64))
    return dense.gather(-1, belief.successors.cpu())


def random_argmax(q: torch.Tensor, generator: torch.Generator | None, atol: float = 1e-9) -> torch.Tensor:
    """argmax over the last dim with ties broken uniformly at random."""
    best = q.max(-1, keepdim=True).values
    floor = torch.where(torch.isinf(best), best, best - atol * (1 + best.abs()))
    ties = q >= floor
    noise = torch.rand(q.shape, generator=generator, dtype=torch.float32, device=q.device)
    return torch.where(ties, noise + 1, noise.new_zeros(())).argmax(-1)


class BeliefPlanningPolicy(TensorDictModuleBase):
    """Base class: plan on ``(probs, rewards)`` from the belief and act greedily.

    Args:
        belief: the :class:`DirichletBelief` transform of the env (its structure and statistics).
        rewards: known mean rewards ``[S, A, K]`` on ``belief.successors`` (see
            :func:`known_rewards`) or ``[S, A]``; ``None`` uses the belief's reward posterior.
        discount: γ of the planning problem (must be < 1).
        epsilon: value-iteration tolerance (span rule).
        max_iterations: sweeps per solve.
        seed: seed of the policy's generator (tie breaking, posterior samples).
    """

    def __init__(self, belief: DirichletBelief, *, rewards: torch.Tensor | None = None,
                 discount: float = 0.95, epsilon: float = 1e-3, max_iterations: int = 5000,
                 seed: int | None = None, action_key="action"):
        super().__init__()
        if not isinstance(belief, DirichletBelief):
            raise TypeError(f"belief must be a DirichletBelief, got {type(belief).__name__}")
        if not getattr(belief, "_built", False):
            raise ValueError("the belief transform must be attached to an env (or be given "
                             "num_states and num_actions) before building a policy on it")
        if not 0 < discount < 1:
            raise ValueError(f"discount must lie in (0, 1), got {discount}")
        if not epsilon > 0:
            raise ValueError(f"epsilon must be > 0, got {epsilon}")
        if rewards is None and belief.reward_model == "none":
            raise ValueError("rewards are unknown to the agent: pass rewards= (e.g. known_rewards(prior, "
                             "belief)) or give the DirichletBelief a reward_model")
        if rewards is not None:
            rewards = torch.as_tensor(rewards, dtype=torch.float64)
            S, A, K = belief.successors.shape
            if rewards.shape not in ((S, A), (S, A, K)):
                raise ValueError(f"rewards must be [S, A] or [S, A, K] = [{S}, {A}, {K}], got "
                                 f"{tuple(rewards.shape)}")
        self.belief = [belief]  # not a sub-module: the transform belongs to the env
        self.register_buffer("_rewards", rewards if rewards is not None else torch.zeros(0))
        self.discount, self.epsilon, self.max_iterations = discount, epsilon, max_iterations
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.action_key = action_key
        self.in_keys = [belief.observation_key, belief.counts_key] + (
            [belief.reward_stats_key] if belief.reward_model != "none" else [])
        self.out_keys = [action_key]
        self._values = None

    # -- pieces subclasses combine
    @property
    def b(self) -> DirichletBelief:
        return self.belief[0]

    def mean_rewards(self, stats: torch.Tensor | None, n: int) -> torch.Tensor:
        if self._rewards.numel():
            return self._rewards.expand(n, *self._rewards.shape)
        return self.b.reward_mean(stats.to(torch.float64))

    def solve(self, probs: torch.Tensor, rewards: torch.Tensor, rows: torch.Tensor | None = None
              ) -> torch.Tensor:
        """Batched VI on ``(probs, rewards)``, warm-started; returns ``Q [m, S, A]``."""
        mdp = SparseTabularMDP(self.b.successors.to(probs.device), probs, rewards,
                               discount=self.discount, validate=False)
        init = None
        if self._values is not None:
            init = self._values if rows is None else self._values[rows]
        res = value_iteration(mdp, epsilon=self.epsilon, max_iterations=self.max_iterations,
                              initial_values=init)
        if rows is None:
            self._values = res.values
        elif self._values is not None:
            self._values[rows] = res.values
        return res.q_values

    def plan(self, counts: torch.Tensor, stats: torch.Tensor | None, td: TensorDictBase) -> torch.Tensor:
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        b = self.b
        batch = tensordict.batch_size
        s = b.state_index(tensordict.get(b.observation_key)).reshape(-1)
        n = s.numel()
        counts = tensordict.get(b.counts_key).reshape(n, b.num_groups, b.num_outcomes).to(torch.float64)
        stats = tensordict.get(b.reward_stats_key).reshape(n, b.num_states, b.num_actions, -1) \
            if b.reward_model != "none" else None
        if self._values is not None and self._values.shape[0] != n:
            self._values = None
        q = self.plan(counts, stats, tensordict)
        q_s = q[torch.arange(n, device=q.device), s]
        action = random_argmax(q_s, self.generator)
        tensordict.set(self.action_key, b.encode_action(action, batch, tensordict.device))
        return tensordict


class ExploitPolicy(BeliefPlanningPolicy):
    """Certainty-equivalent exploitation: act optimally for the posterior-mean MDP
    ``E[P | h]``, ``E[r | h]`` (no exploration incentive).

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.beliefs import DirichletBelief
        >>> from brl_torchrl.policies import ExploitPolicy, known_rewards
        >>> prior = chain(prior="tied")
        >>> belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 8, seed=0), belief)
        >>> policy = ExploitPolicy(belief, rewards=known_rewards(prior, belief), seed=0)
        >>> env.rollout(20, policy)["next", "reward"].shape
        torch.Size([8, 20, 1])
    """

    def plan(self, counts, stats, td):
        return self.solve(self.b.mean_probs(counts), self.mean_rewards(stats, counts.shape[0]))


class _BonusPolicy(BeliefPlanningPolicy):
    kind = "beb"

    def __init__(self, belief, beta: float, **kwargs):
        super().__init__(belief, **kwargs)
        self.beta = check_beta(beta)

    def plan(self, counts, stats, td):
        probs = self.b.mean_probs(counts)
        r = self.mean_rewards(stats, counts.shape[0])
        bonus = exploration_bonus(self.b.group_totals(counts), self.beta, self.kind)
        r = r + (bonus.unsqueeze(-1) if r.ndim == 4 else bonus)
        return self.solve(probs, r)


class BEBPolicy(_BonusPolicy):
    """Bayesian Exploration Bonus (Kolter & Ng 2009): plan on the posterior mean with reward
    ``r̄(s,a) + β/(1+n(s,a))``; near-Bayes-optimal with ``β = 2H²``-scale bonuses."""

    kind = "beb"


class MBIEEBPolicy(_BonusPolicy):
    """MBIE-EB (Strehl & Littman 2008): plan on the empirical/posterior-mean model with reward
    ``r̄(s,a) + β/√n(s,a)`` (``n`` clamped at 1); PAC-MDP."""

    kind = "mbie_eb"


class PSRLPolicy(BeliefPlanningPolicy):
    """Posterior sampling for RL (Strens 2000; Osband, Russo & Van Roy 2013).

    Draws ``M ~ p(M | h)`` (transitions, and rewards when they are modelled), acts greedily for
    ``M`` and resamples per ``schedule``: ``"episode"`` (at trial start and after every inner
    episode), ``"steps"`` (every ``every`` steps) or ``"doubling"`` (when the visits of some
    ``(s, a)`` since the last sample reach its count at that sample, as in UCRL2's episodes).
    Only the sub-envs due for a new sample are re-planned.
    """

    def __init__(self, belief, *, schedule: str = "episode", every: int = 20, **kwargs):
        super().__init__(belief, **kwargs)
        if schedule not in PSRL_SCHEDULES:
            raise ValueError(f"schedule must be one of {PSRL_SCHEDULES}, got {schedule!r}")
        if isinstance(every, bool) or not isinstance(every, int) or every <= 0:
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.schedule, self.every = schedule, every
        self._q = self._total_at = self._sa_at = None

    def _due(self, counts, td):
        n = counts.shape[0]
        totals = counts.sum((-1, -2))
        sa = self.b.group_totals(counts)
        if self._q is None or self._q.shape[0] != n:
            self._q, self._values = None, None
            return torch.ones(n, dtype=torch.bool), totals, sa
        due = totals < self._total_at  # a new trial: the belief was reset
        due |= totals == 0
        if self.schedule == "episode":
            inner = td.get("inner_done", None)
            if inner is not None:
                due |= inner.reshape(-1).to(due.device)
        elif self.schedule == "steps":
            due |= (totals - self._total_at) >= self.every
        else:
            due |= ((sa - self._sa_at) >= self._sa_at.clamp_min(1)).flatten(1).any(-1)
        return due, totals, sa

    def plan(self, counts, stats, td):
        due, totals, sa = self._due(counts, td)
        rows = due.nonzero().squeeze(-1)
        if rows.numel():
            probs = self.b.sample_probs(counts[rows], self.generator)
            if self._rewards.numel():
                r = self._rewards.expand(rows.numel(), *self._rewards.shape)
            else:
                r = self.b.sample_rewards(stats[rows], self.generator)
            first = self._q is None
            q = self.solve(probs, r, None if first else rows)
            if first:
                self._q, self._total_at, self._sa_at = q, totals.clone(), sa.clone()
            else:
                self._q[rows] = q
                self._sa_at[rows] = sa[rows]
        # the count at the last sample (lowered when a new trial resets the belief)
        self._total_at = torch.where(due, totals, torch.minimum(self._total_at, totals))
        return self._q


class UCRL2Policy(BeliefPlanningPolicy):
    """UCRL2 (Jaksch, Ortner & Auer 2010): extended value iteration over all MDPs whose transition
    rows lie within ``‖p - p̂‖₁ ≤ √(14 S log(2 A t/δ) / max(1, n))`` of the empirical model and whose
    rewards lie within ``√(7 log(2 S A t/δ) / (2 max(1, n)))`` of the empirical means (known rewards:
    no reward slack). A new optimistic policy is computed when the visits of some ``(s, a)`` in the
    current episode reach its count at the episode's start. Undiscounted: EVI stops when
    ``sp(V' − V) < 1/√t``. Counts ignore the belief's prior (the empirical model); the support of
    each row is the belief's successor structure.
    """

    def __init__(self, belief, *, delta: float = 0.05, **kwargs):
        kwargs.setdefault("discount", 0.999)
        super().__init__(belief, **kwargs)
        if not 0 < delta < 1:
            raise ValueError(f"delta must lie in (0, 1), got {delta}")
        self.delta = delta
        self._q = self._sa_at = self._total_at = None

    def _evi(self, p_hat, r_opt, radius, t):
        """Extended value iteration; returns optimistic ``Q [m, S, A]``."""
        succ = self.b.successors.to(p_hat.device)
        valid = self.b._valid.to(p_hat.device)
        m, S, A, K = p_hat.shape
        v = torch.zeros(m, S, dtype=torch.float64, device=p_hat.device)
        threshold = (1.0 / torch.sqrt(t.clamp_min(1))).to(torch.float64)
        done = torch.zeros(m, dtype=torch.bool, device=p_hat.device)
        flat_succ = succ.reshape(-1)
        q = None
        for _ in range(self.max_iterations):
            vals = v[:, flat_succ].reshape(m, S, A, K)
            vals = torch.where(valid, vals, torch.full((), -1e30, dtype=vals.dtype))
            order = vals.argsort(-1, descending=True)
            p_sorted = p_hat.gather(-1, order)
            top = (p_sorted[..., :1] + radius.unsqueeze(-1) / 2).clamp_max(1.0)
            rest = p_sorted[..., 1:]
            excess = top.squeeze(-1) + rest.sum(-1) - 1.0
            # remove the excess from the lowest-valued successors first
            tail = rest.flip(-1).cumsum(-1).flip(-1) - rest  # mass strictly below each entry
            take = (excess.unsqueeze(-1) - tail).clamp_min(0)
            rest = (rest - take).clamp_min(0)
            p_opt = torch.cat([top, rest], -1)
            ev = (p_opt * vals.gather(-1, order).clamp_min(-1e29)).sum(-1)
            q = r_opt + ev
            v_new = q.max(-1).values
            diff = v_new - v
            span = diff.max(-1).values - diff.min(-1).values
            v_new = v_new - v_new.min(-1, keepdim=True).values  # keep the values bounded
            v = torch.where(done.unsqueeze(-1), v, v_new)
            done |= span < threshold
            if bool(done.all()):
                break
        return q

    def plan(self, counts, stats, td):
        b = self.b
        n = counts.shape[0]
        sa = b.group_totals(counts)
        totals = counts.sum((-1, -2))
        if self._q is None or self._q.shape[0] != n:
            due = torch.ones(n, dtype=torch.bool)
        else:
            due = (totals < self._total_at) | ((sa - self._sa_at) >= self._sa_at.clamp_min(1)).flatten(1).any(-1)
        rows = due.nonzero().squeeze(-1)
        if rows.numel():
            c = counts[rows]
            per_sa = c[:, b._group, :] * b._valid
            n_sa = per_sa.sum(-1)
            uniform = b._valid / b._valid.sum(-1, keepdim=True)
            p_hat = torch.where(n_sa.unsqueeze(-1) > 0, per_sa / n_sa.clamp_min(1).unsqueeze(-1), uniform)
            t = totals[rows].clamp_min(1)
            S, A = b.num_states, b.num_actions
            log_term = torch.log(2 * A * t / self.delta).view(-1, 1, 1)
            radius = torch.sqrt(14 * S * log_term / n_sa.clamp_min(1))
            if self._rewards.numel():
                r = self._rewards.expand(rows.numel(), *self._rewards.shape)
                r_opt = (p_hat * r).sum(-1) if r.ndim == 4 else r
            else:
                st = stats[rows].to(torch.float64)
                nr = b.reward_counts(st)
                if b.reward_model == "beta":
                    mean = st[..., 0] / nr.clamp_min(1)
                else:
                    mean = st[..., 1] / nr.clamp_min(1)
                r_opt = mean + torch.sqrt(7 * torch.log(2 * S * A * t / self.delta).view(-1, 1, 1)
                                          / (2 * nr.clamp_min(1)))
            q = self._evi(p_hat, r_opt, radius, t)
            if self._q is None or self._q.shape[0] != n:
                self._q, self._sa_at, self._total_at = q, sa.clone(), totals.clone()
            else:
                self._q[rows], self._sa_at[rows] = q, sa[rows]
        self._total_at = torch.where(due, totals, torch.minimum(self._total_at, totals))
        return self._q


class OptimisticADPPolicy(BeliefPlanningPolicy):
    """Active adaptive dynamic programming with an exploration function (Russell & Norvig,
    AIMA §21.3): plan on the learned model, but value every ``(s, a)`` tried fewer than ``n_e`` times
    at the optimistic ``r_plus / (1 - γ)``: ``Q⁺(s,a) = f(r̄ + γ Σ P V⁺, n(s,a))``."""

    def __init__(self, belief, *, r_plus: float, n_e: int = 5, **kwargs):
        super().__init__(belief, **kwargs)
        if isinstance(n_e, bool) or not isinstance(n_e, int) or n_e < 1:
            raise ValueError(f"n_e must be a positive integer, got {n_e!r}")
        self.r_plus, self.n_e = float(r_plus), n_e

    def plan(self, counts, stats, td):
        probs = self.b.mean_probs(counts)
        r = self.mean_rewards(stats, counts.shape[0])
        mdp = SparseTabularMDP(self.b.successors.to(probs.device), probs, r, discount=self.discount,
                               validate=False)
        optimistic = self.b.group_totals(counts) < self.n_e
        top = self.r_plus / (1 - self.discount)
        r_bar = mdp.expected_rewards()
        v = self._values if self._values is not None else torch.zeros(probs.shape[:2], dtype=probs.dtype)
        threshold = self.epsilon * (1 - self.discount) / self.discount
        for _ in range(self.max_iterations):
            q = torch.where(optimistic, top, r_bar + self.discount * mdp.expected_next(v))
            v_new = q.max(-1).values
            diff = v_new - v
            v = v_new
            if bool(((diff.max(-1).values - diff.min(-1).values) < threshold).all()):
                break
        self._values = v
        return q
