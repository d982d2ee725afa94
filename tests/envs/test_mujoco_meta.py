"""MuJoCo meta-tasks: the batched TorchRL env and the gymnasium env against gymnasium's own HalfCheetah-v5
(physics and reward terms), trial semantics, tasks and their support, the reward function, seeding."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

import brl_envs  # noqa: F401  (registers the brl/ ids)
from brl_envs import META_TASKS, HalfCheetahVel, MujocoMetaEnv

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

FAMILIES = tuple(META_TASKS)


@pytest.fixture
def make_env():
    envs = []

    def make(*args, **kwargs):
        env = MujocoMetaEnv(*args, **kwargs)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("expose_task", [False, True])
def test_specs(make_env, family, expose_task):
    check_env_specs(make_env(family, 3, horizon=5, expose_task=expose_task, seed=0))


@pytest.mark.parametrize("env_id", ["brl/HalfCheetahVel-v0", "brl/HalfCheetahDir-v0"])
def test_gymnasium_env_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    assert obs.shape == (20,) and info["task"].shape == (1,)


def _qpos_qvel(obs: torch.Tensor):
    """HalfCheetah: obs = qpos[1:] (8), qvel (9), torso position (qpos[0], 0, 0.7 + qpos[1])."""
    qpos = torch.cat([obs[17:18], obs[:8]]).double().numpy()
    return qpos, obs[8:17].double().numpy()


@pytest.mark.parametrize("family", FAMILIES)
def test_batched_env_follows_gymnasium_halfcheetah_v5(make_env, family):
    """From each state our env reaches, gymnasium's HalfCheetah-v5 takes the same step (restarted from our
    state every step: the dynamics are chaotic, and a float32 observation is not the float64 state), and our
    reward is the family's formula on v5's own forward velocity (``info["x_velocity"]``) and control."""
    env = make_env(family, 2, horizon=60, expose_task=True, seed=3)
    td = env.reset()
    ref = gym.make("HalfCheetah-v5", reset_noise_scale=0.0).unwrapped
    ref.reset(seed=0)
    task = float(td["task"][0])
    gen = torch.Generator().manual_seed(0)
    for t in range(50):
        ref.set_state(*_qpos_qvel(td["observation"][0]))
        action = torch.rand(2, 6, generator=gen) * 2 - 1
        td["action"] = action
        td = env.step(td)
        obs_ref, _, terminated, _, info = ref.step(action[0].double().numpy())
        ours = td["next", "observation"][0]
        assert np.allclose(ours[:17].double().numpy(), obs_ref, atol=1e-4), t
        assert float(ours[17]) == pytest.approx(info["x_position"], abs=1e-4)
        ctrl = 0.05 * float(action[0].square().sum())
        v = info["x_velocity"]
        expected = -abs(v - task) - ctrl if family == "cheetah_vel" else task * v - ctrl
        assert float(td["next", "reward"][0]) == pytest.approx(expected, abs=1e-3)
        assert not terminated
        td = env.step_mdp(td)


@pytest.mark.parametrize("family", FAMILIES)
def test_gym_env_matches_the_batched_env(make_env, family):
    """The gymnasium env (a stepped MjData) and the batched env (mujoco.rollout) take the same step from the
    same state, within the constraint solver's tolerance (restarted from the batched env's state each step)."""
    env = make_env(family, 1, horizon=40, expose_task=True, seed=1)
    td = env.reset()
    genv = gym.make(f"brl/HalfCheetah{'Vel' if family == 'cheetah_vel' else 'Dir'}-v0").unwrapped
    genv.reset(seed=0, options={"task": td["task"][0].tolist()})
    gen = torch.Generator().manual_seed(2)
    for _ in range(30):
        qpos, qvel = _qpos_qvel(td["observation"][0])
        genv.data.qpos[:], genv.data.qvel[:] = qpos, qvel
        genv._obs = genv._observe()
        action = torch.rand(1, 6, generator=gen) * 2 - 1
        td["action"] = action
        td = env.step(td)
        obs, reward, *_ = genv.step(action[0].numpy())
        assert np.allclose(td["next", "observation"][0].numpy(), obs, atol=1e-4)
        assert float(td["next", "reward"][0]) == pytest.approx(reward, abs=1e-3)
        td = env.step_mdp(td)


@pytest.mark.parametrize("family", FAMILIES)
def test_reward_function_equals_step_on_random_transitions(make_env, family):
    env = make_env(family, 16, horizon=15, expose_task=True, seed=0)
    td = env.reset()
    gen = torch.Generator().manual_seed(1)
    for _ in range(30):  # crosses an inner episode end: final_observation is the s' of the reward
        td["action"] = torch.rand(16, 6, generator=gen) * 2 - 1
        td = env.step(td)
        nxt = td["next"]
        r = env.reward_function(td["task"], td["observation"], td["action"], nxt["final_observation"])
        assert torch.equal(r, nxt["reward"])
        td = env.step_mdp(td)


def test_trial_semantics(make_env):
    env = make_env("cheetah_vel", 3, horizon=8, episodes_per_trial=3, expose_task=True, seed=0)
    torch.manual_seed(0)
    td = env.rollout(24, break_when_any_done=False)
    inner = td["next", "inner_done"].squeeze(-1)
    assert (torch.nonzero(inner[0]).squeeze(-1) + 1).tolist() == [8, 16, 24]
    done = td["next", "done"].squeeze(-1)
    assert done[:, -1].all() and not done[:, :-1].any()
    assert td["next", "truncated"][:, -1].all() and not td["next", "terminated"].any()
    assert not torch.equal(td["next", "observation"][:, 7], td["next", "final_observation"][:, 7])
    assert torch.equal(td["next", "observation"][:, 6], td["next", "final_observation"][:, 6])
    assert (td["next", "episode"][:, 7] == 1).all() and (td["task"] == td["task"][:, :1]).all()
    # a fresh start: torso near x = 0 (reset noise 0.1)
    assert td["next", "observation"][:, 7, 17].abs().max() <= 0.1


def test_partial_resets_touch_only_the_masked_sub_envs(make_env):
    env = make_env("cheetah_dir", 4, horizon=50, expose_task=True, seed=0)
    td = env.reset()
    for _ in range(5):
        td = env.step_mdp(env.step(env.rand_action(td)))
    obs, tasks = td["observation"].clone(), env.current_tasks()
    m = torch.tensor([True, False, False, True])
    td.set("_reset", m.unsqueeze(-1))
    out = env.reset(td)
    assert torch.equal(out["observation"][~m], obs[~m]) and torch.equal(env.current_tasks()[~m], tasks[~m])
    assert out["observation"][m, 17].abs().max() <= 0.1 and (out["episode"][m] == 0).all()


def test_task_distributions_and_lists(make_env):
    g = torch.Generator().manual_seed(0)
    v = HalfCheetahVel().sample_tasks(20000, g)
    assert float(v.min()) >= 0 and float(v.max()) <= 3 and float(v.mean()) == pytest.approx(1.5, abs=0.03)
    d = META_TASKS["cheetah_dir"]().sample_tasks(20000, g)
    assert set(d.unique().tolist()) == {-1.0, 1.0} and float(d.mean()) == pytest.approx(0.0, abs=0.03)
    env = make_env("cheetah_vel", 64, task_list=torch.tensor([[0.5], [2.0]]), expose_task=True, seed=0)
    assert set(env.reset()["task"].flatten().tolist()) == {0.5, 2.0}
    env.set_tasks(torch.full((64, 1), 2.5))
    assert (env.current_tasks() == 2.5).all()


def test_seeded_runs_repeat(make_env):
    def run(seed):
        env = make_env("cheetah_vel", 2, horizon=10, expose_task=True, seed=seed)
        torch.manual_seed(0)
        return env.rollout(12, break_when_any_done=False)

    a, b, c = run(5), run(5), run(6)
    assert (a == b).all() and not torch.equal(a["task"], c["task"])


def test_bad_input_is_refused(make_env):
    with pytest.raises(ValueError, match="unknown MuJoCo meta-task 'cheetah_fly'; available: cheetah_vel"):
        MujocoMetaEnv("cheetah_fly")
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        MujocoMetaEnv("cheetah_vel", 0)
    with pytest.raises(ValueError, match="a target velocity must be >= 0"):
        MujocoMetaEnv("cheetah_vel", 1, task_list=torch.tensor([[-1.0]]))
    env = make_env("cheetah_dir", 2, seed=0)
    with pytest.raises(ValueError, match=r"a direction is \+1 or -1"):
        env.set_tasks(torch.tensor([[0.5], [1.0]]))
    with pytest.raises(ValueError, match="a task is a vector of 1 number"):
        env.set_tasks(torch.zeros(2, 3))
    td = env.reset()
    td["action"] = torch.full((2, 6), float("nan"))
    with pytest.raises(ValueError, match="actions must be finite"):
        env.step(td)
    genv = gym.make("brl/HalfCheetahVel-v0").unwrapped
    with pytest.raises(ValueError, match="reset options: unknown"):
        genv.reset(options={"goal": 1.0})
    with pytest.raises(ValueError, match="a target velocity must be >= 0"):
        genv.reset(options={"task": [-0.5]})
