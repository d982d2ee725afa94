"""Exact Bayes-optimal and posterior-sampling values of goal-search BAMDPs (:class:`~brl_envs.GoalPrior`).

In a goal-search domain (variBAD's gridworld, Zintgraf et al. 2020) the dynamics are known and
deterministic and the only unknown is the goal ``g``, uniform over ``C`` candidate cells; a step pays
``r_goal`` on arriving at (or staying on) the goal and ``r_step`` elsewhere, so it only reveals whether
the cell reached is the goal. Before the goal is found every history is therefore deterministic and
the Bayes-optimal behaviour is an *open-loop plan* (one action sequence per inner episode); once the
goal is found the agent goes to it by a shortest path and stays (the oracle). The expected return is
additive over goals: with ``τ_g = (e_g, k_g)`` the first visit of ``g`` by the plan (inner episode
``e``, step ``k``; never visited: no gain),

    J(plan) = J_∅ + (1/C) Σ_g [w_{e_g}(k_g) + L_{e_g}(g)],
    w_e(k) = (r_goal - r_step) Σ_{j=k..H} γ^{eH+j-1},   L_e(g) = Σ_{e'>e} w_{e'}(max(1, d(s_0, g))),

where ``J_∅`` is the return when the goal is never found. :func:`goal_search_bayes_optimal` maximises
``J`` exactly by depth-first branch and bound over ``(episode, step, cell, unvisited set)`` with
memoised dominance and the admissible bound "each unvisited goal is found at the earliest free step
of this episode it can reach (at most one per step), else at its distance in the next episode".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ._goal_search_numba import branch_and_bound, ps_layers, search_bound

__all__ = [
    "GoalSearchResult",
    "goal_search_bayes_optimal",
    "goal_oracle_returns",
    "goal_plan_returns",
    "goal_distances",
    "posterior_sampling_goal_returns",
]

_FAR = 1 << 30  # distance of an unreachable cell


# --------------------------------------------------------------------------- domain helpers
_GOAL_PRIOR_ATTRS = ("successors", "goal_cells", "goal_reward", "step_reward", "initial")


def _check_goal_prior(prior, what: str = "prior"):
    """The prior's arrays as numpy, or a clear error. Duck-typed on the attributes of a goal-search
    prior (a ``GoalPrior``), so that this module imports no prior class and ``brl_torchrl`` never
    imports ``brl_envs``."""
    missing = [name for name in _GOAL_PRIOR_ATTRS if not hasattr(prior, name)]
    if missing:
        raise TypeError(f"{what} must be a goal-search prior such as a GoalPrior (e.g. "
                        f"brl_envs.domains.varibad_gridworld()) with attributes {', '.join(_GOAL_PRIOR_ATTRS)}; "
                        f"got {type(prior).__name__}, which lacks {', '.join(missing)}")
    succ = torch.as_tensor(prior.successors)
    if succ.ndim != 3 or succ.shape[-1] != 1:
        raise TypeError(f"{what}: a goal-search prior (GoalPrior) has deterministic successors [S, A, 1], "
                        f"got shape {tuple(succ.shape)}")
    goals = torch.as_tensor(prior.goal_cells).tolist()
    if len(set(goals)) != len(goals):
        raise ValueError(f"{what}: goal_cells lists a cell twice; exact goal search needs a uniform goal "
                         f"prior over distinct cells")
    if not prior.goal_reward > prior.step_reward:
        raise ValueError(f"{what}: goal_reward ({prior.goal_reward}) must exceed step_reward "
                         f"({prior.step_reward})")
    init = torch.as_tensor(prior.initial)
    if not bool((init == 1).any()):
        raise ValueError(f"{what}: goal search needs a single start state (initial is not a point mass)")
    terminal = getattr(prior, "terminal", None)
    if terminal is not None and bool(torch.as_tensor(terminal).any()):
        raise ValueError(f"{what}: goal search assumes inner episodes of fixed length (no terminal states)")
    succ = succ[..., 0].numpy().astype(np.int64)
    return succ, np.asarray(goals, dtype=np.int64), int(init.argmax())


def _check_int(name, value, minimum=1):
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def _check_discount(discount):
    if discount is None:
        return 1.0
    discount = float(discount)
    if not 0 < discount <= 1:
        raise ValueError(f"discount must lie in (0, 1] (or be None: undiscounted), got {discount}")
    return discount


def _bfs(succ: np.ndarray) -> np.ndarray:
    S = succ.shape[0]
    dist = np.full((S, S), _FAR, dtype=np.int64)
    for s in range(S):
        dist[s, s] = 0
        frontier = [s]
        while frontier:
            nxt = []
            for u in frontier:
                for v in succ[u]:
                    if dist[s, v] == _FAR:
                        dist[s, v] = dist[s, u] + 1
                        nxt.append(int(v))
            frontier = nxt
    return dist


def goal_distances(prior) -> torch.Tensor:
    """``[S, S]`` shortest-path step counts ``d(s, s')`` of the known dynamics (``-1``: unreachable).

    Examples:
        >>> from brl_envs.domains import varibad_gridworld
        >>> int(goal_distances(varibad_gridworld())[0, 24])  # (0, 0) -> (4, 4)
        8
    """
    succ, _, _ = _check_goal_prior(prior)
    dist = _bfs(succ)
    return torch.from_numpy(np.where(dist >= _FAR, -1, dist))


def _episode_gains(H: int, E: int, gamma: float, r_goal: float, r_step: float):
    """``w[e, k]`` (k = 1..H, 0 past H) and the discount weight of each step ``[E, H]``."""
    disc = gamma ** np.arange(E * H, dtype=np.float64).reshape(E, H)
    w = np.zeros((E, H + 2))
    tail = np.cumsum(disc[:, ::-1], axis=1)[:, ::-1]  # Σ_{j >= k} γ^{eH+j-1}
    w[:, 1:H + 1] = (r_goal - r_step) * tail
    return w, disc


def _found_return(k, H, r_goal, r_step):
    """Undiscounted return of an inner episode in which the goal is reached at step ``k`` and held."""
    return r_goal * (H - k + 1) + r_step * (k - 1)


def goal_oracle_returns(prior, horizon: int = 15, discount: float | None = None) -> torch.Tensor:
    """Return of one inner episode for each candidate goal when the goal is known: a shortest path
    then stay, ``r_goal (H - k + 1) + r_step (k - 1)`` with ``k = max(1, d(s_0, g))`` (``H r_step`` if
    the goal is out of reach), discounted by ``γ^{t}`` per step when ``discount`` is given.
    Ordered as ``prior.goal_cells`` (float64 ``[C]``).

    Examples:
        >>> from brl_envs.domains import varibad_gridworld
        >>> round(float(goal_oracle_returns(varibad_gridworld()).mean()), 4)
        11.0714
    """
    succ, cand, start = _check_goal_prior(prior)
    H = _check_int("horizon", horizon)
    gamma = _check_discount(discount)
    d = _bfs(succ)[start, cand]
    disc = gamma ** np.arange(H, dtype=np.float64)
    out = np.empty(len(cand))
    for i, di in enumerate(d):
        k = max(1, int(di))
        if k > H:
            out[i] = prior.step_reward * disc.sum()
        else:
            out[i] = prior.step_reward * disc[:k - 1].sum() + prior.goal_reward * disc[k - 1:].sum()
    return torch.from_numpy(out)


# --------------------------------------------------------------------------- branch and bound
@dataclass
class GoalSearchResult:
    """Bayes-optimal solution of a goal-search trial.

    ``value``: the optimal expected objective (total trial return, discounted per step by ``γ^t`` when
    ``discount`` was given); ``episode_returns [E]``: the undiscounted expected return of each inner
    episode under that policy; ``plan [E, H]``: the actions taken while the goal is unfound;
    ``states [E, H+1]``: the cells the plan visits; ``first_visit [C, 2]``: the (episode, step) of each
    candidate's first visit (``-1, -1``: never); ``upper_bound``: the bound at the root; ``nodes``:
    search nodes entered.
    """

    value: float
    episode_returns: torch.Tensor
    plan: torch.Tensor
    states: torch.Tensor
    first_visit: torch.Tensor
    upper_bound: float
    nodes: int
    horizon: int
    episodes: int
    discount: float | None

    @property
    def total(self) -> float:
        """Undiscounted expected return of the whole trial."""
        return float(self.episode_returns.sum())


def _first_visits(succ, cand, start, plan):
    E, H = plan.shape
    where = {int(c): i for i, c in enumerate(cand)}
    first = -np.ones((len(cand), 2), dtype=np.int64)
    states = np.zeros((E, H + 1), dtype=np.int64)
    for e in range(E):
        s = start
        states[e, 0] = s
        for t in range(H):
            s = int(succ[s, int(plan[e, t])])
            states[e, t + 1] = s
            i = where.get(s)
            if i is not None and first[i, 0] < 0:
                first[i] = (e, t + 1)
    return first, states


def _split(prior, d_start, first, E, H):
    """Undiscounted per-episode expected returns given each candidate's first visit."""
    rg, rs = prior.goal_reward, prior.step_reward
    out = np.zeros(E)
    for i in range(len(d_start)):
        k_or = max(1, int(d_start[i]))
        oracle = _found_return(k_or, H, rg, rs) if k_or <= H else rs * H
        e0, k0 = first[i]
        for e in range(E):
            if e0 < 0 or e < e0:
                out[e] += rs * H
            elif e == e0:
                out[e] += _found_return(int(k0), H, rg, rs)
            else:
                out[e] += oracle
    return out / len(d_start)


def goal_plan_returns(prior, plan) -> torch.Tensor:
    """Undiscounted expected return of each inner episode when ``plan [E, H]`` (actions) is followed
    until the goal is found and the oracle afterwards (``H`` = the plan's length).

    Examples:
        >>> from brl_envs.domains import varibad_gridworld
        >>> stay = torch.zeros(2, 15, dtype=torch.long)  # never explore: -0.1 per step
        >>> [round(float(x), 6) for x in goal_plan_returns(varibad_gridworld(), stay)]
        [-1.5, -1.5]
    """
    succ, cand, start = _check_goal_prior(prior)
    plan = torch.as_tensor(plan).long()
    if plan.ndim != 2 or plan.numel() == 0:
        raise ValueError(f"plan must be a non-empty [episodes, horizon] tensor of actions, got "
                         f"{tuple(plan.shape)}")
    if bool(((plan < 0) | (plan >= succ.shape[1])).any()):
        raise ValueError(f"plan: actions must lie in [0, {succ.shape[1]})")
    E, H = plan.shape
    first, _ = _first_visits(succ, cand, start, plan.numpy())
    d = _bfs(succ)[start, cand]
    return torch.from_numpy(_split(prior, d, first, E, H))


def goal_search_bayes_optimal(prior, horizon: int = 15, episodes: int = 4,
                              discount: float | None = None) -> GoalSearchResult:
    """Exact Bayes-optimal plan of a goal-search trial (``episodes`` inner episodes of ``horizon``
    steps), maximising the expected total return (undiscounted, or ``Σ_t γ^t r_t`` over the trial
    with ``discount=γ``) by branch and bound over open-loop plans (see the module docstring), in
    float64. Ties between optimal plans: children are expanded by decreasing bound, then by action
    index, and a plan replaces the incumbent only when better by more than 1e-9 -- the first optimal
    plan in that order is returned.

    Paper: Zintgraf et al. (2020), variBAD, for the domain and its Bayes-optimal reference.

    Examples:
        >>> from brl_envs.domains import varibad_gridworld
        >>> res = goal_search_bayes_optimal(varibad_gridworld())
        >>> [round(float(x), 4) for x in res.episode_returns]
        [4.0, 11.0714, 11.0714, 11.0714]
    """
    succ, cand, start = _check_goal_prior(prior)
    H = _check_int("horizon", horizon)
    E = _check_int("episodes", episodes)
    gamma = _check_discount(discount)
    S, A = succ.shape
    n = len(cand)
    shift_t = n
    shift_p = shift_t + max(1, int(H).bit_length())
    shift_e = shift_p + max(1, int(S - 1).bit_length())
    if shift_e + max(1, int(E).bit_length()) > 63:
        raise ValueError(f"goal_search_bayes_optimal: {n} candidate goals x {S} cells x horizon {H} x "
                         f"{E} episodes do not fit the 63-bit search key; use fewer candidates")
    dist = _bfs(succ)
    w, _ = _episode_gains(H, E, gamma, prior.goal_reward, prior.step_reward)
    d0 = np.maximum(dist[start, cand], 1)
    L = np.zeros((E, n))
    for e in range(E - 2, -1, -1):
        reach = d0 <= H
        L[e] = L[e + 1] + np.where(reach, w[e + 1, np.minimum(d0, H)], 0.0)
    bit = -np.ones(S, dtype=np.int64)
    bit[cand] = np.arange(n)
    stay = np.zeros(S, dtype=np.int64)
    for s in range(S):
        self_loops = np.nonzero(succ[s] == s)[0]
        stay[s] = self_loops[0] if len(self_loops) else 0
    cnt = np.zeros(H + 2, dtype=np.int64)
    U0 = (1 << n) - 1
    root, _ = search_bound(0, 0, start, U0, H, n, cand, dist, w, L, cnt)
    best, best_path, nodes = branch_and_bound(E, H, n, start, succ, bit, cand, dist, w, L, stay, 1e-9, shift_t,
                                              shift_p, shift_e, U0)
    disc = gamma ** np.arange(E * H, dtype=np.float64)
    never = prior.step_reward * disc.sum()
    first, states = _first_visits(succ, cand, start, best_path)
    split = _split(prior, dist[start, cand], first, E, H)
    return GoalSearchResult(
        value=float(never + best / n),
        episode_returns=torch.from_numpy(split),
        plan=torch.from_numpy(best_path),
        states=torch.from_numpy(states),
        first_visit=torch.from_numpy(first),
        upper_bound=float(never + root / n),
        nodes=int(nodes),
        horizon=H,
        episodes=E,
        discount=discount,
    )


# --------------------------------------------------------------------------- posterior sampling
def _shortest_paths(succ, dist, start, target, H, bit):
    """Every path the "shortest path to ``target``, ties uniformly at random among the optimal
    actions" agent can take from ``start`` in ``H`` steps: ``(candidate-bit mask, probability)``."""
    out = {}
    A = succ.shape[1]

    def walk(s, t, mask, prob):
        if t == H or s == target:  # at the target it stays: nothing new is visited
            out[mask] = out.get(mask, 0.0) + prob
            return
        opt = [a for a in range(A) if dist[succ[s, a], target] == dist[s, target] - 1]
        nxt = {}
        for a in opt:
            nxt[int(succ[s, a])] = nxt.get(int(succ[s, a]), 0) + 1
        for s2, c in nxt.items():
            b = bit[s2]
            walk(s2, t + 1, mask | (1 << b) if b >= 0 else mask, prob * c / len(opt))

    walk(start, 0, 0, 1.0)
    return list(out.items())


def posterior_sampling_goal_returns(prior, horizon: int = 15, episodes: int = 4, commit: bool = True
                                    ) -> torch.Tensor:
    """Exact undiscounted expected return of each inner episode under posterior sampling: at the
    start of every inner episode draw ``ĝ ~ p(g | h)`` (uniform over the unvisited candidates, or the
    goal once found), walk a shortest path to it -- each step uniformly at random among the actions
    that shorten the distance to ``ĝ`` -- and stay there. ``commit=True`` (pure posterior sampling)
    keeps walking to ``ĝ`` when the goal is passed on the way (one ``r_goal`` step, then ``r_step``);
    ``commit=False`` stays on the goal once it is found. Computed by a forward pass over the
    distribution of unvisited sets (a step on a shortest path from ``s_0`` reaches a cell at its
    distance ``d(s_0, c)``, so a path's effect is its set of cells).

    Paper: Strens (2000); Osband, Russo & Van Roy (2013); the variBAD gridworld reference values of
    Zintgraf et al. (2020).

    Examples:
        >>> from brl_envs.domains import varibad_gridworld
        >>> [round(float(x), 2) for x in posterior_sampling_goal_returns(varibad_gridworld(size=3), 6, 2)]
        [0.41, 1.71]
    """
    succ, cand, start = _check_goal_prior(prior)
    H = _check_int("horizon", horizon)
    E = _check_int("episodes", episodes)
    S = succ.shape[0]
    n = len(cand)
    if n > 62:
        raise ValueError(f"posterior_sampling_goal_returns: at most 62 candidate goals, got {n}")
    dist = _bfs(succ)
    if (dist[start, cand] >= _FAR).any():
        raise ValueError("posterior_sampling_goal_returns: some candidate goals cannot be reached from the start")
    bit = -np.ones(S, dtype=np.int64)
    bit[cand] = np.arange(n)
    rg, rs = prior.goal_reward, prior.step_reward
    d0 = np.maximum(dist[start, cand], 1)
    starts, masks, probs = [0], [], []
    for g in cand:
        for mask, prob in _shortest_paths(succ, dist, start, int(g), H, bit):
            masks.append(mask)
            probs.append(prob)
        starts.append(len(masks))
    found = np.array([_found_return(int(k), H, rg, rs) if k <= H else rs * H for k in d0])
    other = found if not commit else np.full(n, rg + rs * (H - 1))
    out = ps_layers(E, n, np.asarray(starts, dtype=np.int64), np.asarray(masks, dtype=np.int64),
                    np.asarray(probs, dtype=np.float64), found, other, found, rs * H)
    return torch.from_numpy(out)
