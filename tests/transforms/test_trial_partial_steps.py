"""TrialEnv under TorchRL's partial steps (the ``"_step"`` mask of ``ConditionalSkip`` and of rollouts that go on
past some sub-envs' ends): a skipped sub-env's ``next`` entries are copies of its current ones, TrialEnv's own
keys included, and its trial does not move; a wrapped env that would step a skipped sub-env anyway is refused."""
import pytest
import torch
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import ConditionalSkip, EnvBase, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_torchrl.transforms import TrialEnv


class _Counter(EnvBase):
    """``n`` sub-envs; the observation counts the steps since the sub-env's last reset, an episode ends after
    ``length`` steps. ``honour``: whether ``_step`` follows the partial-step mask (skipped sub-envs keep their
    count; their outputs are copies of their current entries)."""

    def __init__(self, n=3, length=2, honour=True):
        super().__init__(batch_size=[n])
        self.length, self.honours_partial_steps = length, honour
        self.observation_spec = Composite(observation=Unbounded((n, 1)), shape=(n,))
        self.action_spec = Bounded(-1.0, 1.0, (n, 1))
        self.reward_spec = Unbounded((n, 1))
        flag = Categorical(2, (n, 1), dtype=torch.bool)
        self.full_done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(n,))
        self.count = torch.zeros(n, 1)

    def _reset(self, tensordict=None, **kwargs):
        mask = None if tensordict is None else tensordict.get("_reset", None)
        self.count = torch.where(mask.reshape(-1, 1), 0.0, self.count) if mask is not None else self.count * 0
        false = torch.zeros(*self.batch_size, 1, dtype=torch.bool)
        flags = {"done": false, "terminated": false.clone(), "truncated": false.clone()}
        return self.full_observation_spec.zero().update({"observation": self.count.clone(), **flags})

    def _step(self, tensordict):
        active = tensordict.get("_step", None) if self.honours_partial_steps else None
        active = torch.ones(self.batch_size, dtype=torch.bool) if active is None else active.reshape(-1)
        self.count = self.count + active.reshape(-1, 1)
        ended = (self.count >= self.length) & active.reshape(-1, 1)
        done = torch.where(active.reshape(-1, 1), ended, tensordict.get("done"))
        return self.full_observation_spec.zero().update(
            {"observation": self.count.clone(), "reward": active.reshape(-1, 1).float(), "done": done,
             "terminated": done.clone(), "truncated": torch.zeros_like(done)})

    def _set_seed(self, seed):
        pass


def _step(env, td, skip=None):
    td["action"] = env.action_spec.zero()
    if skip is not None:
        td["_step"] = ~torch.tensor(skip).reshape(env.batch_size)
    out = env.step(td)
    out.pop("_step", None)
    return out, env.step_mdp(out)


def test_a_skipped_sub_env_keeps_its_trial_and_its_entries():
    env = TrialEnv(_Counter(length=2), episodes_per_trial=3)
    td = env.reset()
    for _ in range(2):  # two steps: every sub-env ends its first episode and is reset in-step
        out, td = _step(env, td)
    assert out["next", "inner_done"].all() and (out["next", "final_observation"] == 2).all()
    assert (td["observation"] == 0).all() and (td["episode"] == 1).all()
    before = td.clone()
    out, td = _step(env, td, skip=[True, False, False])
    nxt = out["next"]
    for key in ("observation", "final_observation", "inner_done", "episode", "done"):
        assert torch.equal(nxt[key][0], before[key][0]), key  # what EnvBase writes for a skipped step
    assert nxt["reward"][0] == 0 and env.base_env.count[0] == 0 and env._episode[0] == 1
    assert (nxt["observation"][1:] == 1).all() and not nxt["inner_done"][1:].any()
    # the skipped sub-env goes on from where it was: its episodes and its trial end one step after the others
    for _ in range(3):
        out, td = _step(env, td)
    assert out["next", "done"].reshape(-1).tolist() == [False, True, True]
    out, td = _step(env, td, skip=[False, True, True])
    assert out["next", "done"].reshape(-1).tolist() == [True, True, True]
    assert out["next", "episode"].tolist() == [2, 2, 2]


def test_a_rollout_past_some_trial_ends_and_conditional_skip_on_an_env_that_honours_the_mask():
    env = TrialEnv(_Counter(length=2), episodes_per_trial=2)
    check_env_specs(env, seed=0)
    env.reset()
    env.base_env.count[0] = 1  # sub-env 0 ends its trial one step before the others
    td = env.rollout(10, break_when_any_done=False, break_when_all_done=True, auto_reset=False,
                     tensordict=env.reset().update({"observation": env.base_env.count.clone()}))
    assert td.shape[-1] == 4 and td["next", "done"][:, -1].all()
    skipped = TransformedEnv(TrialEnv(_Counter(length=2), episodes_per_trial=2),
                             ConditionalSkip(lambda td: torch.tensor([True, False, False])))
    check_env_specs(skipped, seed=0)
    roll = skipped.rollout(3, break_when_any_done=False)
    assert (roll["next", "observation"][0] == 0).all() and (roll["next", "episode"][0] == 0).all()
    assert roll["next", "inner_done"][1:, 1].all()


def test_torchrl_batched_envs_honour_the_mask_under_trial_env():
    env = TrialEnv(SerialEnv(3, lambda: _Counter(n=1, length=2)), episodes_per_trial=3)
    td = env.reset()
    for _ in range(2):  # every sub-env ends its first episode and is reset in-step
        out, td = _step(env, td)
    out, td = _step(env, td, skip=[True, False, False])
    flat = lambda key: out["next", key].reshape(-1).tolist()  # noqa: E731
    assert flat("observation") == [0, 1, 1] and flat("final_observation") == [2, 1, 1]
    assert flat("inner_done") == [True, False, False] and flat("episode") == [1, 1, 1]
    env.close()


@pytest.mark.parametrize("how", ["step", "conditional skip", "rollout"])
def test_an_env_that_ignores_the_mask_is_refused_before_it_steps(how):
    base = _Counter(length=2, honour=False)
    env = TrialEnv(base, episodes_per_trial=2)
    match = "does not honour TorchRL's partial-step mask"
    td = env.reset()
    if how == "step":
        with pytest.raises(RuntimeError, match=match):
            _step(env, td, skip=[True, False, False])
    elif how == "conditional skip":
        skipped = TransformedEnv(env, ConditionalSkip(lambda td: torch.tensor([True, False, False])))
        with pytest.raises(RuntimeError, match=match):
            skipped.rollout(2, break_when_any_done=False)
    else:
        base.count[0] = 1
        with pytest.raises(RuntimeError, match=match):
            env.rollout(10, break_when_any_done=False, break_when_all_done=True, auto_reset=False,
                        tensordict=td.update({"observation": base.count.clone()}))
    # the sub-env that was to be skipped never moved (in the rollout: from its trial's end, one step early)
    assert base.count[0] == (2 if how == "rollout" else 0)
    # every sub-env stepping is fine: no mask reaches the env
    out, _ = _step(env, env.reset())
    assert (out["next", "observation"] == 1).all()
