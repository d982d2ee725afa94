"""TorchRL's partial steps (the ``"_step"`` mask) on the torch-native batched envs: a masked-out sub-env does
not move, its ``next`` entries are copies of its current ones (reward 0), as ``EnvBase`` writes for a skipped
step; the others step as they would without the mask. (The MuJoCo env: tests/envs/test_mujoco_meta.py.)"""
import pytest
import torch
from torchrl.envs import ConditionalSkip, TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_envs import PointRobotEnv, TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld


def _envs(kind):
    if kind == "gridworld":
        make = lambda: TabularBAMDPEnv(varibad_gridworld(), num_envs=3, episodes_per_trial=2, horizon=4,  # noqa: E731
                                       observation_mode="coords", expose_task=True, seed=0)
    else:
        make = lambda: PointRobotEnv(3, horizon=4, episodes_per_trial=2, expose_task=True, seed=0)  # noqa: E731
    return make(), make()


def _internal(env):
    return env._state[0].clone(), env._t[0].clone(), env._episode[0].clone()


@pytest.mark.parametrize("kind", ["gridworld", "point_robot"])
def test_a_masked_out_sub_env_does_not_move(kind):
    a, b = _envs(kind)
    ta, tb = a.reset(), b.reset()
    for i in range(10):
        action = a.action_spec.rand()
        ta["action"], tb["action"] = action, action.clone()
        skip = i in (1, 2, 6)
        if skip:
            before = _internal(a)
            ta["_step"] = torch.tensor([False, True, True])
        out, ref = a.step(ta), b.step(tb)
        out.pop("_step", None)
        nxt = out["next"]
        if skip:
            assert all(torch.equal(x, y) for x, y in zip(_internal(a), before, strict=True))
            for key in ("observation", "final_observation", "inner_done", "episode", "done", "task"):
                assert torch.equal(nxt[key][0], ta[key][0]), key
            assert nxt["reward"][0].abs().sum() == 0
            # b stepped sub-env 0 where a did not: put b's sub-env 0 back where a's is
            b._state[0], b._t[0], b._episode[0] = before
        rows = slice(1, None) if skip else slice(None)
        for key in ("observation", "inner_done", "episode", "done"):
            assert torch.equal(nxt[key][rows], ref["next", key][rows]), (i, key)
        ta, tb = a.step_mdp(out), b.step_mdp(ref)
        tb["observation"][0] = ta["observation"][0]


@pytest.mark.parametrize("kind", ["gridworld", "point_robot"])
def test_conditional_skip_on_the_torch_envs(kind):
    base, _ = _envs(kind)
    env = TransformedEnv(base, ConditionalSkip(lambda td: torch.tensor([False, True, False])))
    check_env_specs(env, seed=0)
    td = env.reset()
    start = base._state[1].clone()
    rollout = env.rollout(5, tensordict=td, auto_reset=False)
    assert torch.equal(base._state[1], start) and base._t[1] == 0
    seen = rollout["next", "observation"][1]
    assert torch.equal(seen, td["observation"][1].expand_as(seen))
    assert (base._t[[0, 2]] + 4 * base._episode[[0, 2]] == 5).all()
