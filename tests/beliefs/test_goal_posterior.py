"""GoalPosterior: specs, exact posteriors against brute-force consistency, trial-start-only resets, errors."""
import doctest

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

import brl_torchrl.beliefs.goal_posterior as goal_posterior
from brl_envs import GoalPrior, TabularBAMDPEnv
from brl_envs.domains import chain, varibad_gridworld
from brl_torchrl.beliefs.goal_posterior import GoalPosterior

MODES = ("index", "one_hot", "coords")


def _env(prior, n=8, mode="index", episodes=4, horizon=15, seed=0, **kwargs):
    base = TabularBAMDPEnv(prior, n, episodes_per_trial=episodes, horizon=horizon, tasks="prior",
                           observation_mode=mode, expose_task=True, seed=seed)
    return TransformedEnv(base, GoalPosterior(prior, **kwargs))


def _cell(prior, value, mode):
    if mode == "index":
        return value.long()
    if mode == "one_hot":
        return value.argmax(-1)
    return (value[..., 0] * 5 + value[..., 1]).round().long()


def _random_steps(env, steps, gen):
    td = env.reset()
    out = []
    for _ in range(steps):
        td["action"] = torch.randint(5, env.batch_size, generator=gen)
        td = env.step(td)
        out.append(td.clone())
        td = env.step_mdp(td)
    return torch.stack(out, -1)


@pytest.mark.parametrize("mode", MODES)
def test_check_env_specs_batched(mode):
    prior = varibad_gridworld()
    env = _env(prior, 8, mode)
    check_env_specs(env)
    td = env.reset()
    post = td["goal_posterior"]
    assert post.shape == (8, 25) and post.dtype == torch.float32
    expected = torch.zeros(25)
    expected[prior.goal_cells] = 1 / 21
    torch.testing.assert_close(post, expected.expand(8, 25))


@pytest.mark.parametrize("mode", MODES)
def test_posterior_equals_brute_force_consistency(mode):
    prior = varibad_gridworld()
    env = _env(prior, 8, mode, episodes=3, horizon=6, seed=3)
    td = _random_steps(env, 18, torch.Generator().manual_seed(1))
    cells = _cell(prior, td["next", "final_observation"], mode)  # [8, T]
    rewards = td["next", "reward"][..., 0]
    post = td["next", "goal_posterior"]
    goals = td["task"][:, 0, 0].long()
    for i in range(8):
        for t in range(18):
            # goal g is consistent with the history iff every reward so far is what g predicts
            consistent = []
            for g in prior.goal_cells.tolist():
                pred = torch.where(cells[i, : t + 1] == g, 1.0, -0.1)
                if torch.allclose(pred, rewards[i, : t + 1]):
                    consistent.append(g)
            expected = torch.zeros(25)
            expected[consistent] = 1.0 / len(consistent)
            torch.testing.assert_close(post[i, t], expected)
            assert int(goals[i]) in consistent
    # an inner-episode end (in-step reset to the start) is not a trial reset
    inner = td["next", "inner_done"][..., 0]
    assert bool(inner.any())
    support = (post > 0).sum(-1)
    assert bool((support[:, 1:] <= support[:, :-1]).all())


def test_found_goal_gives_one_hot_and_stays():
    prior = varibad_gridworld()
    env = _env(prior, 4, horizon=15, episodes=2)
    td = env.reset()
    goals = td["task"][:, 0].long()
    # walk right along x then up along y to each goal, then stay
    for _ in range(30):
        x, y = td["observation"] // 5, td["observation"] % 5
        gx, gy = goals // 5, goals % 5
        a = torch.where(x < gx, 2, torch.where(y < gy, 1, 0))
        td["action"] = a
        td = env.step_mdp(env.step(td))
    post = td["goal_posterior"]
    torch.testing.assert_close(post, torch.nn.functional.one_hot(goals, 25).float())


def test_reset_only_at_trial_start_under_partial_resets():
    prior = varibad_gridworld()
    env = _env(prior, 6, episodes=4, horizon=5, seed=2)
    td = env.reset()
    for t in range(12):  # right, right, up, up, up in each inner episode; crosses two inner-episode ends
        td["action"] = torch.full((6,), (2, 2, 1, 1, 1)[t % 5], dtype=torch.long)
        td = env.step_mdp(env.step(td))
    before = td["goal_posterior"].clone()
    assert bool(((before > 0).sum(-1) < 21).all())
    mask = torch.tensor([True, False, True, False, False, True]).unsqueeze(-1)
    td["_reset"] = mask
    out = env.reset(td)
    post = out["goal_posterior"]
    fresh = torch.zeros(25)
    fresh[prior.goal_cells] = 1 / 21
    m = mask[:, 0]
    torch.testing.assert_close(post[m], fresh.expand(int(m.sum()), 25))
    torch.testing.assert_close(post[~m], before[~m])
    assert out["episode"][m].eq(0).all() and out["episode"][~m].eq(2).all()
    # the reset sub-envs' beliefs then evolve from the prior, the others keep theirs
    out["action"] = torch.zeros(6, dtype=torch.long)  # stay at the start: nothing is learnt
    nxt = env.step(out)["next", "goal_posterior"]
    torch.testing.assert_close(nxt, post)


def test_rollout_keeps_posterior_across_inner_episodes():
    prior = varibad_gridworld(size=3)
    env = _env(prior, 5, episodes=3, horizon=4, seed=0)
    td = env.rollout(12, break_when_any_done=False)
    support = (td["next", "goal_posterior"] > 0).sum(-1)
    assert bool((support[:, 1:] <= support[:, :-1]).all())
    assert bool((support >= 1).all())


def test_errors():
    prior = varibad_gridworld()
    with pytest.raises(TypeError, match="prior must be a GoalPrior"):
        GoalPosterior(chain())
    with pytest.raises(ValueError, match="observation_mode must be one of"):
        GoalPosterior(prior, observation_mode="pixels")
    base = TabularBAMDPEnv(prior, 2, episodes_per_trial=2, horizon=5, tasks="prior", seed=0)
    with pytest.raises(ValueError, match="no 'nope' observation"):
        TransformedEnv(base, GoalPosterior(prior, observation_key="nope"))
    base = TabularBAMDPEnv(prior, 2, episodes_per_trial=2, horizon=5, tasks="prior", seed=0)
    with pytest.raises(ValueError, match="observation_mode='one_hot' but"):
        TransformedEnv(base, GoalPosterior(prior, observation_mode="one_hot"))
    base = TabularBAMDPEnv(prior, 2, episodes_per_trial=2, horizon=5, tasks="prior", seed=0)
    with pytest.raises(ValueError, match="25 states"):
        TransformedEnv(base, GoalPosterior(varibad_gridworld(size=3)))
    # coordinates that the transform's prior cannot map to cells
    no_coords = GoalPrior(prior.successors, prior.goal_cells.tolist())
    base = TabularBAMDPEnv(prior, 2, episodes_per_trial=2, horizon=5, tasks="prior", observation_mode="coords",
                           seed=0)
    with pytest.raises(ValueError, match="cannot read cells"):
        TransformedEnv(base, GoalPosterior(no_coords))
    with pytest.raises(ValueError, match="needs a grid prior"):
        GoalPosterior(no_coords, observation_mode="coords")
    # an env whose prior disagrees with the transform's: a goal outside the candidates
    other = GoalPrior(prior.successors, [0])
    env = TransformedEnv(TabularBAMDPEnv(other, 1, episodes_per_trial=1, horizon=5, tasks="prior", seed=0),
                         GoalPosterior(prior))
    td = env.reset()
    td["action"] = torch.zeros(1, dtype=torch.long)
    with pytest.raises(ValueError, match="impossible under the prior"):
        env.step(td)


def test_docstring_examples():
    result = doctest.testmod(goal_posterior, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
