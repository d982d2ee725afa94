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


def test_the_beliefs_read_the_state_reached_from_final_obs_on_the_gym_ids():
    """Through TorchRL's GymEnv with the info registered, the library's gymnasium ids give the state reached
    at an inner episode's end as ``final_obs`` (gymnasium 1.x's name); the beliefs must read it as s′, not
    the reset state in ``observation``."""
    import torch
    from torchrl.envs import GymEnv, TransformedEnv

    from brl_envs.domains import varibad_gridworld
    from brl_torchrl.beliefs import DirichletBelief, GoalPosterior, VAEBelief
    from brl_torchrl.modules import TrajectoryEncoder

    def base(mode):
        env = GymEnv("brl/VariBADGridworld-v0", observation_mode=mode, categorical_action_encoding=True)
        env.auto_register_info_dict()
        return env

    grid = varibad_gridworld()
    post = GoalPosterior(grid)
    env = TransformedEnv(base("index"), post)
    dirichlet, vae = DirichletBelief(), VAEBelief(TrajectoryEncoder(obs_dim=25, action_dim=5))
    TransformedEnv(base("index"), dirichlet)
    TransformedEnv(base("one_hot"), vae)
    assert post.next_observation_key == dirichlet.next_observation_key == vae.next_observation_key == "final_obs"
    for seed in range(3):
        env.set_seed(seed)
        torch.manual_seed(seed)
        td = env.rollout(60, break_when_any_done=False)
        inner = td["next", "inner_done"].flatten()
        assert (td["next", "final_obs"][inner] != td["next", "observation"][inner]).any()
        # the exact posterior never rules out the trial's true goal, and it rules out every cell reached
        reached = td["next", "final_obs"].flatten()
        posterior = td["next", "goal_posterior"].reshape(60, -1)
        rewards = td["next", "reward"].flatten()
        for t in range(60):
            if rewards[t] < 0.5:  # no goal reward: the cell reached is not the goal
                assert posterior[t, reached[t]] == 0
