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
from brl_envs import META_TASKS, AntGoal, AntSemicircle, HalfCheetahVel, MujocoMetaEnv
from brl_envs.mujoco_meta import MUJOCO_GYM_IDS

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

FAMILIES = tuple(META_TASKS)
CHEETAHS = ("cheetah_vel", "cheetah_dir")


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


@pytest.mark.parametrize("env_id", list(MUJOCO_GYM_IDS))
def test_gymnasium_env_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped)
    obs, info = env.reset(seed=0)
    family = META_TASKS[MUJOCO_GYM_IDS[env_id]]
    assert obs.shape == (family.obs_dim,) and info["task"].shape == (family.task_dim,)


def _qpos_qvel(obs: torch.Tensor):
    """HalfCheetah: obs = qpos[1:] (8), qvel (9), torso position (qpos[0], 0, 0.7 + qpos[1])."""
    qpos = torch.cat([obs[17:18], obs[:8]]).double().numpy()
    return qpos, obs[8:17].double().numpy()


@pytest.mark.parametrize("family", CHEETAHS)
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


@pytest.mark.parametrize("family", CHEETAHS)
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
        genv._obs, genv._reward_info = genv._observe()
        action = torch.rand(1, 6, generator=gen) * 2 - 1
        td["action"] = action
        td = env.step(td)
        obs, reward, *_ = genv.step(action[0].numpy())
        assert np.allclose(td["next", "observation"][0].numpy(), obs, atol=1e-4)
        assert float(td["next", "reward"][0]) == pytest.approx(reward, abs=1e-3)
        td = env.step_mdp(td)


def _ant_qpos_qvel(family, obs, info):
    """The Ant's physics state from an observation (and, for AntDir, the reward info's xy)."""
    if family in ("ant_semicircle", "ant_semicircle_sparse", "ant_goal"):
        return obs[:15].double().numpy(), obs[15:29].double().numpy()
    return torch.cat([info[:2], obs[:13]]).double().numpy(), obs[13:27].double().numpy()


@pytest.mark.parametrize("family", ["ant_dir", "ant_dir_reference", "ant_goal", "ant_semicircle",
                                    "ant_semicircle_sparse"])
def test_ant_families_follow_gymnasium_ant_v5(make_env, family):
    """From each state our env reaches, gymnasium's Ant-v5 takes the same step; our reward is the family's
    formula on v5's positions and control (the contact cost is ours: v5 reads MuJoCo's contact forces
    before the last substep, we at the state reached), and AntDir ends where v5 is unhealthy."""
    env = make_env(family, 1, horizon=100, expose_task=True, seed=4)
    td = env.reset()
    ref = gym.make("Ant-v5", include_cfrc_ext_in_observation=False, reset_noise_scale=0.0).unwrapped
    ref.reset(seed=0)
    task = td["task"][0].double()
    gen = torch.Generator().manual_seed(0)
    for t in range(40):
        info = td.get("reward_info", torch.zeros(1, 3))[0]
        ref.set_state(*_ant_qpos_qvel(family, td["observation"][0], info))
        xy_before = ref.data.qpos[:2].copy()
        action = torch.rand(1, 8, generator=gen) * 2 - 1
        td["action"] = action
        td = env.step(td)
        obs_ref, _, terminated, _, v5 = ref.step(action[0].double().numpy())
        # v5's own x/y_velocity read MuJoCo's xpos, left at the last substep's start by mj_step: the
        # references' velocity is that of the torso's positions (qpos) before and after the step
        vx, vy = (ref.data.qpos[:2] - xy_before) / ref.dt
        nxt = td["next"]
        ours = nxt["final_observation"][0]
        qpos, qvel = ref.data.qpos, ref.data.qvel
        if family in ("ant_dir", "ant_dir_reference"):
            assert np.allclose(ours.double().numpy(), obs_ref, atol=1e-4), t
            assert np.allclose(nxt["final_reward_info"][0, :2].double().numpy(), qpos[:2], atol=1e-4)
            g = float(task[0])
            d = (g, 0.0) if family == "ant_dir" else (np.cos(g), np.sin(g))
            contact = float(nxt["final_reward_info"][0, 2])
            expected = d[0] * vx + d[1] * vy - 0.5 * float(action.square().sum()) \
                - contact + 1.0
            assert bool(nxt["terminated"][0]) == bool(terminated)
        else:
            assert np.allclose(ours[:29].double().numpy(), np.concatenate([qpos, qvel]), atol=1e-4), t
            xy = ref.data.qpos[:2]
            ctrl = 0.1 * float(action.square().sum())
            if family == "ant_goal":
                contact = 0.5e-3 * float(ours[29:].square().sum())
                expected = -np.abs(xy - task.numpy()).sum() - ctrl - contact
            elif family == "ant_semicircle":
                expected = -np.abs(xy - task.numpy()).sum() - ctrl
            else:
                expected = float(np.linalg.norm(xy - task.numpy()) <= 0.2) - ctrl
        assert float(nxt["reward"][0]) == pytest.approx(expected, abs=1e-3), t
        if bool(nxt["done"][0]):
            break
        td = env.step_mdp(td)


def test_contact_cost_of_ant_goal_is_that_of_the_contact_forces_at_the_state_reached():
    """The observation's clipped contact forces equal MuJoCo's cfrc_ext at s' with the action applied."""
    import mujoco

    env = MujocoMetaEnv("ant_goal", 1, horizon=50, seed=0)
    try:
        td = env.reset()
        model = AntGoal().model()
        data = mujoco.MjData(model)
        seen = 0.0
        for _ in range(30):  # contacts come and go as the ant moves
            td = env.step_mdp(env.step(env.rand_action(td)))
            obs = td["observation"][0].double().numpy()
            data.qpos[:], data.qvel[:], data.ctrl[:] = obs[:15], obs[15:29], td["action"][0].numpy()
            mujoco.mj_forward(model, data)
            mujoco.mj_rnePostConstraint(model, data)
            assert np.allclose(obs[29:], np.clip(data.cfrc_ext, -1, 1).reshape(-1), atol=1e-3)
            seen += np.abs(obs[29:]).sum()
        assert seen > 0
    finally:
        env.close()


@pytest.mark.parametrize("family", FAMILIES)
def test_reward_function_equals_step_on_random_transitions(make_env, family):
    env = make_env(family, 16, horizon=15, expose_task=True, seed=0)
    td = env.reset()
    nu = env.action_spec.shape[-1]
    gen = torch.Generator().manual_seed(1)
    for _ in range(30):  # crosses an inner episode end: final_observation is the s' of the reward
        td["action"] = torch.rand(16, nu, generator=gen) * 2 - 1
        td = env.step(td)
        nxt = td["next"]
        info = (td["reward_info"], nxt["final_reward_info"]) if "reward_info" in td.keys() else (None, None)
        r = env.reward_function(td["task"], td["observation"], td["action"], nxt["final_observation"], *info)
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
    goal = AntGoal().sample_tasks(20000, g)
    r2 = goal.square().sum(-1)
    assert float(r2.max()) <= 9.0 and float(r2.mean()) == pytest.approx(4.5, abs=0.1)  # uniform on the disc
    semi = AntSemicircle().sample_tasks(20000, g)
    assert torch.allclose(semi.norm(dim=-1), torch.ones(20000), atol=1e-5) and (semi[:, 1] >= 0).all()
    assert float(torch.atan2(semi[:, 1], semi[:, 0]).mean()) == pytest.approx(np.pi / 2, abs=0.03)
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


def test_a_seeded_gym_reset_repeats_with_or_without_a_kept_task():
    # reset(seed=s) is the same start whether the env already held a task or drew one
    env = gym.make("brl/HalfCheetahVel-v0")
    first, info1 = env.reset(seed=3)
    env.step(env.action_space.sample())
    again, info2 = env.reset(seed=3)
    fresh, info3 = gym.make("brl/HalfCheetahVel-v0").reset(seed=3)
    assert np.array_equal(first, again) and np.array_equal(first, fresh)
    assert info1["task"] == info2["task"] == info3["task"]
    kept, _ = env.reset(seed=3, options={"task": [0.5]})
    assert np.array_equal(first, kept)  # the start noise does not depend on where the task came from


def test_current_tasks_is_a_copy(make_env):
    env = make_env("cheetah_vel", 2, horizon=4, expose_task=True, seed=0)
    env.reset()
    tasks = env.current_tasks()
    before = tasks.clone()
    tasks.fill_(99.0)
    assert torch.equal(env.current_tasks(), before)


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("n", [1, 3])
def test_a_step_output_is_not_overwritten_by_later_steps(make_env, family, n):
    # the rollout's output buffer is reused across steps: nothing a step returned may alias it
    env = make_env(family, n, horizon=3, expose_task=True, seed=0)
    td = env.reset()
    torch.manual_seed(0)
    kept = []
    for _ in range(7):  # through an inner episode's restart and a trial's end
        td["action"] = env.action_spec.rand()
        out = env.step(td)
        kept.append((out, out.clone()))
        td = env.step_mdp(out)
    for out, copy in kept:
        assert (out == copy).all()
    assert not torch.equal(kept[0][0]["next", "observation"], kept[1][0]["next", "observation"])


def test_editing_a_step_output_in_place_does_not_change_the_env(make_env):
    # the env keeps its bookkeeping in arrays it updates in place: what it returns are copies
    def run(edit):
        env = make_env("cheetah_vel", 3, horizon=3, seed=0)
        td = env.reset()
        gen = torch.Generator().manual_seed(1)
        rewards = []
        for _ in range(8):  # through inner restarts and the trial's end
            td["action"] = torch.rand(3, 6, generator=gen) * 2 - 1
            out = env.step(td)
            rewards.append(out["next", "reward"].clone())
            if edit:
                for key in ("observation", "final_observation", "episode", "inner_done", "done"):
                    out["next", key].zero_()
            td = env.step_mdp(out)
        return torch.stack(rewards)

    assert torch.equal(run(False), run(True))


@pytest.mark.parametrize("family", FAMILIES)
def test_gather_readout_equals_the_familys_torch_maths(make_env, family):
    # the per-step observation is a numpy gather where the family's maths is one (the cheetahs), checked
    # against the torch definition on states the physics reached and on random states
    env = make_env(family, 4, horizon=5, seed=0)
    readout = env._readout
    if env.task.needs_contacts:
        assert readout is None  # contact forces need MuJoCo: the torch path
        return
    if family in CHEETAHS:
        assert readout is not None
    if readout is None:
        return
    td = env.reset()
    states = []
    for _ in range(6):
        td["action"] = env.action_spec.rand()
        td = env.step_mdp(env.step(td))
        states.append(env._state.copy())
    states = np.concatenate([*states, np.random.default_rng(1).normal(0, 5, (16, env._physics.size))])
    obs, info = env._physics.describe(env.task, states, None, env._datas[0])
    fast_obs, fast_info = readout(states)
    assert fast_obs.dtype == np.float32 and np.array_equal(fast_obs, obs.numpy())
    assert np.array_equal(fast_info, info.numpy())


def test_a_clipped_observation_is_not_taken_for_a_gather(make_env):
    # a clip far outside the probes' unit values must still be seen, or large velocities would pass unclipped
    class ClippedCheetah(HalfCheetahVel):
        def observe(self, qpos, qvel, cfrc_ext=None):
            return super().observe(qpos, qvel.clamp(-50.0, 50.0))

    env = make_env(ClippedCheetah(), 2, seed=0)
    assert env._readout is None
    td = env.reset()
    td["action"] = env.action_spec.rand()
    out = env.step(td)
    obs, _ = env._physics.describe(env.task, env._state, None, env._datas[0])
    assert torch.equal(out["next", "observation"], obs)


def test_the_step_uses_the_numpy_reward_only_where_it_is_the_torch_reward_exactly(make_env):
    # cheetah-vel / -dir and the dense Ant semicircle step their reward in numpy (checked equal to the torch
    # reward, which reward_function returns, in test_reward_function_equals_step_on_random_transitions); the
    # families with an info or a norm-threshold reward keep torch's
    uses = {family: make_env(family, 2, seed=0)._np_reward is not None for family in FAMILIES}
    assert {f for f, yes in uses.items() if yes} == {"cheetah_vel", "cheetah_dir", "ant_semicircle"}

    class SummedCheetah(HalfCheetahVel):
        # the 6 float32 terms added right to left, not in the torch maths' order: refused
        def reward_numpy(self, task, obs, action, next_obs):
            ctrl = self.ctrl_cost * np.square(action)[:, ::-1].sum(-1, keepdims=True)
            return -np.abs(self._velocity_np(obs, next_obs) - task) - ctrl

    env = make_env(SummedCheetah(), 16, expose_task=True, seed=0)
    assert env._np_reward is None
    td = env.reset()
    td["action"] = env.action_spec.rand()
    td = env.step(td)
    r = env.reward_function(td["task"], td["observation"], td["action"], td["next", "final_observation"])
    assert torch.equal(r, td["next", "reward"])


@pytest.mark.parametrize("family", ["cheetah_vel", "ant_dir"])
def test_the_step_output_needs_none_of_envbases_post_processing(make_env, family):
    # the env skips EnvBase._step_proc_data (reward reshape, missing done keys): on its outputs, across inner
    # episode ends and a trial end, the parent's post-processing changes nothing
    from torchrl.envs import EnvBase

    env = make_env(family, 3, horizon=4, episodes_per_trial=2, seed=0)
    td = env.reset()
    for _ in range(9):
        td["action"] = env.action_spec.rand()
        out = env._step(td)
        again = EnvBase._step_proc_data(env, out.clone())
        assert set(again.keys(True, True)) == set(out.keys(True, True))
        assert (again == out).all()
        assert out["reward"].shape == env.full_reward_spec["reward"].shape
        assert all(out[key].shape == env.full_done_spec[key].shape for key in env.done_keys)
        td = env.step_mdp(env.step(td))
    env.run_type_checks = True  # asked for, the parent's checks run
    td["action"] = env.action_spec.rand()
    env.step(td)


def test_partial_steps_leave_the_skipped_sub_envs_as_they_are(make_env):
    # TorchRL's "_step" mask (ConditionalSkip, rollouts that go on after some sub-envs are done): a skipped
    # sub-env does not move, its "next" entries are copies of its current ones (reward 0), as EnvBase writes
    # for a skipped step, and the stepped sub-envs step exactly as they would without the mask
    kwargs = dict(horizon=4, episodes_per_trial=2, expose_task=True, seed=0)
    a, b = make_env("cheetah_vel", 3, **kwargs), make_env("cheetah_vel", 3, **kwargs)
    ta, tb = a.reset(), b.reset()
    gen = torch.Generator().manual_seed(0)
    for i in range(10):
        action = torch.rand(3, 6, generator=gen) * 2 - 1
        ta["action"], tb["action"] = action, action.clone()
        skip = i in (2, 3, 7)  # sub-env 0 skipped three times, never where b restarts it (same fresh starts)
        if skip:
            state, t, episode = a._state[0].copy(), a._t[0].copy(), a._episode[0].copy()
            ta["_step"] = torch.tensor([False, True, True])
            tb["action"][0] = 0.0
        out = a.step(ta)
        ref = b.step(tb)
        out.pop("_step", None)  # the mask is the caller's, for one step (TorchRL's rollout drops it too)
        nxt = out["next"]
        if skip:
            assert np.array_equal(a._state[0], state) and a._t[0] == t and a._episode[0] == episode
            for key in ("observation", "final_observation", "inner_done", "episode", "done", "terminated",
                        "truncated", "task"):
                assert torch.equal(nxt[key][0], ta[key][0]), key
            assert nxt["reward"][0].item() == 0.0
            # b's sub-env 0 took a step a did not: the two envs now differ there, so b repeats it from a's state
            b._state[0], b._t[0], b._episode[0], b._obs[0] = a._state[0], a._t[0], a._episode[0], a._obs[0]
        rows = slice(1, None) if skip else slice(None)
        for key in nxt.keys(True, True):
            assert torch.equal(nxt[key][rows], ref["next", key][rows]), (i, key)
        ta, tb = a.step_mdp(out), b.step_mdp(ref)
        tb["observation"][0] = ta["observation"][0]


def test_conditional_skip_on_the_env(make_env):
    # TorchRL's ConditionalSkip transform, skipping sub-env 1 at every step: it never moves
    from torchrl.envs import ConditionalSkip, TransformedEnv

    base = make_env("cheetah_vel", 2, seed=0)
    env = TransformedEnv(base, ConditionalSkip(lambda td: torch.tensor([False, True])))
    td = env.reset()
    start = base._state[1].copy()
    rollout = env.rollout(5, tensordict=td, auto_reset=False)
    assert np.array_equal(base._state[1], start) and base._t.tolist() == [5, 0]
    assert torch.equal(rollout["next", "observation"][1], td["observation"][1].expand(5, -1))
    assert not torch.equal(rollout["next", "observation"][0, 0], rollout["next", "observation"][0, -1])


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
    with pytest.raises(ValueError, match="env_ids must be distinct"):
        env.set_tasks(torch.tensor([[1.0], [-1.0]]), env_ids=[1, 1])
    td = env.reset()
    td["action"] = torch.full((2, 6), float("nan"))
    with pytest.raises(ValueError, match="actions must be finite"):
        env.step(td)
    with pytest.raises(ValueError, match="a goal lies within radius 3"):
        MujocoMetaEnv("ant_goal", 1, task_list=torch.tensor([[3.0, 1.0]]))
    genv = gym.make("brl/HalfCheetahVel-v0").unwrapped
    with pytest.raises(ValueError, match="reset options: unknown"):
        genv.reset(options={"goal": 1.0})
    with pytest.raises(ValueError, match="a target velocity must be >= 0"):
        genv.reset(options={"task": [-0.5]})
    for horizon in (0, -5, 2.5):
        with pytest.raises(ValueError, match="horizon must be a positive integer"):
            gym.make("brl/HalfCheetahVel-v0", horizon=horizon)


@pytest.mark.parametrize(("family", "v5_id"),
                         [("walker_rand_params", "Walker2d-v5"), ("hopper_rand_params", "Hopper-v5")])
def test_random_physics_families_follow_gymnasium_v5_with_the_same_physics(make_env, family, v5_id):
    """Each sub-env steps its own physics (base × 1.5^u, damping × 1.3^u); gymnasium's v5 env given the same
    parameters, frame skip 8 and our state takes the same step, and the reward is the family's formula on
    its positions."""
    env = make_env(family, 2, horizon=100, expose_task=True, seed=0)
    td = env.reset()
    base, m0 = env._base_model, env._models[0]
    u = td["task"][0].double().numpy()
    nb = base.body_mass.size
    assert np.allclose(m0.body_mass, base.body_mass * 1.5 ** u[:nb])
    damping = u[nb + base.body_inertia.size:nb + base.body_inertia.size + base.dof_damping.size]
    assert np.allclose(m0.dof_damping, base.dof_damping * 1.3 ** damping)
    assert not np.allclose(env._models[1].body_mass, m0.body_mass)  # each sub-env its own physics
    ref = gym.make(v5_id, frame_skip=8, reset_noise_scale=0.0).unwrapped
    ref.reset(seed=0)
    for name, _ in env.task.fields:
        getattr(ref.model, name)[:] = getattr(m0, name)
    gen = torch.Generator().manual_seed(0)
    for t in range(25):
        obs, info = td["observation"][0].double(), td["reward_info"][0].double()
        if bool((obs[-ref.model.nv:].abs() >= 10).any()):
            break  # a clipped velocity: the state is not recoverable from the observation
        ref.set_state(torch.cat([info[:1], obs[:ref.model.nq - 1]]).numpy(), obs[ref.model.nq - 1:].numpy())
        x_before = float(ref.data.qpos[0])
        action = torch.rand(2, ref.model.nu, generator=gen) * 2 - 1
        td["action"] = action
        td = env.step(td)
        _, _, terminated, _, _ = ref.step(action[0].double().numpy())
        nxt = td["next"]
        assert np.allclose(nxt["final_observation"][0, :ref.model.nq - 1].double().numpy(), ref.data.qpos[1:],
                           atol=1e-4), t
        expected = (ref.data.qpos[0] - x_before) / 0.016 + 1.0 - 1e-3 * float(action[0].square().sum())
        assert float(nxt["reward"][0]) == pytest.approx(expected, abs=2e-3), t
        assert bool(nxt["terminated"][0]) == bool(terminated) or bool(nxt["inner_done"][0]) == bool(terminated)
        if bool(nxt["inner_done"][0]):
            break
        td = env.step_mdp(td)


@pytest.mark.parametrize(("family", "velocity_noise"), [("hopper_rand_params", "uniform"),
                                                     ("walker_rand_params", "uniform"), ("cheetah_vel", "normal")])
def test_start_velocities_are_drawn_as_in_gymnasium_v5(make_env, family, velocity_noise):
    # Hopper / Walker2d (v5 and the references): qvel + U(-c, c); HalfCheetah and Ant: qvel + c·N(0, 1)
    env = make_env(family, 512, seed=0)
    c, nv = env.task.reset_noise, env._base_model.nv
    qvel = env.reset()["observation"][:, -nv:].double() if family != "cheetah_vel" else \
        env.reset()["observation"][:, 8:17].double()
    init = torch.as_tensor(env._physics.init_qvel)
    noise = (qvel - init) / c
    if velocity_noise == "uniform":
        assert float(noise.abs().max()) <= 1.0 + 1e-4
        assert float(noise.std()) == pytest.approx(3 ** -0.5, rel=0.05)
    else:
        assert float(noise.abs().max()) > 2.0 and float(noise.std()) == pytest.approx(1.0, rel=0.05)


def test_random_physics_tasks_are_redrawn_per_trial_and_checked(make_env):
    env = make_env("hopper_rand_params", 2, horizon=3, episodes_per_trial=1, expose_task=True, seed=0)
    td = env.rollout(6, break_when_any_done=False)
    assert not torch.equal(td["task"][:, 0], td["task"][:, 3])
    masses = env._models[0].body_mass.copy()
    env.set_tasks(torch.zeros(2, env.task.task_dim))
    assert np.allclose(env._models[0].body_mass, env._base_model.body_mass) and not np.allclose(masses,
                                                                                                env._base_model.body_mass)
    with pytest.raises(ValueError, match=r"log-scale exponents u in \[-3, 3\]"):
        env.set_tasks(torch.full((2, env.task.task_dim), 3.5))


def test_task_distribution_parameters_are_checked_where_they_enter(tmp_path):
    from brl_envs.mujoco_meta import make_meta_task

    task = make_meta_task("cheetah_vel", low=0.5, high=1.0)
    v = task.sample_tasks(1000, torch.Generator().manual_seed(0))
    assert 0.5 <= float(v.min()) and float(v.max()) <= 1.0
    for kwargs, match in (({"low": 2.0, "high": 1.0}, "low < high"), ({"low": -1.0}, "low < high"),
                          ({"speed": 1.0}, "unknown task parameter 'speed'"), ({"high": float("nan")}, "finite")):
        with pytest.raises(ValueError, match=match):
            make_meta_task("cheetah_vel", **kwargs)
    with pytest.raises(ValueError, match="radius must be > 0"):
        make_meta_task("ant_goal", radius=-3.0)
    with pytest.raises(ValueError, match="goal_radius must be > 0"):
        make_meta_task("ant_semicircle_sparse", goal_radius=0.0)
    with pytest.raises(ValueError, match="log_scale"):
        make_meta_task("hopper_rand_params", log_scale=0.0)
    with pytest.raises(FileNotFoundError, match="no such MuJoCo model file"):
        make_meta_task("cheetah_vel", xml_file=tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ValueError, match="does not load"):
        MujocoMetaEnv(make_meta_task("cheetah_vel", xml_file=bad), num_envs=1)
