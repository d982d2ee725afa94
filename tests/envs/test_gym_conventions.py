"""Gymnasium conventions of the ``brl/...`` ids: the env checker stays on and passes (render
modes included), TorchRL's ``GymEnv`` wraps every id with ``auto_register_info_dict``, ``info``
holds numpy values with the same keys at reset as at step, ``max_episode_steps`` is the trial
length, and the grid/chain domains render as text and images."""
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import brl_envs  # noqa: F401  (registers the ids)
from brl_envs.gym_env import GYM_IDS, BRLTabularEnv, trial_length
from brl_envs.render import RENDERABLE_DOMAINS

IDS = list(GYM_IDS)
RENDER_IDS = [i for i in IDS if GYM_IDS[i][0] in RENDERABLE_DOMAINS]
GRID_AND_CHAIN = ("chain", "riverswim", "double_loop", "grid5", "grid10", "dearden_maze",
                  "russell_norvig", "bbrl_grid", "varibad_gridworld")


def test_every_grid_and_chain_domain_renders():
    assert set(GRID_AND_CHAIN) <= set(RENDERABLE_DOMAINS)
    assert {GYM_IDS[i][0] for i in RENDER_IDS} >= set(GRID_AND_CHAIN)


@pytest.mark.parametrize("env_id", IDS)
def test_env_checker_on_and_quiet(env_id):
    spec = gym.spec(env_id)
    assert not spec.disable_env_checker
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(5):
            env.step(env.action_space.sample())
        env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_with_render_modes(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_torchrl_gym_env_auto_register_info_dict(env_id):
    from torchrl.envs import GymEnv, check_env_specs

    env = GymEnv(env_id)
    env = env.auto_register_info_dict()
    check_env_specs(env, seed=0)
    td = env.rollout(4)
    for key in ("inner_done", "final_obs", "episode"):
        assert key in td.keys() and ("next", key) in td.keys(True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_max_episode_steps_is_the_trial_length(env_id):
    _, kwargs = GYM_IDS[env_id]
    expected = (kwargs.get("episodes_per_trial", 1) * kwargs["horizon"]) if "horizon" in kwargs else None
    assert trial_length(env_id) == expected
    assert gym.spec(env_id).max_episode_steps == expected


def test_time_limit_matches_the_env_trial_end():
    env = gym.make("brl/VariBADGridworld-v0")
    assert env.spec.max_episode_steps == 60
    env.reset(seed=1)
    steps = 0
    while True:
        _, _, term, trunc, info = env.step(0)
        steps += 1
        if term or trunc:
            break
    assert steps == 60 and trunc and info["inner_done"]


@pytest.mark.parametrize("env_id", ["brl/Chain-v0", "brl/VariBADGridworld-v0", "brl/Taxi-v0"])
@pytest.mark.parametrize("expose_task", [False, True])
def test_info_numpy_values_and_same_keys_at_reset_and_step(env_id, expose_task):
    env = gym.make(env_id, expose_task=expose_task)
    obs, info0 = env.reset(seed=0)
    assert info0["inner_done"] == np.False_ and info0["episode"] == 0
    np.testing.assert_array_equal(info0["final_obs"], obs)
    for _ in range(20):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        assert set(info) == set(info0)
        for key, value in info.items():
            assert not isinstance(value, torch.Tensor), key
            assert isinstance(value, (np.ndarray, np.generic)), (key, type(value))
            assert np.asarray(value).dtype == np.asarray(info0[key]).dtype, key
            assert np.shape(value) == np.shape(info0[key]), key
        assert "final_observation" not in info
        if term or trunc:
            break
    assert ("task" in info0) == expose_task


def test_final_obs_is_the_state_reached_before_the_in_step_reset():
    env = gym.make("brl/VariBADGridworld-v0")
    env.reset(seed=3)
    for _ in range(15):
        obs, _, _, _, info = env.step(2)  # right: ends the inner episode at the right wall
    assert info["inner_done"] and list(obs) == [0.0, 0.0]
    assert info["final_obs"].dtype == np.float32 and list(info["final_obs"]) == [4.0, 0.0]


@pytest.mark.parametrize("env_id", RENDER_IDS)
def test_ansi_render_marks_the_agent(env_id):
    env = gym.make(env_id, render_mode="ansi")
    assert env.unwrapped.metadata["render_modes"] == ["ansi", "rgb_array"]
    env.reset(seed=0)
    text = env.render()
    assert isinstance(text, str) and text.count("A") == 1
    env.step(env.action_space.sample())
    assert env.render().count("A") == 1


@pytest.mark.parametrize("env_id", RENDER_IDS)
def test_rgb_render_is_a_uint8_image(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 0 and img.shape[1] > 0


def test_ansi_pictures():
    env = gym.make("brl/Grid5-v0", render_mode="ansi")
    env.reset(seed=0)
    rows = env.render().splitlines()
    assert rows[0].split()[-1] == "G" and rows[4].split()[0] == "A"  # goal top-right, start (0, 0)
    env = gym.make("brl/RussellNorvig4x3-v0", render_mode="ansi")
    env.reset(seed=0)
    assert env.render().splitlines()[:3] == [". . . +", ". # . -", "A . . ."]
    env = gym.make("brl/Chain-v0", render_mode="ansi")
    env.reset(seed=0)
    assert env.render().splitlines()[0] == "A . . . G"
    env = gym.make("brl/VariBADGridworld-v0", render_mode="ansi", expose_task=True)
    _, info = env.reset(seed=0)
    goal = int(info["task"][0])  # the goal prior's task parameter is the goal state
    rows = env.render().splitlines()
    x, y = divmod(goal, 5)
    assert rows[4 - y].split()[x] == "G"


def test_dearden_maze_picture_uses_the_coordinates():
    env = gym.make("brl/DeardenMaze-v0", render_mode="ansi")
    env.reset(seed=0)
    rows = env.render().splitlines()
    assert rows[0] == "A # $ . # . G"
    assert rows[3] == "# # . . . # #"


@pytest.mark.parametrize("mode", ["ansi", "rgb_array"])
def test_render_mode_works_in_every_observation_mode(mode):
    pics = []
    for obs_mode in ("index", "one_hot", "coords"):
        env = gym.make("brl/Grid5-v0", observation_mode=obs_mode, render_mode=mode,
                       max_episode_steps=10)
        env.reset(seed=4)
        env.step(1)
        pics.append(env.render())
    for p in pics[1:]:
        np.testing.assert_array_equal(np.asarray(p), np.asarray(pics[0]))


@pytest.mark.parametrize("env_id", IDS)
def test_render_mode_none_everywhere(env_id):
    env = gym.make(env_id, render_mode=None)
    env.reset(seed=0)
    assert env.unwrapped.render_mode is None


def test_bad_render_mode_names_the_allowed_modes():
    with pytest.raises(ValueError, match=r"render_mode='human'.*allowed: None, 'ansi', 'rgb_array'"):
        BRLTabularEnv("chain", render_mode="human")
    with pytest.raises(ValueError, match=r"render_mode='ansi'.*'taxi'.*allowed: None$"):
        gym.make("brl/Taxi-v0", render_mode="ansi")
    with pytest.raises(ValueError, match=r"render_mode='rgb_array'.*allowed: None$"):
        BRLTabularEnv("bernoulli_bandit", render_mode="rgb_array")
    assert BRLTabularEnv("taxi").metadata["render_modes"] == []


def test_render_before_reset_needs_a_reset():
    env = BRLTabularEnv("chain", render_mode="ansi")
    with pytest.raises(gym.error.ResetNeeded):
        env.render()
