"""gymnasium registration: every id passes gymnasium's env checker (render modes included) and
keeps trial semantics; more conventions in ``test_gym_conventions.py``."""
import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import brl_envs
from brl_envs.gym_env import GYM_IDS


@pytest.mark.parametrize("env_id", list(GYM_IDS))
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id)
    assert not env.spec.disable_env_checker
    check_env(env.unwrapped)
    env.close()


def test_module_prefix_make_works_without_import():
    env = gym.make("brl_envs:brl/RiverSwim-v0", max_episode_steps=10)
    obs, _ = env.reset(seed=0)
    assert obs == 0


def test_varibad_gridworld_trial_semantics():
    env = gym.make("brl/VariBADGridworld-v0")
    obs, info = env.reset(seed=3)
    assert list(obs) == [0.0, 0.0] and info["episode"] == 0
    inner, steps = [], 0
    while True:
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        steps += 1
        if info["inner_done"]:
            inner.append(steps)
            assert info["final_obs"].shape == (2,)
            if not (term or trunc):
                assert list(obs) == [0.0, 0.0]  # reset inside the same step
                assert info["episode"] == len(inner)
        if term or trunc:
            break
    assert steps == 60 and trunc and not term
    assert inner == [15, 30, 45, 60]


def test_chain_with_a_time_limit_and_prior_kwargs():
    env = gym.make("brl/Chain-v0", domain_kwargs={"prior": "tied"}, tasks="prior",
                   max_episode_steps=100)
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(100):
        obs, r, term, trunc, _ = env.step(0)
        total += r
    assert trunc and not term and total >= 0


def test_bad_domain_and_action():
    with pytest.raises(ValueError, match="unknown domain 'nope'"):
        brl_envs.BRLTabularEnv("nope")
    env = brl_envs.BRLTabularEnv("chain")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="not in Discrete"):
        env.step(5)
