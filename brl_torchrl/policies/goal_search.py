"""Reference policies of goal-search domains (:class:`~brl_envs.GoalPrior`, variBAD's gridworld).

Each is a ``TensorDictModuleBase`` policy, batched over the sub-envs: it reads the current cell (state
index, one-hot or grid coordinates) and its own inputs from the tensordict and writes ``"action"``
(index or one-hot). Moving "to" a cell means a shortest path of the known dynamics, each step drawn
uniformly at random among the actions whose successor is closest to the cell (the policy's own
``torch.Generator``), and staying there once reached.

* :class:`GoalOraclePolicy` -- knows the goal (the privileged ``"task"`` key): goes to it.
* :class:`PosteriorSamplingGoalPolicy` -- at the start of every inner episode draws a goal from the
  exact posterior (``"goal_posterior"``, :class:`~brl_torchrl.beliefs.goal_posterior.GoalPosterior`)
  and goes to it (Strens 2000).
* :class:`BayesOptimalGoalPolicy` -- follows the exact Bayes-optimal open-loop plan of
  :func:`~brl_torchrl.planning.goal_search.goal_search_bayes_optimal` until the goal is known, then
  goes to it.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from brl_torchrl.beliefs.goal_posterior import GOAL_OBSERVATION_MODES, cells_from_observation, goal_prior_probs
from brl_torchrl.planning.goal_search import GoalSearchResult, goal_distances, goal_search_bayes_optimal

from ._base import StatefulPolicy

__all__ = ["GoalOraclePolicy", "PosteriorSamplingGoalPolicy", "BayesOptimalGoalPolicy"]

_ACTION_ENCODINGS = ("categorical", "one_hot")


class _GoalPolicy(TensorDictModuleBase):
    """Shared pieces: cells from observations, shortest-path moves, action encoding."""

    def __init__(self, prior, *, observation_key="observation", action_key="action",
                 observation_mode: str | None = None, action_encoding: str = "categorical",
                 seed: int | None = None):
        super().__init__()
        name = type(self).__name__
        goal_prior_probs(prior, f"{name}: prior")  # a GoalPrior, or a clear error
        if observation_mode is not None and observation_mode not in GOAL_OBSERVATION_MODES:
            raise ValueError(f"{name}: observation_mode must be one of {GOAL_OBSERVATION_MODES} or None "
                             f"(inferred from the observations), got {observation_mode!r}")
        if observation_mode == "coords" and prior.coords is None:
            raise ValueError(f"{name}: observation_mode='coords' needs a grid prior; {prior.name} has none")
        if action_encoding not in _ACTION_ENCODINGS:
            raise ValueError(f"{name}: action_encoding must be one of {_ACTION_ENCODINGS}, got "
                             f"{action_encoding!r}")
        self.prior = prior
        self.num_states, self.num_actions = prior.num_states, prior.num_actions
        self.observation_mode, self.action_encoding = observation_mode, action_encoding
        self.observation_key, self.action_key = observation_key, action_key
        succ = prior.successors[..., 0]
        dist = goal_distances(prior)
        dist = torch.where(dist < 0, torch.full_like(dist, 1 << 30), dist)
        to = dist.t()[:, succ]  # [target, s, a]: distance of the successor to the target
        self.register_buffer("_toward", to == to.min(-1, keepdim=True).values)
        self.register_buffer("_succ", succ.clone())
        coords = prior.coords if prior.coords is not None else torch.zeros(0, 2)
        self.register_buffer("_coords", torch.as_tensor(coords, dtype=torch.float32))
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        self.out_keys = [action_key]

    def _mode(self, value: torch.Tensor) -> str:
        if self.observation_mode is not None:
            return self.observation_mode
        if not value.dtype.is_floating_point:
            return "index"
        if value.shape[-1] == self.num_states and self.num_states != 2:
            return "one_hot"
        if value.shape[-1] == 2 and self._coords.numel():
            return "coords"
        raise ValueError(f"{type(self).__name__}: cannot read cells from {self.observation_key!r} "
                         f"(dtype {value.dtype}, shape {tuple(value.shape)}); pass observation_mode= "
                         f"(one of {GOAL_OBSERVATION_MODES})")

    def cells(self, td: TensorDictBase) -> torch.Tensor:
        value = td.get(self.observation_key)
        mode = self._mode(value)
        return cells_from_observation(value, mode, self._coords).reshape(-1)

    def move_to(self, cell: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """One step of a shortest path from ``cell [n]`` to ``target [n]`` (stay once there), ties
        uniformly at random."""
        mask = self._toward[target, cell]
        noise = torch.rand(mask.shape, generator=self.generator).to(mask.device)
        return torch.where(mask, noise + 1, torch.zeros((), device=mask.device)).argmax(-1)

    def write_action(self, td: TensorDictBase, action: torch.Tensor) -> TensorDictBase:
        batch = td.batch_size
        if self.action_encoding == "one_hot":
            action = torch.nn.functional.one_hot(action, self.num_actions).reshape(*batch, self.num_actions)
        else:
            action = action.reshape(batch)
        td.set(self.action_key, action.to(td.device) if td.device is not None else action)
        return td


class GoalOraclePolicy(_GoalPolicy):
    """The oracle: reads the goal from the privileged ``task`` key (the env's ``expose_task=True``
    goal index) and goes to it by a shortest path, then stays -- the per-episode optimum
    :func:`~brl_torchrl.planning.goal_search.goal_oracle_returns`.

    Examples:
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import varibad_gridworld
        >>> prior = varibad_gridworld()
        >>> env = TabularBAMDPEnv(prior, 4, episodes_per_trial=1, horizon=15, tasks="prior",
        ...                       expose_task=True, seed=0)
        >>> td = env.rollout(15, GoalOraclePolicy(prior, seed=0))
        >>> bool((td["next", "final_observation"][:, -1] == td["task"][:, -1, 0].long()).all())
        True
    """

    def __init__(self, prior, *, task_key="task", **kwargs):
        super().__init__(prior, **kwargs)
        self.task_key = task_key
        self.in_keys = [self.observation_key, task_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        task = tensordict.get(self.task_key, None)
        if task is None:
            raise KeyError(f"GoalOraclePolicy needs the privileged {self.task_key!r} key: build the env "
                           f"with expose_task=True")
        cell = self.cells(tensordict)
        target = task.reshape(cell.shape[0], -1)[:, 0].round().long().to(cell.device)
        return self.write_action(tensordict, self.move_to(cell, target))


class PosteriorSamplingGoalPolicy(StatefulPolicy, _GoalPolicy):
    """Posterior sampling (Strens 2000; Osband, Russo & Van Roy 2013) on the goal posterior: at the
    start of every inner episode draw ``ĝ ~ b(g)`` from ``goal_posterior`` and go to ``ĝ``. With
    ``commit=True`` (pure posterior sampling) the agent keeps going to ``ĝ`` when it passes the goal
    on the way; ``commit=False`` stops on the goal once it is found. The exact per-episode values are
    :func:`~brl_torchrl.planning.goal_search.posterior_sampling_goal_returns`.

    The sample is per-sub-env state carried in the tensordict (``ps_goal``, with the episode it was
    drawn in, ``ps_episode``): it is redrawn at a trial start (``is_init``) and when the env's
    ``episode`` index changes. The env needs ``InitTracker()`` and :meth:`make_tensordict_primer`
    (or a ``Collector`` with ``auto_register_policy_transforms=True``).

    Examples:
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import varibad_gridworld
        >>> from brl_torchrl.beliefs import GoalPosterior
        >>> prior = varibad_gridworld()
        >>> policy = PosteriorSamplingGoalPolicy(prior, seed=0)
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 4, episodes_per_trial=4, horizon=15, tasks="prior",
        ...                      seed=0),
        ...                      Compose(GoalPosterior(prior), InitTracker(), policy.make_tensordict_primer()))
        >>> env.rollout(60, policy)["next", "reward"].shape
        torch.Size([4, 60, 1])
    """

    def __init__(self, prior, *, commit: bool = True, posterior_key="goal_posterior", episode_key="episode",
                 **kwargs):
        super().__init__(prior, **kwargs)
        self.commit = bool(commit)
        self.posterior_key, self.episode_key = posterior_key, episode_key
        self.in_keys = [self.observation_key, posterior_key, episode_key, *self.state_spec(), self.init_key]
        self.out_keys = self.out_keys + [("next", k) for k in self.state_spec()]

    def state_spec(self) -> dict:
        return {"ps_goal": ((), torch.long), "ps_episode": ((), torch.long)}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        post = tensordict.get(self.posterior_key, None)
        if post is None:
            raise KeyError(f"PosteriorSamplingGoalPolicy needs {self.posterior_key!r}: add a GoalPosterior "
                           f"transform to the env")
        cell = self.cells(tensordict)
        n = cell.shape[0]
        post = post.reshape(n, -1).to(cell.device)
        episode = tensordict.get(self.episode_key).reshape(n).to(cell.device).long()
        state, init = self.read_state(tensordict, n)
        target = state["ps_goal"].to(cell.device).clone()
        due = init.to(cell.device) | (episode != state["ps_episode"].to(cell.device))
        rows = due.nonzero().squeeze(-1)
        if rows.numel():
            draw = torch.multinomial(post[rows].double().cpu(), 1, generator=self.generator).squeeze(-1)
            target[rows] = draw.to(cell.device)
        if not self.commit:
            target = torch.where((post > 0).sum(-1) == 1, post.argmax(-1), target)
        self.write_state(tensordict, {"ps_goal": target, "ps_episode": episode})
        return self.write_action(tensordict, self.move_to(cell, target))


class BayesOptimalGoalPolicy(_GoalPolicy):
    """The exact Bayes-optimal policy of a goal-search trial: the open-loop plan of
    :func:`~brl_torchrl.planning.goal_search.goal_search_bayes_optimal` while the goal is unknown,
    then a shortest path to the goal (when ``goal_posterior`` is one-hot).

    The policy is stateless: an optimal plan never repeats ``(episode, cell, unvisited candidates)``
    with different actions (a loop without a new visit would only delay later visits), so the action
    is looked up from the env's ``episode`` index, the cell and the posterior's support; this works
    under partial resets. A history that the plan does not produce raises an error.

    Args:
        prior: the env's :class:`~brl_envs.GoalPrior`.
        horizon, episodes, discount: the trial the plan is solved for (ignored with ``result=``).
        result: a precomputed :class:`~brl_torchrl.planning.goal_search.GoalSearchResult`.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import varibad_gridworld
        >>> from brl_torchrl.beliefs.goal_posterior import GoalPosterior
        >>> prior = varibad_gridworld()
        >>> env = TransformedEnv(TabularBAMDPEnv(prior, 4, episodes_per_trial=4, horizon=15,
        ...                                      tasks="prior", seed=0), GoalPosterior(prior))
        >>> td = env.rollout(60, BayesOptimalGoalPolicy(prior))
        >>> bool((td["next", "goal_posterior"][:, 29] > 0).sum(-1).eq(1).all())  # found within 2 episodes
        True
    """

    def __init__(self, prior, *, horizon: int = 15, episodes: int = 4, discount: float | None = None,
                 result: GoalSearchResult | None = None, posterior_key="goal_posterior", episode_key="episode",
                 **kwargs):
        super().__init__(prior, **kwargs)
        if result is None:
            result = goal_search_bayes_optimal(prior, horizon=horizon, episodes=episodes, discount=discount)
        elif not isinstance(result, GoalSearchResult):
            raise TypeError(f"result must be a GoalSearchResult, got {type(result).__name__}")
        self.result = result
        self.posterior_key, self.episode_key = posterior_key, episode_key
        self.in_keys = [self.observation_key, posterior_key, episode_key]
        cand = prior.goal_cells
        n, S, E = len(cand), self.num_states, result.episodes
        if n + S.bit_length() + E.bit_length() > 62:
            raise ValueError(f"BayesOptimalGoalPolicy: {n} candidates x {S} cells do not fit a 62-bit plan key")
        self._n = n
        keys = {}
        bit = {int(c): i for i, c in enumerate(cand)}
        mask = (1 << n) - 1
        for e in range(E):
            for t in range(result.horizon):
                s = int(result.states[e, t])
                key = ((e * S + s) << n) | mask
                a = int(result.plan[e, t])
                if keys.get(key, a) != a:
                    raise RuntimeError(f"BayesOptimalGoalPolicy: the plan repeats episode {e}, cell {s} and "
                                       f"unvisited set with two actions; cannot act statelessly")
                keys[key] = a
                s2 = int(result.states[e, t + 1])
                if s2 in bit:
                    mask &= ~(1 << bit[s2])
        order = sorted(keys)
        self.register_buffer("_keys", torch.tensor(order, dtype=torch.long))
        self.register_buffer("_acts", torch.tensor([keys[k] for k in order], dtype=torch.long))
        self.register_buffer("_cand", cand.clone())
        self.register_buffer("_bits", (1 << torch.arange(n, dtype=torch.long)))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        post = tensordict.get(self.posterior_key, None)
        if post is None:
            raise KeyError(f"BayesOptimalGoalPolicy needs {self.posterior_key!r}: add a GoalPosterior "
                           f"transform to the env")
        cell = self.cells(tensordict)
        n = cell.shape[0]
        dev = cell.device
        post = post.reshape(n, -1).to(dev)
        episode = tensordict.get(self.episode_key).reshape(n).to(dev).long()
        known = (post > 0).sum(-1) == 1
        action = self.move_to(cell, post.argmax(-1))
        if bool((~known).any()):
            if bool((episode >= self.result.episodes).any()):
                raise ValueError(f"BayesOptimalGoalPolicy: the plan covers {self.result.episodes} inner "
                                 f"episodes; the env is in episode {int(episode.max())}")
            unvisited = ((post[:, self._cand] > 0).long() * self._bits).sum(-1)
            key = ((episode * self.num_states + cell) << self._n) | unvisited
            pos = torch.searchsorted(self._keys, key).clamp_max(self._keys.numel() - 1)
            hit = self._keys[pos] == key
            lost = ~known & ~hit
            if bool(lost.any()):
                i = int(torch.nonzero(lost)[0])
                raise RuntimeError(f"BayesOptimalGoalPolicy: sub-env {i} (episode {int(episode[i])}, cell "
                                   f"{int(cell[i])}) is off the Bayes-optimal plan: its history was not "
                                   f"produced by this policy")
            action = torch.where(known, action, self._acts[pos])
        return self.write_action(tensordict, action)
