"""Task distributions ``p(M)`` over tabular MDPs (the types shared by ``brl_envs``, which ships the
domains, and the agents here, which build posteriors and reference values from them).

Every prior here shares one *successor structure* across its tasks: ``successors[s, a, k]`` is the
``k``-th possible next state of ``(s, a)``. A task is a TensorDict with

* ``"probs"``   ``[..., S, A, K]`` -- ``P(successors[s,a,k] | s, a)``;
* ``"rewards"`` ``[..., S, A, K]`` -- the mean reward of that transition;
* ``"reward_std"`` ``[..., S, A, K]`` -- only for Gaussian reward noise;
* ``"params"``  ``[..., D]`` -- the task's free parameters in a compact float vector (what a
  privileged "task" observation exposes).

:class:`DirichletMDPPrior` is the conjugate family: Dirichlet distributions over the outcomes of
*parameter groups*, with (s, a) pairs tied to a group (Poupart et al. 2006), and a known-reward,
Beta-Bernoulli or Normal-Gamma reward model.
"""
from __future__ import annotations

import math
from collections import defaultdict
from typing import Iterable, Sequence

import torch
from tensordict import TensorDict

from brl_torchrl._structure import SuccessorSizes
from brl_torchrl.planning.mdp import SparseTabularMDP
from brl_torchrl.posteriors.sampling import sample_beta, sample_dirichlet, sample_gamma

__all__ = [
    "TabularPrior",
    "DirichletMDPPrior",
    "GoalPrior",
    "BetaRewards",
    "NormalGammaRewards",
    "successor_form",
]


def _as_batch(batch_size) -> tuple[int, ...]:
    if isinstance(batch_size, int) and not isinstance(batch_size, bool):
        batch_size = (batch_size,)
    if not isinstance(batch_size, (tuple, list, torch.Size)) or any(
            isinstance(b, bool) or not isinstance(b, int) or b < 0 for b in batch_size):
        raise ValueError(f"batch_size must be non-negative integers, got {batch_size!r}")
    return tuple(batch_size)


class TabularPrior(SuccessorSizes):
    """Base class of task distributions over MDPs with a shared successor structure.

    Subclasses set ``successors`` ``[S, A, K]``, ``initial`` ``[S]``, ``terminal`` ``[S]``,
    ``reward_noise`` (``"none"``, ``"bernoulli"``, ``"gaussian"``), ``discount`` (the domain's
    customary γ) and ``name``, and implement :meth:`sample` and optionally :meth:`true_task`.
    """

    name: str = "tabular"
    successors: torch.Tensor
    initial: torch.Tensor
    terminal: torch.Tensor
    reward_noise: str = "none"
    discount: float = 0.95
    #: (x, y) coordinates of each state, for the ``"coords"`` observation mode, or None.
    coords: torch.Tensor | None = None

    @property
    def num_successors(self) -> int:
        return self.successors.shape[2]

    @property
    def param_dim(self) -> int:
        raise NotImplementedError

    @property
    def is_point_mass(self) -> bool:
        """True when every sample is the same MDP (a known environment)."""
        return False

    def sample(self, batch_size, generator: torch.Generator | None = None,
               device=None) -> TensorDict:
        raise NotImplementedError

    def true_task(self) -> TensorDict | None:
        """The task of the real environment (batch ``[]``), or None for a pure distribution."""
        return None

    def mdp(self, task: TensorDict, discount: float | None = None) -> SparseTabularMDP:
        """The (batched) MDPs of ``task`` in successor form, float64."""
        probs = task["probs"].to(torch.float64)
        return SparseTabularMDP(
            self.successors.to(probs.device),
            probs,
            task["rewards"].to(torch.float64),
            initial=self.initial.to(probs.device, torch.float64),
            terminal=self.terminal.to(probs.device),
            discount=self.discount if discount is None else discount,
            validate=False,
        )

    def true_mdp(self, discount: float | None = None) -> SparseTabularMDP:
        task = self.true_task()
        if task is None:
            raise ValueError(f"{self.name}: this prior has no true MDP (it is a task distribution)")
        return self.mdp(task, discount)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(name={self.name!r}, S={self.num_states}, "
                f"A={self.num_actions}, K={self.num_successors})")


def _finite_positive(owner: str, name: str, value) -> torch.Tensor:
    """``value`` as a float64 tensor, every entry a finite number > 0 (``ValueError`` naming it otherwise:
    a NaN or infinite parameter would draw NaN rewards, which a Bernoulli env reads as 0)."""
    t = torch.as_tensor(value, dtype=torch.float64)
    if not bool((torch.isfinite(t) & (t > 0)).all()):
        raise ValueError(f"{owner}: {name} must be finite and > 0, got {value}")
    return t


class BetaRewards:
    """Bernoulli rewards with mean ``θ(s,a) ~ Beta(alpha[s,a], beta[s,a])``."""

    noise = "bernoulli"

    def __init__(self, alpha, beta):
        self.alpha = _finite_positive("BetaRewards", "alpha", alpha)
        self.beta = _finite_positive("BetaRewards", "beta", beta)

    def sample(self, batch, generator, shape=None):
        """Arm means ``[*batch, *shape]`` (default ``shape``: that of the parameters), no std."""
        shape = tuple(torch.broadcast_shapes(self.alpha.shape, self.beta.shape) if shape is None else shape)
        mean = sample_beta(self.alpha.expand(*batch, *shape), self.beta.expand(*batch, *shape), generator)
        return mean, None


class NormalGammaRewards:
    """Gaussian rewards ``N(μ, 1/τ)`` with ``τ ~ Gamma(a, rate b)``, ``μ | τ ~ N(μ0, 1/(λ τ))``."""

    noise = "gaussian"

    def __init__(self, mu0=1.0, lam=1.0, a=1.0, b=1.0):
        self.mu0 = torch.as_tensor(mu0, dtype=torch.float64)
        if not bool(torch.isfinite(self.mu0).all()):
            raise ValueError(f"NormalGammaRewards: mu0 must be finite, got {mu0}")
        self.lam = _finite_positive("NormalGammaRewards", "lam", lam)
        self.a = _finite_positive("NormalGammaRewards", "a", a)
        self.b = _finite_positive("NormalGammaRewards", "b", b)

    def sample(self, batch, generator, shape):
        a = self.a.expand(*batch, *shape)
        tau = sample_gamma(a, generator) / self.b
        tau = tau.clamp_min(1e-12)
        z = torch.randn(tau.shape, generator=generator, dtype=torch.float64)
        mu = self.mu0 + z / torch.sqrt(self.lam * tau)
        return mu, tau.rsqrt()


def successor_form(
    num_states: int,
    num_actions: int,
    transitions: Iterable[tuple[int, int, int, float, float]],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Aggregate ``(s, a, s', p, r)`` tuples into ``(successors, probs, rewards)`` ``[S, A, K]``.

    Duplicate ``(s, a, s')`` entries are merged (probabilities added; their rewards must agree).
    Rows are padded with probability 0 (padding points at ``s`` itself).
    """
    table: dict[tuple[int, int], dict[int, list[float]]] = defaultdict(dict)
    for s, a, s2, p, r in transitions:
        if p == 0:
            continue
        row = table[(s, a)]
        if s2 in row:
            if abs(row[s2][1] - r) > 1e-12:
                raise ValueError(f"(s={s}, a={a}, s'={s2}) has two different rewards")
            row[s2][0] += p
        else:
            row[s2] = [p, r]
    k = max((len(v) for v in table.values()), default=1)
    succ = torch.arange(num_states).view(-1, 1, 1).repeat(1, num_actions, k)
    probs = torch.zeros(num_states, num_actions, k, dtype=torch.float64)
    rewards = torch.zeros(num_states, num_actions, k, dtype=torch.float64)
    for s in range(num_states):
        for a in range(num_actions):
            row = table.get((s, a))
            if not row:
                raise ValueError(f"no transition given for (s={s}, a={a})")
            for j, (s2, (p, r)) in enumerate(sorted(row.items())):
                succ[s, a, j] = s2
                probs[s, a, j] = p
                rewards[s, a, j] = r
    return succ, probs, rewards


def _check_prior_discount(discount) -> float:
    if isinstance(discount, torch.Tensor) and discount.numel() == 1:
        discount = discount.item()
    if isinstance(discount, bool) or not isinstance(discount, (int, float)):
        raise ValueError(f"discount must be a number in [0, 1], got {discount!r}")
    if not 0 <= discount <= 1:  # also refuses NaN
        raise ValueError(f"discount must lie in [0, 1], got {discount!r}")
    return float(discount)


def _initial_distribution(initial, num_states: int) -> torch.Tensor:
    """An int start state in [0, S) or a distribution of length S summing to 1, as ``[S]``."""
    if isinstance(initial, torch.Tensor) and initial.ndim == 0 and not initial.is_floating_point():
        initial = int(initial)
    if isinstance(initial, bool):
        raise ValueError(f"initial must be a state index or a distribution, got {initial!r}")
    if isinstance(initial, int):
        if not 0 <= initial < num_states:
            raise ValueError(f"initial: start state {initial} is not a state in [0, {num_states})")
        init = torch.zeros(num_states, dtype=torch.float64)
        init[initial] = 1
        return init
    init = torch.as_tensor(initial, dtype=torch.float64)
    if init.shape != (num_states,):
        raise ValueError(f"initial must be a state index or a distribution of shape [{num_states}], "
                         f"got shape {tuple(init.shape)}")
    if not bool(torch.isfinite(init).all()) or (init < 0).any():
        raise ValueError("initial: the start distribution must be finite and non-negative")
    if abs(init.sum().item() - 1) > 1e-6:
        raise ValueError(f"initial: the start distribution must sum to 1, got a sum of {init.sum().item():.6g}")
    return init


def _not_states(t: torch.Tensor, num_states: int) -> torch.Tensor:
    """Where the entries of ``t`` are not state indices in ``[0, num_states)`` (fractional or NaN included)."""
    out = (t < 0) | (t >= num_states)
    if t.is_floating_point():
        out = out | (t != t.round())  # (NaN != NaN)
    return out


def _check_known_probs(known: torch.Tensor, group: torch.Tensor, shape) -> None:
    """Rows of ``known_probs`` used by known pairs (``group == -1``) must be distributions."""
    if known.shape != tuple(shape):
        raise ValueError(f"known_probs must be [S, A, K] = {list(shape)}, got {tuple(known.shape)}")
    rows = group == -1
    if not rows.any():
        return
    if not bool(torch.isfinite(known).all()):
        raise ValueError("known_probs must be finite (no inf or NaN)")
    neg = (known < 0) & rows[..., None]
    if neg.any():
        s, a, k = torch.nonzero(neg)[0].tolist()
        raise ValueError(f"known_probs: negative probability {known[s, a, k].item():.4g} at (s={s}, a={a}, k={k})")
    sums = known.sum(-1)
    bad = ((sums - 1).abs() > 1e-6) & rows
    if bad.any():
        s, a = torch.nonzero(bad)[0].tolist()
        raise ValueError(
            f"known_probs: the known next-state distribution of (s={s}, a={a}) (group -1) sums to "
            f"{sums[s, a].item():.6g}, expected 1"
        )


class DirichletMDPPrior(TabularPrior):
    """Dirichlet priors over transition outcomes with parameter tying.

    ``θ_g ~ Dirichlet(alpha[g])`` for each parameter group ``g``; ``(s, a)`` with
    ``group[s, a] = g`` moves to ``successors[s, a, k]`` with probability ``θ_g[k]``. Pairs with
    ``group = -1`` are known and use ``known_probs``. Zero entries of ``alpha`` mark outcomes that
    are structurally impossible. Rewards are known (``rewards[s, a, k]``), or drawn per ``(s, a)``
    from ``reward_prior`` (:class:`BetaRewards`, :class:`NormalGammaRewards`).

    Example (Chain with one tied slip probability):
        >>> from brl_envs.domains import chain
        >>> prior = chain(prior="tied")
        >>> prior.sample(3)["probs"].shape
        torch.Size([3, 5, 2, 2])
    """

    def __init__(
        self,
        successors: torch.Tensor,
        group: torch.Tensor,
        alpha: torch.Tensor,
        rewards: torch.Tensor,
        *,
        known_probs: torch.Tensor | None = None,
        true_theta: torch.Tensor | None = None,
        true_reward_means: torch.Tensor | None = None,
        reward_prior: BetaRewards | NormalGammaRewards | None = None,
        initial: torch.Tensor | int = 0,
        terminal: torch.Tensor | None = None,
        discount: float = 0.95,
        name: str = "dirichlet",
        coords: torch.Tensor | None = None,
    ):
        self.successors = torch.as_tensor(successors).long()
        if self.successors.ndim != 3:
            raise ValueError(f"successors must be [S, A, K], got {tuple(self.successors.shape)}")
        S, A, K = self.successors.shape
        bad = (self.successors < 0) | (self.successors >= S)
        if bad.any():
            s_, a_, k_ = torch.nonzero(bad)[0].tolist()
            raise ValueError(
                f"successors: entry {self.successors[s_, a_, k_].item()} at (s={s_}, a={a_}, k={k_}) "
                f"is not a state in [0, {S})"
            )
        self.group = torch.as_tensor(group).long()
        if self.group.shape != (S, A):
            raise ValueError(f"group must be [S, A] = [{S}, {A}], got {tuple(self.group.shape)}")
        alpha_t = torch.as_tensor(alpha, dtype=torch.float64)
        if alpha_t.shape[-1:] != (K,) or alpha_t.ndim > 2:  # a reshape would split a row into groups
            raise ValueError(f"alpha must be [G, K] (K = {K} outcomes), or [K] for one group, got shape "
                             f"{tuple(alpha_t.shape)}")
        self.alpha = alpha_t.reshape(-1, K)
        G = self.alpha.shape[0]
        if not bool(torch.isfinite(self.alpha).all()):
            raise ValueError("alpha: Dirichlet pseudo-counts must be finite (no inf or NaN)")
        if (self.alpha < 0).any():
            raise ValueError("alpha: Dirichlet pseudo-counts must be >= 0 (0 = impossible outcome)")
        if G and not (self.alpha.sum(-1) > 0).all():
            raise ValueError("alpha: every parameter group needs a positive pseudo-count")
        if ((self.group < -1) | (self.group >= G)).any():
            raise ValueError(f"group entries must be -1 (known) or a group id in [0, {G})")
        if (self.group == -1).any():
            if known_probs is None:
                raise ValueError("known_probs is required for (s, a) pairs with group -1")
        self.known_probs = (
            torch.zeros(S, A, K, dtype=torch.float64) if known_probs is None
            else torch.as_tensor(known_probs, dtype=torch.float64)
        )
        _check_known_probs(self.known_probs, self.group, (S, A, K))
        rewards = torch.as_tensor(rewards, dtype=torch.float64)
        try:
            self.rewards = rewards.expand(S, A, K).clone()
        except RuntimeError:
            raise ValueError(f"rewards must be [S, A, K] = [{S}, {A}, {K}] (or broadcast to it), got "
                             f"{tuple(rewards.shape)}") from None
        if not bool(torch.isfinite(self.rewards).all()):
            raise ValueError("rewards must be finite (no inf or NaN)")
        self.reward_prior = reward_prior
        self.reward_noise = "none" if reward_prior is None else reward_prior.noise
        if reward_prior is not None:
            fields = ("alpha", "beta") if isinstance(reward_prior, BetaRewards) else ("mu0", "lam", "a", "b")
            for field in fields:
                shape = tuple(getattr(reward_prior, field).shape)
                try:
                    ok = torch.broadcast_shapes(shape, (S, A)) == (S, A)
                except RuntimeError:
                    ok = False
                if not ok:
                    kind = type(reward_prior).__name__
                    raise ValueError(f"prior {name!r}: reward_prior {kind} {field} of shape {shape} does not "
                                     f"broadcast to [S, A] = [{S}, {A}]")
        self.true_theta = None if true_theta is None else torch.as_tensor(true_theta, dtype=torch.float64)
        if self.true_theta is not None and self.true_theta.shape != self.alpha.shape:
            raise ValueError(f"true_theta must be [G, K] = {list(self.alpha.shape)}, got "
                             f"{tuple(self.true_theta.shape)}")
        self.true_reward_means = None
        if true_reward_means is not None:
            if reward_prior is None:
                raise ValueError(f"prior {name!r}: true_reward_means needs a reward_prior (the rewards are known: "
                                 f"give them as rewards)")
            means = torch.as_tensor(true_reward_means, dtype=torch.float64)
            if means.shape != (S, A):
                raise ValueError(f"prior {name!r}: true_reward_means must be [S, A] = [{S}, {A}], got "
                                 f"{tuple(means.shape)}")
            bad = ~torch.isfinite(means)
            if self.reward_noise == "bernoulli":
                bad = bad | (means < 0) | (means > 1)
            if bool(bad.any()):
                s_, a_ = torch.nonzero(bad)[0].tolist()
                allowed = "lie in [0, 1] (Bernoulli rewards)" if self.reward_noise == "bernoulli" else "be finite"
                raise ValueError(f"prior {name!r}: true_reward_means must {allowed}, got "
                                 f"{means[s_, a_].item():.6g} at (s={s_}, a={a_})")
            self.true_reward_means = means
        self.initial = _initial_distribution(initial, S)
        self.terminal = (torch.zeros(S, dtype=torch.bool) if terminal is None
                         else torch.as_tensor(terminal, dtype=torch.bool))
        if self.terminal.shape != (S,):
            raise ValueError(f"terminal must be a bool mask of shape [{S}], got {tuple(self.terminal.shape)}")
        self.discount = _check_prior_discount(discount)
        self.name = name
        self.coords = coords
        # Structural validation: the truth (or the known part) must be a proper MDP.
        if self.true_theta is not None:
            self.true_mdp().validate()

    @property
    def num_groups(self) -> int:
        return self.alpha.shape[0]

    @property
    def param_dim(self) -> int:
        d = self.num_groups * self.num_successors
        if self.reward_prior is not None:
            d += self.num_states * self.num_actions
        return d

    @property
    def is_point_mass(self) -> bool:
        return self.num_groups == 0 and self.reward_prior is None

    def _probs(self, theta: torch.Tensor) -> torch.Tensor:
        batch = theta.shape[:-2]
        S, A, K = self.successors.shape
        known = self.known_probs.to(theta).expand(*batch, S, A, K)
        if self.num_groups == 0:
            return known
        tied = theta[..., self.group.clamp_min(0).to(theta.device), :]
        return torch.where((self.group >= 0).to(theta.device)[..., None], tied, known)

    def _task(self, theta: torch.Tensor, reward_mean: torch.Tensor | None,
              reward_std: torch.Tensor | None, batch) -> TensorDict:
        S, A, K = self.successors.shape
        probs = self._probs(theta)
        params = [theta.reshape(*batch, -1)]
        if reward_mean is None:
            rewards = self.rewards.to(theta).expand(*batch, S, A, K)
        else:
            rewards = reward_mean.unsqueeze(-1).expand(*batch, S, A, K)
            params.append(reward_mean.reshape(*batch, -1))
        data = {"probs": probs, "rewards": rewards, "params": torch.cat(params, -1)}
        if reward_std is not None:
            data["reward_std"] = reward_std.unsqueeze(-1).expand(*batch, S, A, K)
        return TensorDict(data, batch_size=batch)

    def sample(self, batch_size, generator=None, device=None) -> TensorDict:
        batch = _as_batch(batch_size)
        theta = sample_dirichlet(self.alpha.expand(*batch, *self.alpha.shape), generator)
        reward_mean = reward_std = None
        if isinstance(self.reward_prior, NormalGammaRewards):
            reward_mean, reward_std = self.reward_prior.sample(
                batch, generator, (self.num_states, self.num_actions))
        elif self.reward_prior is not None:
            reward_mean, reward_std = self.reward_prior.sample(
                batch, generator, (self.num_states, self.num_actions))
        task = self._task(theta, reward_mean, reward_std, batch)
        return task.to(device) if device is not None else task

    def true_task(self) -> TensorDict | None:
        if self.num_groups and self.true_theta is None:
            return None
        if self.reward_prior is not None and self.true_reward_means is None:
            return None
        theta = (self.true_theta if self.num_groups
                 else torch.zeros(0, self.num_successors, dtype=torch.float64))
        std = None
        if self.reward_noise == "gaussian":
            raise ValueError(f"{self.name}: a Gaussian-reward prior has no single true task")
        return self._task(theta, self.true_reward_means, std, ())

    def point_mass(self) -> "DirichletMDPPrior":
        """The known environment: a prior concentrated on :meth:`true_task`."""
        task = self.true_task()
        if task is None:
            raise ValueError(f"{self.name}: no true MDP to concentrate the prior on")
        S, A, K = self.successors.shape
        rewards = task["rewards"]
        return DirichletMDPPrior(
            self.successors, torch.full((S, A), -1), torch.zeros(0, K), rewards,
            known_probs=task["probs"], initial=self.initial, terminal=self.terminal,
            discount=self.discount, name=self.name, coords=self.coords,
        )


class GoalPrior(TabularPrior):
    """Known deterministic dynamics, reward ``+goal_reward`` on arriving in (or staying at) a goal
    cell drawn uniformly from ``goal_cells`` and ``step_reward`` elsewhere (variBAD gridworld).

    Examples:
        >>> from brl_envs.domains import varibad_gridworld
        >>> task = varibad_gridworld().sample(2)
        >>> task["goal"].shape
        torch.Size([2])
    """

    def __init__(
        self,
        successors: torch.Tensor,
        goal_cells: Sequence[int],
        *,
        goal_reward: float = 1.0,
        step_reward: float = -0.1,
        initial: int = 0,
        discount: float = 0.95,
        name: str = "goal",
        coords: torch.Tensor | None = None,
    ):
        self.successors = torch.as_tensor(successors).long()
        S, A, K = self.successors.shape
        if K != 1:
            raise ValueError("GoalPrior needs deterministic dynamics (K = 1 successor)")
        cells = torch.as_tensor(goal_cells).reshape(-1) if isinstance(goal_cells, torch.Tensor) else \
            torch.as_tensor(list(goal_cells))
        if cells.numel() == 0 or cells.dtype == torch.bool:
            raise ValueError(f"goal_cells must be a non-empty list of states in [0, {S}), got {goal_cells!r}")
        bad = _not_states(cells, S)
        if bool(bad.any()):  # a fractional cell was truncated (2.7 became 2)
            raise ValueError(f"goal_cells must be a non-empty list of states in [0, {S}), got "
                             f"{cells[bad][0].item():g}")
        self.goal_cells = cells.long()
        for field, value in (("goal_reward", goal_reward), ("step_reward", step_reward)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"GoalPrior: {field} must be a finite number, got {value!r}")
        if goal_reward == step_reward:  # the goal could never be told apart from another cell
            raise ValueError(f"GoalPrior: goal_reward and step_reward must differ, both are {goal_reward!r}")
        self.goal_reward = float(goal_reward)
        self.step_reward = float(step_reward)
        if isinstance(initial, torch.Tensor) and initial.ndim == 0 and not initial.is_floating_point():
            initial = int(initial)
        if isinstance(initial, bool) or not isinstance(initial, int):
            raise ValueError(f"GoalPrior: initial must be a start state index, got {initial!r}")
        self.initial = _initial_distribution(initial, S)
        self.terminal = torch.zeros(S, dtype=torch.bool)
        self.discount = _check_prior_discount(discount)
        self.name = name
        self.coords = coords

    @property
    def param_dim(self) -> int:
        return 1

    def task_for_goals(self, goal: torch.Tensor) -> TensorDict:
        """The tasks whose goal cells are ``goal`` (any batch shape of state indices)."""
        goal = torch.as_tensor(goal)
        bad = _not_states(goal, self.num_states)
        if bool(bad.any()):  # a goal outside the grid would give a task with no goal (step_reward everywhere)
            raise ValueError(f"task_for_goals: goal {goal[bad][0].item():g} is not a state in "
                             f"[0, {self.num_states})")
        return self._goal_tasks(goal.long())

    def _goal_tasks(self, goal: torch.Tensor) -> TensorDict:
        batch = tuple(goal.shape)
        succ = self.successors.to(goal.device)
        hit = succ.expand(*batch, *succ.shape) == goal.view(*batch, 1, 1, 1)
        rewards = torch.where(hit, self.goal_reward, self.step_reward).to(torch.float64)
        probs = torch.ones(*batch, *succ.shape, dtype=torch.float64, device=goal.device)
        return TensorDict(
            {"probs": probs, "rewards": rewards, "goal": goal,
             "params": goal.to(torch.float64).unsqueeze(-1)},
            batch_size=batch,
        )

    def sample(self, batch_size, generator=None, device=None) -> TensorDict:
        batch = _as_batch(batch_size)
        n = len(self.goal_cells)
        idx = torch.randint(n, batch, generator=generator)
        task = self._goal_tasks(self.goal_cells[idx])  # (goal_cells are checked states)
        return task.to(device) if device is not None else task
