"""Goal-search planning: oracle, exact Bayes-optimal plans and exact posterior sampling, checked against
closed-loop expectimax, brute-force plan enumeration and a direct simulation of posterior sampling."""
import doctest
import functools
import itertools

import numpy as np
import pytest
import torch

import brl_torchrl.planning.goal_search as goal_search
from brl_envs.domains import chain, varibad_gridworld
from brl_torchrl.planning.goal_search import (
    goal_distances,
    goal_oracle_returns,
    goal_plan_returns,
    goal_search_bayes_optimal,
    posterior_sampling_goal_returns,
)

ANCHOR_BAYES = (4.000, 11.071, 11.071, 11.071)
ANCHOR_PS = (-0.79, 1.17, 2.91, 4.43)


def _domain(prior):
    succ = prior.successors[..., 0].numpy()
    return succ, [int(c) for c in prior.goal_cells], int(prior.initial.argmax())


def expectimax(prior, H, E, gamma=1.0):
    """Closed-loop Bayes-optimal value by expectimax over (episode, step, cell, unvisited set): makes no
    use of the open-loop / additivity argument (the goal-known value is its own DP)."""
    succ, cand, start = _domain(prior)
    rg, rs = prior.goal_reward, prior.step_reward
    A = succ.shape[1]

    @functools.lru_cache(maxsize=None)
    def known(e, t, s, g):
        if e == E:
            return 0.0
        if t == H:
            return known(e + 1, 0, start, g)
        d = gamma ** (e * H + t)
        return max(d * (rg if succ[s, a] == g else rs) + known(e, t + 1, int(succ[s, a]), g) for a in range(A))

    @functools.lru_cache(maxsize=None)
    def value(e, t, s, U):
        if e == E:
            return 0.0
        if t == H:
            return value(e + 1, 0, start, U)
        d = gamma ** (e * H + t)
        best = -np.inf
        for a in range(A):
            s2 = int(succ[s, a])
            if s2 in U:
                p = 1.0 / len(U)
                q = p * (d * rg + known(e, t + 1, s2, s2))
                if len(U) > 1:
                    q += (1 - p) * (d * rs + value(e, t + 1, s2, U - {s2}))
            else:
                q = d * rs + value(e, t + 1, s2, U)
            best = max(best, q)
        return best

    return value(0, 0, start, frozenset(cand))


def enumerate_plans(prior, H, E):
    """Per-episode expected returns of every open-loop plan in A^(E·H) (vectorised)."""
    succ, cand, start = _domain(prior)
    rg, rs = prior.goal_reward, prior.step_reward
    A = succ.shape[1]
    plans = np.array(list(itertools.product(range(A), repeat=E * H)), dtype=np.int64)
    M = len(plans)
    first = np.full((M, len(cand)), -1, dtype=np.int64)  # global step of the first visit
    for e in range(E):
        s = np.full(M, start)
        for t in range(H):
            s = succ[s, plans[:, e * H + t]]
            for i, c in enumerate(cand):
                first[:, i] = np.where((first[:, i] < 0) & (s == c), e * H + t + 1, first[:, i])
    d = goal_distances(prior).numpy()[start, cand]
    oracle = rg * (H - np.maximum(d, 1) + 1) + rs * (np.maximum(d, 1) - 1)
    out = np.zeros((M, E))
    for e in range(E):
        ep, k = (first - 1) // H, (first - 1) % H + 1
        found_now = rg * (H - k + 1) + rs * (k - 1)
        per_goal = np.where(first < 0, rs * H, np.where(ep > e, rs * H, np.where(ep == e, found_now, oracle)))
        out[:, e] = per_goal.mean(1)
    return plans.reshape(M, E, H), out


def ps_simulation(prior, H, E, commit):
    """Exact posterior-sampling returns by branching over the true goal, every sampled target and every
    tied action (a direct simulation of PosteriorSamplingGoalPolicy's rules)."""
    succ, cand, start = _domain(prior)
    rg, rs = prior.goal_reward, prior.step_reward
    dist = goal_distances(prior).numpy()
    A = succ.shape[1]
    out = np.zeros(E)

    def walk(g, e, t, s, U, tgt, prob, ret, found):
        if t == H:
            out[e] += prob * ret / len(cand)
            episode(g, e + 1, U, found, prob)
            return
        target = g if (found and not commit) else tgt
        to = [dist[succ[s, a], target] for a in range(A)]
        opt = [a for a in range(A) if to[a] == min(to)]
        for a in opt:
            s2 = int(succ[s, a])
            walk(g, e, t + 1, s2, U - {s2}, tgt, prob / len(opt), ret + (rg if s2 == g else rs), found or s2 == g)

    def episode(g, e, U, found, prob):
        if e == E:
            return
        if found:
            walk(g, e, 0, start, U, g, prob, 0.0, True)
        else:
            for tgt in sorted(U):
                walk(g, e, 0, start, U, tgt, prob / len(U), 0.0, False)

    for g in cand:
        episode(g, 0, frozenset(cand), False, 1.0)
    return out


# --------------------------------------------------------------------------- oracle
def test_oracle_returns_5x5():
    r = goal_oracle_returns(varibad_gridworld())
    assert r.shape == (21,)
    assert r.mean().item() == pytest.approx(232.5 / 21, abs=1e-12)  # 16.1 - 1.1 * mean distance (96 / 21)
    assert round(r.mean().item(), 4) == 11.0714
    assert r.max().item() == pytest.approx(13.9) and r.min().item() == pytest.approx(7.3)  # d = 2 and d = 8


def test_oracle_discounted_and_distances():
    prior = varibad_gridworld(size=3)
    d = goal_distances(prior)
    assert d[0].tolist() == [0, 1, 2, 1, 2, 3, 2, 3, 4]
    g = 0.9
    r = goal_oracle_returns(prior, horizon=5, discount=g)
    k = torch.tensor([2, 3, 2, 3, 4])  # goals (0,2), (1,2), (2,0), (2,1), (2,2)
    disc = g ** torch.arange(5, dtype=torch.float64)
    expected = torch.stack([-0.1 * disc[:kk - 1].sum() + disc[kk - 1:].sum() for kk in k])
    torch.testing.assert_close(r, expected)


# --------------------------------------------------------------------------- Bayes-optimal, 5x5
def test_bayes_optimal_5x5_exact_split_and_anchor():
    prior = varibad_gridworld()
    res = goal_search_bayes_optimal(prior, horizon=15, episodes=4)
    oracle = 232.5 / 21
    expected = torch.tensor([4.0, oracle, oracle, oracle], dtype=torch.float64)
    torch.testing.assert_close(res.episode_returns, expected, rtol=0, atol=1e-12)
    assert res.value == pytest.approx(781.5 / 21, abs=1e-12)  # 37.2142857...
    assert res.total == pytest.approx(res.value, abs=1e-12)
    # the optimum meets the root bound (each episode at its own maximum), so every optimal plan has this split
    assert res.value == pytest.approx(res.upper_bound, abs=1e-9)
    # the anchor is exact to its 3 decimals
    assert [round(float(x), 3) for x in res.episode_returns] == list(ANCHOR_BAYES)
    assert round(res.total, 3) == 37.214
    # the plan: episode 1 finds a new candidate at every step 2..15, episode 2 the last 7 at their distances
    visits = res.first_visit
    assert sorted(visits[visits[:, 0] == 0, 1].tolist()) == list(range(2, 16))
    d = goal_distances(prior)[0, prior.goal_cells]
    late = visits[:, 0] == 1
    assert int(late.sum()) == 7 and bool((visits[late, 1] == d[late]).all())
    torch.testing.assert_close(goal_plan_returns(prior, res.plan), res.episode_returns)


def test_episode_one_maximum_is_4():
    # step 1 from (0, 0) reaches a non-candidate, so at most 14 of the 21 candidates are found in episode 1
    bound = (sum(16.1 - 1.1 * k for k in range(2, 16)) - 7 * 1.5) / 21
    assert bound == pytest.approx(4.0, abs=1e-12)
    res = goal_search_bayes_optimal(varibad_gridworld(), horizon=15, episodes=1)
    assert res.value == pytest.approx(4.0, abs=1e-12)


def test_bayes_optimal_5x5_discounted_same_plan_value():
    res = goal_search_bayes_optimal(varibad_gridworld(), discount=0.95)
    assert res.value == pytest.approx(res.upper_bound, abs=1e-9)
    assert [round(float(x), 4) for x in res.episode_returns] == [4.0, 11.0714, 11.0714, 11.0714]


def test_bayes_optimal_5x5_short_horizon_below_bound():
    # with H = 12 the bound is not attained: the search has to prove optimality
    res = goal_search_bayes_optimal(varibad_gridworld(), horizon=12, episodes=4)
    assert res.value < res.upper_bound - 0.1
    assert res.value == pytest.approx(res.total)
    torch.testing.assert_close(goal_plan_returns(varibad_gridworld(), res.plan), res.episode_returns)


# --------------------------------------------------------------------------- brute force, 3x3
@pytest.mark.parametrize("size,H,E,gamma", [
    (3, 3, 2, None), (3, 5, 3, None), (3, 4, 3, 0.9), (3, 7, 3, 0.8), (3, 2, 4, None),
    # the root bound is not attained here: the search has to prune and prove optimality
    (4, 5, 2, None), (4, 7, 3, None), (4, 6, 3, 0.95), (5, 6, 2, None), (5, 5, 3, 0.9),
])
def test_bayes_optimal_equals_closed_loop_expectimax(size, H, E, gamma):
    prior = varibad_gridworld(size=size)
    res = goal_search_bayes_optimal(prior, horizon=H, episodes=E, discount=gamma)
    assert res.value == pytest.approx(expectimax(prior, H, E, 1.0 if gamma is None else gamma), abs=1e-9)
    assert res.value <= res.upper_bound + 1e-9
    if size > 3:
        assert res.value < res.upper_bound - 1e-3
    if gamma is None:
        assert res.total == pytest.approx(res.value, abs=1e-9)


@pytest.mark.parametrize("H,E", [(3, 2), (4, 2)])
def test_bayes_optimal_equals_plan_enumeration_3x3(H, E):
    prior = varibad_gridworld(size=3)
    plans, returns = enumerate_plans(prior, H, E)
    totals = returns.sum(1)
    res = goal_search_bayes_optimal(prior, horizon=H, episodes=E)
    assert res.value == pytest.approx(totals.max(), abs=1e-9)
    # the returned plan is one of the enumerated optima, with its split
    i = int(np.flatnonzero((plans == res.plan.numpy()).all((1, 2)))[0])
    assert totals[i] == pytest.approx(totals.max(), abs=1e-9)
    np.testing.assert_allclose(returns[i], res.episode_returns.numpy(), atol=1e-12)


@pytest.mark.parametrize("H,E", [(3, 2), (4, 2)])
def test_tied_optimal_plans_share_the_split_3x3(H, E):
    # several plans are optimal (2 and 10 of them here); all have the same per-episode split
    plans, returns = enumerate_plans(varibad_gridworld(size=3), H, E)
    totals = returns.sum(1)
    best = np.abs(totals - totals.max()) < 1e-9
    assert int(best.sum()) > 1
    assert len({tuple(np.round(r, 9)) for r in returns[best]}) == 1


# --------------------------------------------------------------------------- posterior sampling
def test_posterior_sampling_5x5_exact_and_anchor():
    ps = posterior_sampling_goal_returns(varibad_gridworld(), horizon=15, episodes=4)
    expected = [-0.78911, 1.18309, 2.92562, 4.45771]
    np.testing.assert_allclose(ps.numpy(), expected, atol=5e-5)
    # episode 1 matches the anchor; later episodes are 0.01-0.03 above its "about" values
    assert round(float(ps[0]), 2) == ANCHOR_PS[0]
    np.testing.assert_allclose(ps.numpy(), ANCHOR_PS, atol=0.03)
    switch = posterior_sampling_goal_returns(varibad_gridworld(), commit=False)
    assert bool((switch > ps).all())


@pytest.mark.parametrize("H,E,commit", [(4, 2, True), (4, 2, False), (3, 3, True), (5, 2, True)])
def test_posterior_sampling_equals_direct_simulation_3x3(H, E, commit):
    prior = varibad_gridworld(size=3)
    exact = posterior_sampling_goal_returns(prior, horizon=H, episodes=E, commit=commit)
    np.testing.assert_allclose(exact.numpy(), ps_simulation(prior, H, E, commit), atol=1e-12)


# --------------------------------------------------------------------------- errors and docs
def test_errors():
    with pytest.raises(TypeError, match="GoalPrior"):
        goal_search_bayes_optimal(chain())
    with pytest.raises(TypeError, match="GoalPrior"):
        posterior_sampling_goal_returns(chain())
    with pytest.raises(ValueError, match="horizon"):
        goal_search_bayes_optimal(varibad_gridworld(), horizon=0)
    with pytest.raises(ValueError, match="episodes"):
        goal_search_bayes_optimal(varibad_gridworld(), episodes=1.5)
    with pytest.raises(ValueError, match="discount"):
        goal_search_bayes_optimal(varibad_gridworld(), discount=1.5)
    with pytest.raises(ValueError, match="plan"):
        goal_plan_returns(varibad_gridworld(), torch.zeros(15, dtype=torch.long))


def test_duck_typed_prior():
    """Any object with the goal-search attributes works (no isinstance check on a prior class), and a
    missing attribute is named in the error."""
    from types import SimpleNamespace

    prior = varibad_gridworld(size=3)
    names = ("successors", "goal_cells", "goal_reward", "step_reward", "initial")
    duck = SimpleNamespace(**{name: getattr(prior, name) for name in names})
    ref = goal_search_bayes_optimal(prior, horizon=5, episodes=2)
    res = goal_search_bayes_optimal(duck, horizon=5, episodes=2)
    assert res.value == ref.value and torch.equal(res.plan, ref.plan)
    torch.testing.assert_close(posterior_sampling_goal_returns(duck, 5, 2),
                               posterior_sampling_goal_returns(prior, 5, 2), rtol=0, atol=0)
    del duck.goal_reward
    with pytest.raises(TypeError, match="GoalPrior.*lacks goal_reward"):
        goal_oracle_returns(duck)


def test_kernels_live_in_the_numba_module():
    import brl_torchrl.planning._goal_search_numba as kernels

    assert not hasattr(goal_search, "njit") and not hasattr(goal_search, "Dict")
    for name in kernels.__all__:
        assert hasattr(getattr(kernels, name), "py_func"), f"{name} is not a numba kernel"


def test_docstring_examples():
    result = doctest.testmod(goal_search, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
