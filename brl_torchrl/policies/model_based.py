"""Model-based agents that plan on a model built from a :class:`DirichletBelief`.

Each is a ``TensorDictModuleBase`` policy: it reads the current state and the belief statistics
from the tensordict, plans one batched solve over all sub-envs (float64 value iteration from
:mod:`brl_torchrl.planning`, warm-started from the previous step's values), and writes the greedy
action (ties broken at random) in the env's action encoding. What a policy carries from step to step
(warm-start values, PSRL's sampled MDP, UCRL2's episode counts) lives in the tensordict; see
:class:`~brl_torchrl.policies.StatefulPolicy`.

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

import math

import numpy as np
import torch
from tensordict import TensorDictBase

from brl_torchrl.beliefs.bonus import check_beta, exploration_bonus
from brl_torchrl.beliefs.dirichlet import DirichletBelief
from brl_torchrl.planning import (
    SparseTabularMDP,
    exploration_value_iteration,
    extended_value_iteration,
    finite_horizon,
    policy_iteration,
    value_iteration,
)
from brl_torchrl.planning.solvers import (
    BACKENDS,
    _keep_torch_threads,
    _numba_wanted,
    _pi_status,
    _vi_status,
    numba_available,
)
from brl_torchrl.posteriors.sampling import sample_dirichlet
from brl_torchrl.posteriors.sparse import SparseDirichletPrior, check_support_prior

from ._base import BeliefReader, StatefulPolicy, greedy_at, positive_int

__all__ = [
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
]

PSRL_SCHEDULES = ("episode", "steps", "doubling")
PSRL_SAMPLERS = ("torch", "numba")
SOLVERS = ("value_iteration", "policy_iteration")
F64 = torch.float64


def known_rewards(prior, belief: DirichletBelief, unknown_reward: float | None = None) -> torch.Tensor:
    """The prior's known reward table ``r(s, a, s')`` laid out on the belief's successors,
    ``[S, A, K]`` (for agents that are told the rewards and learn the transitions); see
    :meth:`~brl_torchrl.posteriors.DirichletPosterior.known_rewards` for successors the prior lacks
    (``unknown_reward``)."""
    if not isinstance(belief, DirichletBelief) or not belief.built:
        raise ValueError("known_rewards needs a DirichletBelief with its posterior built (attached to an env "
                         "or given sizes)")
    return belief.posterior.known_rewards(prior, unknown_reward)


class BeliefPlanningPolicy(StatefulPolicy):
    """Base class: plan on ``(probs, rewards)`` from the belief and act greedily.

    State in the tensordict: ``planner_values [*B, S]`` (the last solve's values, the warm start of
    the next one; zero at trial start).

    Args:
        belief: the :class:`DirichletBelief` transform of the env (its posterior and keys are read
            once; the policy never touches the transform again).
        rewards: known mean rewards ``[S, A, K]`` on the posterior's successors (see
            :func:`known_rewards`) or ``[S, A]``; ``None`` uses the belief's reward posterior.
        discount: γ of the planning problem (must be < 1).
        epsilon: value-iteration tolerance (span rule).
        max_iterations: sweeps (value iteration) or policy evaluations (policy iteration) per solve.
        seed: seed of the policy's generator (tie breaking, posterior samples).
        solver: ``"value_iteration"`` (ε-optimal, warm-started from the last values) or
            ``"policy_iteration"`` (exact: Howard's iteration from the greedy policy of the last
            values, usually one or two ``S x S`` evaluations per step; for small ``S``).
        backend: ``"auto"`` (numba kernels on the CPU, one compiled solve per sub-env, sub-envs in
            parallel over cores; torch elsewhere), ``"numba"`` or ``"torch"`` (batched tensor
            sweeps, any device). Both give the same values up to rounding.
        support_prior: (:class:`ExploitPolicy`, :class:`PSRLPolicy`, :class:`BEBPolicy` and
            :class:`MBIEEBPolicy`) a
            :class:`~brl_torchrl.posteriors.SparseDirichletPrior` to plan with instead of the
            belief's Dirichlet (its posterior mean, or its draws, from the belief's counts; the
            outcomes the belief allows are the possible ones).
    """

    values_key = "planner_values"
    #: whether the planner can plan with a sparse Dirichlet-multinomial ``support_prior``
    takes_support_prior = False

    def __init__(self, belief: DirichletBelief, *, rewards: torch.Tensor | None = None,
                 discount: float = 0.95, epsilon: float = 1e-3, max_iterations: int = 5000,
                 seed: int | None = None, action_key="action", solver: str = "value_iteration",
                 backend: str = "auto", support_prior: SparseDirichletPrior | None = None):
        super().__init__()
        self.reader = BeliefReader(belief, type(self).__name__)
        self.posterior = self.reader.posterior
        if isinstance(discount, bool) or not 0 < discount < 1:
            raise ValueError(f"discount must lie in (0, 1), got {discount!r}")
        if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float)) or not 0 < epsilon < math.inf:
            raise ValueError(f"epsilon must be a finite number > 0, got {epsilon!r}")
        positive_int("max_iterations", max_iterations)
        if rewards is None and self.posterior.reward_model == "none":
            raise ValueError("rewards are unknown to the agent: pass rewards= (e.g. known_rewards(prior, "
                             "belief)) or give the DirichletBelief a reward_model")
        if rewards is not None:
            rewards = torch.as_tensor(rewards, dtype=F64)
            S, A, K = self.posterior.successors.shape
            if rewards.shape not in ((S, A), (S, A, K)):
                raise ValueError(f"rewards must be [S, A] or [S, A, K] = [{S}, {A}, {K}], got "
                                 f"{tuple(rewards.shape)}")
            if not bool(torch.isfinite(rewards).all()):
                raise ValueError(f"rewards must be finite, got {int((~torch.isfinite(rewards)).sum())} NaN or "
                                 f"infinite entries")
        self.register_buffer("_rewards", rewards if rewards is not None else torch.zeros(0))
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        if support_prior is not None and not self.takes_support_prior:
            raise ValueError(f"{type(self).__name__} plans on the belief's Dirichlet posterior: support_prior is "
                             "taken by ExploitPolicy, PSRLPolicy, BEBPolicy, MBIEEBPolicy and BAMCPPolicy")
        self.support_prior = check_support_prior(support_prior)
        self.discount, self.epsilon, self.max_iterations = discount, epsilon, max_iterations
        self.solver, self.backend = solver, backend
        self._arrays = None  # the compiled path's constant inputs, made at its first call
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.action_key = action_key
        self._declare_keys()

    def _declare_keys(self, extra_in=()):
        self.in_keys = self.reader.in_keys + list(extra_in) + list(self.state_spec()) + [self.init_key]
        self.out_keys = [self.action_key] + [("next", k) for k in self.state_spec()]

    def state_spec(self) -> dict:
        return {self.values_key: ((self.posterior.num_states,), F64)}

    # -- pieces subclasses combine
    def mean_rewards(self, stats: torch.Tensor | None, n: int) -> torch.Tensor:
        if self._rewards.numel():
            return self._rewards.expand(n, *self._rewards.shape)
        return self.posterior.reward_mean(stats.to(F64))

    def solve(self, probs: torch.Tensor, rewards: torch.Tensor,
              values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched VI on ``(probs, rewards)`` warm-started from ``values``; returns ``(Q [m, S, A], V [m, S])``."""
        mdp = SparseTabularMDP(self.posterior.successors.to(probs.device), probs, rewards,
                               terminal=self.posterior.terminal.to(probs.device), discount=self.discount,
                               validate=False)
        # a per-step, warm-started solve: a best-effort plan at the sweep cap (logged), not an error
        if self.solver == "policy_iteration":
            res = policy_iteration(mdp, initial_values=values, max_iterations=self.max_iterations, on_cap="warn",
                                   backend=self.backend)
        else:
            res = value_iteration(mdp, epsilon=self.epsilon, max_iterations=self.max_iterations,
                                  initial_values=values, on_cap="warn", backend=self.backend)
        return res.q_values, res.values

    def solve_dirichlet(self, theta: torch.Tensor, stats: torch.Tensor | None, values: torch.Tensor, *,
                        add_prior: bool, bonus: str | None = None, beta: float = 0.0,
                        visits: torch.Tensor | None = None, visit_offset: torch.Tensor | None = None):
        """The compiled path of :meth:`solve` (numba, CPU): build each sub-env's model from its
        Dirichlet statistics ``theta [m, G, K]`` (the counts with ``add_prior``, else sampled
        parameters or model rows), add the ``bonus`` on the counts ``visits [m, S, A]`` (or, given
        ``visit_offset [S, A]`` instead, on ``visit_offset`` plus each pair's group total of the
        counts ``theta``), and solve it in one kernel call. Returns ``(Q, V)``, or ``None`` where the
        backend is torch (or the data is not on the CPU): the caller then takes the tensor path."""
        if not _numba_wanted(type(self).__name__, self.backend, theta.device):
            return None
        from brl_torchrl.planning._sparse_numba import dirichlet_plan

        post = self.posterior
        if self._arrays is None:
            allowed = post.possible[post.group] & post.valid  # [S, A, K]
            known = self._rewards
            rewards = None
            if known.numel():
                if known.ndim == 2:  # r(s, a) on every successor
                    known = known.unsqueeze(-1).expand(*known.shape, allowed.shape[-1])
                rewards = known.unsqueeze(0).to(F64).contiguous().numpy()
            self._arrays = ({True: post.prior_alpha.to(F64)[post.group].contiguous().numpy(),
                             False: np.zeros(tuple(allowed.shape))}, allowed.to(F64).contiguous().numpy(),
                            post.group.contiguous().numpy(), post.successors.contiguous().numpy(), rewards,
                            post.terminal.cpu().numpy().astype(bool))
        offsets, mask, group, succ, rewards, terminal = self._arrays
        if rewards is None:  # the reward posterior's means, one table per sub-env
            r = post.reward_mean(stats.to(F64))
            rewards = r.unsqueeze(-1).expand(*r.shape, mask.shape[-1]).contiguous().numpy()
        v = values.to(F64).clone()
        method = 1 if self.solver == "policy_iteration" else 0
        threshold = self.epsilon * (1 - self.discount) / self.discount
        kind = {None: 0, "beb": 1, "mbie_eb": 2}[bonus]
        S, A = mask.shape[:2]
        if visit_offset is not None:  # n(s, a) summed in the kernel from the counts theta
            visits, offset = np.zeros((1, 0, A)), visit_offset.to(F64).contiguous().numpy()
        else:
            visits = np.zeros((1, S, A)) if visits is None else visits.to(F64).contiguous().numpy()
            offset = np.zeros((S, A))
        q, its, err = _keep_torch_threads(
            dirichlet_plan, theta.to(F64).contiguous().numpy(), offsets[add_prior], mask, group, succ, rewards,
            kind, float(beta), visits, offset, float(self.discount), terminal, v.numpy(), method, threshold,
            self.max_iterations, 1e-12)
        if method == 1:
            _pi_status(its, "warn", self.max_iterations)
        else:
            _vi_status(err, threshold, "warn", self.max_iterations)
        return torch.from_numpy(q), v

    def plan(self, counts: torch.Tensor, stats: torch.Tensor | None, td: TensorDictBase, state: dict,
             init: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """``(Q [n, S, A], next state)`` from the statistics and this step's state."""
        raise NotImplementedError

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        r = self.reader
        s = r.states(tensordict)
        n = s.numel()
        state, init = self.read_state(tensordict, n)
        q, state = self.plan(r.counts(tensordict, n), r.reward_stats(tensordict, n), tensordict, state, init)
        r.write_action(tensordict, greedy_at(q, s.to(q.device), self.generator, compiled=self.backend != "torch"),
                       self.action_key)
        self.write_state(tensordict, state)
        return tensordict


class ExploitPolicy(BeliefPlanningPolicy):
    """Certainty-equivalent exploitation: act optimally for the posterior-mean MDP
    ``E[P | h]``, ``E[r | h]`` (no exploration incentive).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.modules.utils import get_env_transforms_from_module
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.beliefs import DirichletBelief
        >>> from brl_torchrl.policies import ExploitPolicy, known_rewards
        >>> prior = chain(prior="tied")
        >>> belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 8, seed=0), belief)
        >>> policy = ExploitPolicy(belief, rewards=known_rewards(prior, belief), seed=0)
        >>> env = env.append_transform(get_env_transforms_from_module(policy))  # its state's primer
        >>> env.rollout(20, policy)["next", "reward"].shape
        torch.Size([8, 20, 1])
    """

    takes_support_prior = True

    def plan(self, counts, stats, td, state, init):
        if self.support_prior is not None:  # the sparse prior's posterior-mean rows as parameters
            theta = self.support_prior.mean_probs(counts, self.posterior.possible)
            fused = self.solve_dirichlet(theta, stats, state[self.values_key], add_prior=False)
            probs = None if fused is not None else self.posterior.model_probs(theta)
        else:
            fused = self.solve_dirichlet(counts, stats, state[self.values_key], add_prior=True)
            probs = None if fused is not None else self.posterior.mean_probs(counts)
        q, v = fused if fused is not None else self.solve(
            probs, self.mean_rewards(stats, counts.shape[0]), state[self.values_key])
        return q, {self.values_key: v}


class _BonusPolicy(BeliefPlanningPolicy):
    """Plan on the posterior-mean model (the belief's Dirichlet, or a ``support_prior``'s) with the
    reward plus a count bonus. ``count_prior``: ``n(s, a)`` also counts the Dirichlet prior's
    pseudo-counts ``α₀(s, a) = Σ_s' α(s, a, s')``, as Kolter & Ng's BEB (and Guez et al.'s code)
    define it; by default it is the observed transitions of ``(s, a)``'s group."""

    kind = "beb"
    takes_support_prior = True

    def __init__(self, belief, beta: float, *, count_prior: bool = False, **kwargs):
        super().__init__(belief, **kwargs)
        self.beta = check_beta(beta)
        if not isinstance(count_prior, bool):
            raise ValueError(f"count_prior must be True or False, got {count_prior!r}")
        if count_prior and self.support_prior is not None:
            raise ValueError("count_prior=True needs the belief's Dirichlet prior (its pseudo-counts α₀); the "
                             "sparse support_prior is a mixture over supports with no single prior total")
        self.count_prior = count_prior
        post = self.posterior
        self.register_buffer("_alpha0", (post.prior_alpha * post.possible).sum(-1)[post.group].to(F64))

    def visits(self, counts: torch.Tensor) -> torch.Tensor:
        """The bonus's ``n(s, a)``, ``[m, S, A]``."""
        n = self.posterior.group_totals(counts)
        return n + self._alpha0.to(n) if self.count_prior else n

    def plan(self, counts, stats, td, state, init):
        sparse = self.support_prior is not None
        if sparse:
            theta = self.support_prior.mean_probs(counts, self.posterior.possible)
            fused = self.solve_dirichlet(theta, stats, state[self.values_key], add_prior=False, bonus=self.kind,
                                         beta=self.beta, visits=self.visits(counts))
        else:  # theta is the counts: the kernel sums n(s, a) itself
            fused = self.solve_dirichlet(counts, stats, state[self.values_key], add_prior=True, bonus=self.kind,
                                         beta=self.beta, visit_offset=self._alpha0 if self.count_prior
                                         else torch.zeros_like(self._alpha0))
        if fused is not None:
            return fused[0], {self.values_key: fused[1]}
        visits = self.visits(counts)
        probs = self.posterior.model_probs(theta) if sparse else self.posterior.mean_probs(counts)
        r = self.mean_rewards(stats, counts.shape[0])
        bonus = exploration_bonus(visits, self.beta, self.kind)
        r = r + (bonus.unsqueeze(-1) if r.ndim == 4 else bonus)
        q, v = self.solve(probs, r, state[self.values_key])
        return q, {self.values_key: v}


class BEBPolicy(_BonusPolicy):
    """Bayesian Exploration Bonus (Kolter & Ng 2009): plan on the posterior mean with reward
    ``r̄(s,a) + β/(1+n(s,a))``; near-Bayes-optimal with ``β = 2H²``-scale bonuses. ``n(s, a)``: the
    observed transitions of ``(s, a)``, or with ``count_prior=True`` the Dirichlet posterior's total
    ``α₀(s, a) + n(s, a)`` of the paper."""

    kind = "beb"


class MBIEEBPolicy(_BonusPolicy):
    """MBIE-EB (Strehl & Littman 2008): plan on the empirical/posterior-mean model with reward
    ``r̄(s,a) + β/√n(s,a)`` (``n`` clamped at 1; ``count_prior`` as for :class:`BEBPolicy`); PAC-MDP."""

    kind = "mbie_eb"


class _EpisodicPolicy(BeliefPlanningPolicy):
    """A policy that commits to a plan ``Q`` until a per-sub-env condition asks for a new one.
    State: the committed ``Q`` and, where the condition needs them, the counts per ``(s, a)``
    (``tracks_pairs``) and in total (``tracks_total``) when it was made."""

    prefix = "episodic"
    tracks_pairs = tracks_total = True

    @property
    def q_key(self):
        return f"{self.prefix}_q"

    @property
    def sa_key(self):
        return f"{self.prefix}_sa_at"

    @property
    def total_key(self):
        return f"{self.prefix}_total_at"

    def state_spec(self) -> dict:
        S, A = self.posterior.num_states, self.posterior.num_actions
        spec = {**super().state_spec(), self.q_key: ((S, A), F64)}
        if self.tracks_pairs:
            spec[self.sa_key] = ((S, A), F64)
        if self.tracks_total:
            spec[self.total_key] = ((), F64)
        return spec

    def due(self, totals, sa, td, state) -> torch.Tensor:
        raise NotImplementedError

    def new_plans(self, counts, stats, rows, state) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q, V)`` of the sub-envs ``rows`` that are due for a new plan."""
        raise NotImplementedError

    def plan(self, counts, stats, td, state, init):
        # the counts in total and per pair, where the schedule reads them (None otherwise)
        totals = counts.sum((-1, -2)) if self.tracks_total else None
        sa = self.posterior.group_totals(counts) if self.tracks_pairs else None
        due = init | self.due(totals, sa, td, state)
        rows = due.nonzero().squeeze(-1)
        if rows.numel():  # the state read from the tensordict is copied before it is written
            state = {k: v.clone() for k, v in state.items()}
            q, v = self.new_plans(counts, stats, rows, state)
            state[self.q_key][rows] = q
            state[self.values_key][rows] = v
            if self.tracks_pairs:
                state[self.sa_key][rows] = sa[rows]
            if self.tracks_total:
                state[self.total_key][rows] = totals[rows]
        return state[self.q_key], state


class PSRLPolicy(_EpisodicPolicy):
    """Posterior sampling for RL (Strens 2000; Osband, Russo & Van Roy 2013).

    Draws ``M ~ p(M | h)`` (transitions, and rewards when they are modelled), acts greedily for
    ``M`` and resamples per ``schedule``: ``"episode"`` (at trial start and after every inner
    episode), ``"steps"`` (every ``every`` steps) or ``"doubling"`` (when the visits of some
    ``(s, a)`` since the last sample reach its count at that sample, as in UCRL2's episodes).
    Only the sub-envs due for a new sample are re-planned. The sample's ``Q`` and the counts at the
    sample are per-sub-env state in the tensordict (``psrl_q``, ``psrl_sa_at``, ``psrl_total_at``),
    drawn afresh where ``is_init`` marks a trial start.

    ``sampler``: ``"torch"`` (torch's Gamma sampler on the policy's generator) or ``"numba"`` (the
    compiled sampler of :mod:`brl_torchrl.posteriors._sampling_numba`, CPU: each sub-env's draw
    from its own stream, seeded from the policy's generator, sub-envs in parallel over cores;
    several times faster, the same posterior, other draws than ``"torch"`` for the same seed).

    ``horizon``: ``None`` (default) plans each sample's stationary γ-discounted optimum (the
    ``solver``'s). A positive int ``τ`` plans it as Osband, Russo & Van Roy (2013) do: the sample's
    optimal policy for ``τ`` undiscounted steps, by backward induction (:func:`finite_horizon`):
    ``Q_t = r̄ + P V_{t+1}``, ``V_t = max_a Q_t``, ``V_τ = 0``, for ``t = τ-1..0``; the policy acts
    greedily for ``Q_t`` where ``t`` is the number of steps since the last sample, clamped to
    ``τ-1``. Take ``schedule="steps", every=τ`` (or τ-step episodes) for the paper's PSRL. The
    state then holds ``Q_0..Q_{τ-1}`` (``psrl_q [τ, S, A]``) and the count at the sample
    (``psrl_total_at``) on every schedule; ``discount``, ``solver`` and ``epsilon`` are unused.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.modules.utils import get_env_transforms_from_module
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import chain
        >>> from brl_torchrl.beliefs import DirichletBelief
        >>> from brl_torchrl.policies import PSRLPolicy, known_rewards
        >>> prior = chain(prior="tied")
        >>> belief = DirichletBelief.from_prior(prior)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 4, seed=0), belief)
        >>> policy = PSRLPolicy(belief, rewards=known_rewards(prior, belief), schedule="steps", every=10,
        ...                     horizon=10, seed=0)
        >>> env = env.append_transform(get_env_transforms_from_module(policy))
        >>> td = env.rollout(20, policy)
        >>> td["next", "reward"].shape, td["next", "psrl_q"].shape
        (torch.Size([4, 20, 1]), torch.Size([4, 20, 10, 5, 2]))
    """

    prefix = "psrl"
    takes_support_prior = True

    def __init__(self, belief, *, schedule: str = "episode", every: int = 20, sampler: str = "torch",
                 horizon: int | None = None, **kwargs):
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon <= 0):
            raise ValueError(f"horizon must be None or a positive integer (the steps of each sample's "
                             f"finite-horizon plan), got {horizon!r}")
        self.horizon = horizon
        super().__init__(belief, **kwargs)
        if sampler not in PSRL_SAMPLERS:
            raise ValueError(f"sampler must be one of {PSRL_SAMPLERS}, got {sampler!r}")
        if sampler == "numba":
            if not numba_available():
                raise ValueError("sampler='numba' needs numba (pip install numba), or take sampler='torch'")
            if self.support_prior is not None:
                raise ValueError("sampler='numba' draws from the belief's Dirichlet posterior; the sparse "
                                 "support_prior is drawn by sampler='torch'")
        self.sampler = sampler
        if schedule not in PSRL_SCHEDULES:
            raise ValueError(f"schedule must be one of {PSRL_SCHEDULES}, got {schedule!r}")
        if isinstance(every, bool) or not isinstance(every, int) or every <= 0:
            raise ValueError(f"every must be a positive integer, got {every!r}")
        self.schedule, self.every = schedule, every
        # the finite-horizon plan reads the steps since the sample from the count at it
        self.tracks_pairs = schedule == "doubling"
        self.tracks_total = schedule == "steps" or horizon is not None
        self._declare_keys(["inner_done"] if schedule == "episode" else [])

    def state_spec(self) -> dict:
        spec = super().state_spec()
        if self.horizon is not None:  # Q_0..Q_{τ-1} of the sample
            S, A = self.posterior.num_states, self.posterior.num_actions
            spec[self.q_key] = ((self.horizon, S, A), F64)
        return spec

    def due(self, totals, sa, td, state):
        if self.schedule == "episode":
            inner = td.get("inner_done", None)
            values = state[self.values_key]
            if inner is None:
                return torch.zeros(values.shape[0], dtype=torch.bool, device=values.device)
            return inner.reshape(-1).to(values.device)
        if self.schedule == "steps":
            return (totals - state[self.total_key]) >= self.every
        at = state[self.sa_key]
        return ((sa - at) >= at.clamp_min(1)).flatten(1).any(-1)

    def new_plans(self, counts, stats, rows, state):
        # the draws of sample_probs; the model is built in the compiled solve where it applies
        if self.support_prior is not None:
            theta = self.support_prior.sample(counts[rows], self.posterior.possible, self.generator)
        elif self.sampler == "numba":
            theta = self.compiled_draws(self.posterior.posterior_alpha(counts[rows]))
        else:
            theta = sample_dirichlet(self.posterior.posterior_alpha(counts[rows]), self.generator)
        if self._rewards.numel() and self.horizon is None:
            fused = self.solve_dirichlet(theta, None, state[self.values_key][rows], add_prior=False)
            if fused is not None:
                return fused
        probs = self.posterior.model_probs(theta)
        if self._rewards.numel():
            r = self._rewards.expand(rows.numel(), *self._rewards.shape)
        else:
            r = self.posterior.sample_rewards(stats[rows], self.generator)
        if self.horizon is not None:
            return self.solve_finite_horizon(probs, r)
        return self.solve(probs, r, state[self.values_key][rows])

    def solve_finite_horizon(self, probs: torch.Tensor,
                             rewards: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The samples' ``τ``-step plans: ``(Q [m, τ, S, A], V_0 [m, S])`` by :func:`finite_horizon`
        (undiscounted, terminal states at 0)."""
        mdp = SparseTabularMDP(self.posterior.successors.to(probs.device), probs, rewards, discount=1.0,
                               terminal=self.posterior.terminal.to(probs.device), validate=False)
        plan = finite_horizon(mdp, self.horizon, return_q=True)
        return plan.q_values, plan.values[:, 0]

    def plan(self, counts, stats, td, state, init):
        q, state = super().plan(counts, stats, td, state, init)
        if self.horizon is None:
            return q, state
        t = (counts.sum((-1, -2)) - state[self.total_key]).long().clamp(0, self.horizon - 1)
        return q[torch.arange(q.shape[0], device=q.device), t.to(q.device)], state

    def compiled_draws(self, alpha: torch.Tensor) -> torch.Tensor:
        """``Dirichlet(alpha [m, G, K])`` draws by the compiled sampler, one stream per sub-env."""
        if alpha.device.type != "cpu":
            raise ValueError(f"sampler='numba' draws on the CPU; the belief's counts are on {alpha.device}: "
                             "take sampler='torch'")
        from brl_torchrl.posteriors._sampling_numba import dirichlet_draws

        seeds = torch.randint(-(2 ** 63), 2 ** 63 - 1, (alpha.shape[0],), generator=self.generator,
                              dtype=torch.int64).numpy().view(np.uint64)
        return torch.from_numpy(_keep_torch_threads(dirichlet_draws, alpha.to(F64).contiguous().numpy(), seeds))


class UCRL2Policy(_EpisodicPolicy):
    """UCRL2 (Jaksch, Ortner & Auer 2010): extended value iteration over all MDPs whose transition
    rows lie within ``‖p - p̂‖₁ ≤ √(14 S log(2 A t/δ) / max(1, n))`` of the empirical model and whose
    rewards lie within ``√(7 log(2 S A t/δ) / (2 max(1, n)))`` of the empirical means (known rewards:
    no reward slack). A new optimistic policy is computed when the visits of some ``(s, a)`` in the
    current episode reach its count at the episode's start. Undiscounted: EVI stops when
    ``sp(V' − V) < 1/√t``. Counts ignore the belief's prior (the empirical model); the support of
    each row is the belief's successor structure. State: ``ucrl2_q``, ``ucrl2_sa_at``,
    ``ucrl2_total_at``. A posterior with terminal states is refused (the average reward after a trial's
    end is not defined).
    """

    prefix = "ucrl2"
    tracks_total = False

    def __init__(self, belief, *, delta: float = 0.05, **kwargs):
        kwargs.setdefault("discount", 0.999)
        super().__init__(belief, **kwargs)
        if not 0 < delta < 1:
            raise ValueError(f"delta must lie in (0, 1), got {delta}")
        if bool(self.posterior.terminal.any()):  # the average reward after a trial's end is not defined
            raise ValueError(
                f"UCRL2Policy: the belief's posterior has terminal states "
                f"{self.posterior.terminal.nonzero().flatten().tolist()}; UCRL2 optimises the average reward of "
                f"an MDP without them (a terminal state ends the trial). Plan with a discounted agent "
                f"(ExploitPolicy, PSRLPolicy, BEBPolicy, MBIEEBPolicy), which values a terminal state at 0")
        self.delta = delta
        self._declare_keys()

    def due(self, totals, sa, td, state):
        at = state[self.sa_key]
        return ((sa - at) >= at.clamp_min(1)).flatten(1).any(-1)

    def new_plans(self, counts, stats, rows, state):
        post = self.posterior
        p_hat, n_sa = post.empirical_probs(counts[rows])
        t = counts[rows].sum((-1, -2)).clamp_min(1)
        S, A = post.num_states, post.num_actions
        log_term = torch.log(2 * A * t / self.delta).view(-1, 1, 1)
        radius = torch.sqrt(14 * S * log_term / n_sa.clamp_min(1))
        if self._rewards.numel():
            r = self._rewards.expand(rows.numel(), *self._rewards.shape)
            r_opt = (p_hat * r).sum(-1) if r.ndim == 4 else r
        else:
            st = stats[rows].to(F64)
            nr = post.reward_counts(st)
            r_opt = post.empirical_rewards(st) + torch.sqrt(
                7 * torch.log(2 * S * A * t / self.delta).view(-1, 1, 1) / (2 * nr.clamp_min(1)))
        succ, valid = post.successors.to(p_hat.device), post.valid.to(p_hat.device)
        q = extended_value_iteration(succ, valid, p_hat, r_opt, radius, 1.0 / torch.sqrt(t),
                                     self.max_iterations, on_cap="warn")
        return q, q.max(-1).values


class OptimisticADPPolicy(BeliefPlanningPolicy):
    """Active adaptive dynamic programming with an exploration function (Russell & Norvig,
    AIMA §21.3): plan on the learned model, but value every ``(s, a)`` tried fewer than ``n_e`` times
    at the optimistic ``r_plus / (1 - γ)``: ``Q⁺(s,a) = f(r̄ + γ Σ P V⁺, n(s,a))``."""

    def __init__(self, belief, *, r_plus: float, n_e: int = 5, **kwargs):
        super().__init__(belief, **kwargs)
        if isinstance(n_e, bool) or not isinstance(n_e, int) or n_e < 1:
            raise ValueError(f"n_e must be a positive integer, got {n_e!r}")
        if isinstance(r_plus, bool) or not isinstance(r_plus, (int, float)) or not math.isfinite(r_plus):
            raise ValueError(f"r_plus must be a finite number (the optimistic reward), got {r_plus!r}")
        self.r_plus, self.n_e = float(r_plus), n_e

    def plan(self, counts, stats, td, state, init):
        # the exploration function has no compiled kernel: the torch sweep on every backend
        probs = self.posterior.mean_probs(counts)
        r = self.mean_rewards(stats, counts.shape[0])
        mdp = SparseTabularMDP(self.posterior.successors.to(probs.device), probs, r, discount=self.discount,
                               terminal=self.posterior.terminal.to(probs.device), validate=False)
        q, v = exploration_value_iteration(mdp, self.posterior.group_totals(counts) < self.n_e,
                                           self.r_plus / (1 - self.discount), self.epsilon,
                                           self.max_iterations, state[self.values_key], on_cap="warn")
        return q, {self.values_key: v}
