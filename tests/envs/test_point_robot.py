"""The batched point robots: specs, exact dynamics and rewards of each variant, trial semantics, partial
resets, goal sets and splits, the reward function against step(), seeding, devices, bad input."""
from __future__ import annotations

import math

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import RandomPolicy, check_env_specs

from brl_envs import POINT_ROBOT_VARIANTS, PointRobotEnv, point_robot_reward, semicircle_goals

VARIANTS = tuple(POINT_ROBOT_VARIANTS)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("expose_task", [False, True])
def test_specs(variant, expose_task):
    check_env_specs(PointRobotEnv(5, variant=variant, expose_task=expose_task, seed=0))
    check_env_specs(PointRobotEnv(3, variant=variant, start="uniform", reward="dense", seed=1))


def test_specs_in_parallel_workers():
    env = ParallelEnv(2, lambda: PointRobotEnv(3, variant="borel", seed=0), mp_start_method="fork")
    try:
        check_env_specs(env)
    finally:
        env.close()


def _walk(env, action, steps):
    td = env.reset()
    out = []
    for _ in range(steps):
        td["action"] = action.expand(env.batch_size[0], 2).clone()
        td = env.step(td)
        out.append(td["next"].clone())
        td = env.step_mdp(td)
    return torch.stack(out, 1)


def test_moves_a_tenth_of_the_clipped_action():
    env = PointRobotEnv(2, variant="varibad", seed=0)
    traj = _walk(env, torch.tensor([1.0, 0.0]), 10)
    assert torch.allclose(traj["observation"][:, -1], torch.tensor([1.0, 0.0]), atol=1e-6)
    traj = _walk(env, torch.tensor([5.0, -3.0]), 3)  # clipped to (1, -1)
    assert torch.allclose(traj["observation"][:, -1], torch.tensor([0.3, -0.3]), atol=1e-6)


@pytest.mark.parametrize(("variant", "inside"), [("varibad", "distance"), ("borel", "one"), ("pearl", "distance")])
def test_sparse_and_dense_rewards_of_each_variant(variant, inside):
    """Goal (1.05, 0), walking along x by 0.1: distances 1.05 − 0.1k; inside the radius 0.2 from k = 9."""
    env = PointRobotEnv(1, variant=variant, seed=0, horizon=20)
    td = env.reset()
    env.set_tasks(torch.tensor([[1.05, 0.0]]))
    rewards, dense = [], []
    for _ in range(12):
        td["action"] = torch.tensor([[1.0, 0.0]])
        td = env.step(td)
        rewards.append(float(td["next", "reward"]))
        dense.append(float(td["next", "dense_reward"]))
        td = env.step_mdp(td)
    dist = [abs(1.05 - 0.1 * k) for k in range(1, 13)]
    assert dense == pytest.approx([-d for d in dist], abs=1e-5)
    expected = [0.0 if d > 0.2 else (1.0 - d if inside == "distance" else 1.0) for d in dist]
    assert rewards == pytest.approx(expected, abs=1e-5)
    assert rewards[7] == 0.0 and rewards[8] > 0  # k = 8: 0.25 away; k = 9: 0.15 away


def test_dense_reward_option():
    env = PointRobotEnv(1, variant="borel", reward="dense", seed=0)
    td = env.reset()
    env.set_tasks(torch.tensor([[0.0, 1.0]]))
    td["action"] = torch.zeros(1, 2)
    td = env.step(td)
    assert float(td["next", "reward"]) == pytest.approx(-1.0)
    assert float(td["next", "dense_reward"]) == pytest.approx(-1.0)


@pytest.mark.parametrize("variant", VARIANTS)
def test_trial_semantics(variant):
    env = PointRobotEnv(4, variant=variant, expose_task=True, seed=0)
    H, k = env.horizon, env.episodes_per_trial
    assert (H, k) == {"varibad": (100, 3), "borel": (60, 2), "pearl": (20, 3)}[variant]
    torch.manual_seed(0)
    td = env.rollout(H * k, break_when_any_done=False)
    inner = td["next", "inner_done"].squeeze(-1)
    steps = torch.nonzero(inner[0]).squeeze(-1) + 1
    assert steps.tolist() == [H * (e + 1) for e in range(k)]
    done = td["next", "done"].squeeze(-1)
    assert done[:, -1].all() and not done[:, :-1].any()
    assert not td["next", "terminated"].any() and td["next", "truncated"][:, -1].all()
    # at an inner end the point is back at the start, final_observation holds where it got to
    end = H - 1
    assert torch.equal(td["next", "observation"][:, end], torch.zeros(4, 2))
    assert not torch.equal(td["next", "final_observation"][:, end], torch.zeros(4, 2))
    assert (td["next", "episode"][:, end] == 1).all() and (td["episode"][:, 0] == 0).all()
    # one goal for the whole trial
    assert (td["task"] == td["task"][:, :1]).all()


def test_collector_draws_a_new_goal_per_trial():
    env = PointRobotEnv(8, variant="pearl", expose_task=True, seed=0)
    T = env.horizon * env.episodes_per_trial
    col = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=8 * T, total_frames=8 * 2 * T)
    data = torch.cat(list(col), -1)
    col.shutdown()
    task = data["task"]
    assert (task[:, :T] == task[:, :1]).all() and (task[:, T:] == task[:, T:T + 1]).all()
    assert (task[:, 0] != task[:, T]).any(-1).any()


def test_partial_resets_touch_only_the_masked_sub_envs():
    env = PointRobotEnv(6, variant="varibad", expose_task=True, seed=3)
    td = env.reset()
    for _ in range(7):
        td = env.step_mdp(env.step(env.rand_action(td)))
    before = (env._state.clone(), env._t.clone(), env.current_tasks())
    m = torch.tensor([True, False, True, False, False, True])
    td.set("_reset", m.unsqueeze(-1))
    out = env.reset(td)
    assert torch.equal(env._state[~m], before[0][~m]) and torch.equal(env._t[~m], before[1][~m])
    assert torch.equal(env.current_tasks()[~m], before[2][~m])
    assert (env._state[m] == 0).all() and (env._t[m] == 0).all()
    assert (out["observation"][m] == 0).all()
    assert not torch.equal(env.current_tasks()[m], before[2][m])  # new goals drawn


def test_goals_lie_on_the_semicircle_uniformly_in_angle():
    env = PointRobotEnv(1, variant="varibad", seed=0)
    g = env.sample_goals(20000)
    assert torch.allclose(g.norm(dim=-1), torch.ones(20000), atol=1e-5) and (g[:, 1] >= 0).all()
    angle = torch.atan2(g[:, 1], g[:, 0])
    assert float(angle.mean()) == pytest.approx(math.pi / 2, abs=0.03)
    assert float(angle.var()) == pytest.approx(math.pi ** 2 / 12, abs=0.03)  # U[0, π]


def test_pearl_goal_set_and_splits():
    goals = semicircle_goals(100)
    train = PointRobotEnv(1, variant="pearl", split="train", seed=0).goal_list
    test = PointRobotEnv(1, variant="pearl", split="test", seed=0).goal_list
    assert train.shape == (80, 2) and test.shape == (20, 2)
    assert torch.equal(torch.cat([train, test]).unique(dim=0), goals.unique(dim=0))
    env = PointRobotEnv(1, variant="pearl", split="test", seed=0)
    drawn = env.sample_goals(500)
    assert ((drawn[:, None] - test[None]).abs().sum(-1) < 1e-7).any(-1).all()
    custom = PointRobotEnv(1, variant="borel", goals=semicircle_goals(10), split="all", seed=0)
    assert custom.goal_list.shape == (10, 2)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("reward", ["sparse", "dense"])
def test_reward_function_equals_step_on_random_transitions(variant, reward):
    """What BOReL's relabelling uses: the env's reward function on (task, s, a, s') gives step()'s
    reward, also for another goal than the one the data were collected with."""
    env = PointRobotEnv(64, variant=variant, reward=reward, start="uniform", expose_task=True, seed=0)
    gen = torch.Generator().manual_seed(1)
    td = env.reset()
    for _ in range(30):
        td["action"] = torch.rand(64, 2, generator=gen) * 2.4 - 1.2
        td = env.step(td)
        nxt = td["next"]
        recomputed = env.reward_function(td["task"], td["observation"], td["action"], nxt["final_observation"])
        assert torch.equal(recomputed, nxt["reward"])
        dense = env.reward_function(td["task"], td["observation"], td["action"], nxt["final_observation"],
                                    reward="dense")
        assert torch.equal(dense, nxt["dense_reward"])
        td = env.step_mdp(td)
    # relabelled with other goals: equal to what step() gives on those goals from the same states
    other = env.sample_goals(64)
    env2 = PointRobotEnv(64, variant=variant, reward=reward, expose_task=True, seed=0)
    td2 = env2.reset()
    env2.set_tasks(other)
    a = torch.rand(64, 2, generator=gen) * 2 - 1
    td2["action"] = a
    td2 = env2.step(td2)
    assert torch.equal(env.reward_function(other, torch.zeros(64, 2), a, td2["next", "final_observation"]),
                       td2["next", "reward"])


def test_point_robot_reward_is_batched_over_any_leading_shape():
    g = torch.tensor([1.0, 0.0]).expand(3, 4, 2)
    s = torch.zeros(3, 4, 2)
    assert point_robot_reward(g, s, reward="dense").shape == (3, 4, 1)


def test_seeded_runs_repeat():
    def run(seed):
        env = PointRobotEnv(4, variant="borel", start="uniform", expose_task=True, seed=seed)
        torch.manual_seed(0)
        return env.rollout(50, break_when_any_done=False)

    a, b, c = run(7), run(7), run(8)
    assert (a == b).all()
    assert not torch.equal(a["task"], c["task"])


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"variant": "maze"}, "variant must be one of"),
    ({"reward": "shaped"}, "reward must be one of"),
    ({"start": "corner"}, "start must be one of"),
    ({"split": "val"}, "split must be one of"),
    ({"horizon": 0}, "horizon must be a positive integer"),
    ({"episodes_per_trial": 1.5}, "episodes_per_trial must be a positive integer"),
    ({"goals": torch.zeros(3)}, r"goals must be a \[G, 2\] tensor"),
    ({"goals": torch.full((5, 2), float("nan"))}, "goals must be finite"),
    ({"goals": torch.zeros(3, 2), "split": "test"}, "is empty"),
])
def test_bad_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PointRobotEnv(2, **kwargs)


def test_bad_actions_and_tasks_are_refused():
    env = PointRobotEnv(2, seed=0)
    td = env.reset()
    td["action"] = torch.tensor([[0.0, float("nan")], [0.0, 0.0]])
    with pytest.raises(ValueError, match="actions must be finite"):
        env.step(td)
    with pytest.raises(ValueError, match=r"expected goals of shape \(2, 2\)"):
        env.set_tasks(torch.zeros(3, 2))
    with pytest.raises(ValueError, match="goals must be finite"):
        env.set_tasks(torch.full((2, 2), float("inf")))
    with pytest.raises(ValueError, match=r"env_ids must lie in 0\.\.1 \(the env's sub-envs\), got \[-1\]"):
        env.set_tasks(torch.zeros(1, 2), env_ids=[-1])  # would have put sub-env 1 on the goal


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_runs_on_cuda():
    env = PointRobotEnv(1024, variant="varibad", device="cuda", seed=0)
    check_env_specs(env)
    assert env.rollout(20).device.type == "cuda"


def test_goal_radius_is_a_parameter_and_checked():
    env = PointRobotEnv(2, goal_radius=0.5, seed=0)
    g = torch.tensor([[1.0, 0.0]])
    assert float(env.reward_function(g, None, None, torch.tensor([[0.6, 0.0]]))) == pytest.approx(0.6)
    assert float(PointRobotEnv(1).reward_function(g, None, None, torch.tensor([[0.6, 0.0]]))) == 0.0
    for bad in (0.0, -0.2, float("inf"), True):
        with pytest.raises(ValueError, match="goal_radius"):
            PointRobotEnv(1, goal_radius=bad)
