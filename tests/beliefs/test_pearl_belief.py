"""PEARLPosterior: specs on the point robot, the gridworld and a MuJoCo meta-task (batched, partial
resets), when z is redrawn, and the posterior it is drawn from."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_envs import MujocoMetaEnv, PointRobotEnv, TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import PEARLPosterior
from brl_torchrl.modules import ContextEncoder


def _point_env(n=3, episodes=3, **kw):
    enc = ContextEncoder(obs_dim=2, action_dim=2, layers=[16])
    base = PointRobotEnv(num_envs=n, variant="pearl", episodes_per_trial=episodes, horizon=5, seed=0)
    return TransformedEnv(base, PEARLPosterior(enc, **kw)), enc


def test_specs_point_robot_gridworld_and_mujoco():
    env, _ = _point_env()
    check_env_specs(env, seed=0)
    enc = ContextEncoder(obs_dim=2, action_dim=5, discrete_actions=True, next_observation=True, layers=[8])
    grid = TransformedEnv(TabularBAMDPEnv(varibad_gridworld(), num_envs=4, episodes_per_trial=2, horizon=5,
                                          observation_mode="coords", seed=0), PEARLPosterior(enc))
    check_env_specs(grid, seed=0)
    ended = grid.rollout(10)["next", "pearl_episodes"]  # inner episodes ended so far in the trial
    assert ended[:, 3].tolist() == [0] * 4 and ended[:, 4].tolist() == [1] * 4 and ended[:, 9].tolist() == [2] * 4
    cheetah = MujocoMetaEnv("cheetah_vel", num_envs=2, horizon=3, seed=0)
    enc = ContextEncoder(obs_dim=cheetah.task.obs_dim, action_dim=6, layers=[8])
    env = TransformedEnv(cheetah, PEARLPosterior(enc))
    check_env_specs(env, seed=0)
    env.close()


def test_z_is_redrawn_only_after_the_prior_episodes():
    torch.manual_seed(0)
    env, _ = _point_env(episodes=3, prior_episodes=2)
    td = env.rollout(15)
    z = td["latent"]
    assert bool((z[:, 0] == z[:, 4]).all()) and bool((z[:, 5] == z[:, 9]).all())  # fixed within an episode
    assert bool((z[:, 4] != z[:, 5]).all())      # episodes 1 and 2: two prior samples
    assert bool((z[:, 9] != z[:, 10]).all())     # episode 3: a posterior sample
    assert bool((z[:, 10] == z[:, 14]).all())
    torch.manual_seed(0)
    env, enc = _point_env(episodes=3, prior_episodes=2, sample=False)
    td = env.rollout(15)
    assert bool((td["latent"][:, :10] == 0).all())  # the prior's mean in episodes 1 and 2
    x = enc.features(td["observation"], td["action"], td["next", "reward"])
    torch.testing.assert_close(td["latent"][:, 10], enc(x[:, :10])[0])  # episode 3: the posterior of both
    torch.manual_seed(0)
    env, _ = _point_env(episodes=3, prior_episodes=1)
    z = env.rollout(15)["latent"]
    assert bool((z[:, 4] != z[:, 5]).all()) and bool((z[:, 9] != z[:, 10]).all())


def test_z_is_the_posterior_of_the_trial_so_far():
    torch.manual_seed(0)
    env, enc = _point_env(n=2, episodes=2, sample=False)
    td = env.rollout(10)
    x = enc.features(td["observation"], td["action"], td["next", "reward"])
    mean, _ = enc(x[:, :5])  # the posterior mean after episode 1's five transitions
    torch.testing.assert_close(td["latent"][:, 5], mean)
    assert bool((td["latent"][:, :5] == 0).all())  # the prior's mean in episode 1
    p, w = enc.statistics(x)
    torch.testing.assert_close(td["next", "pearl_precision"][:, -1], p.sum(1))
    torch.testing.assert_close(td["next", "pearl_weighted_mean"][:, -1], w.sum(1))


def test_partial_reset_restarts_only_the_reset_sub_envs():
    env, _ = _point_env(n=3)
    td = env.reset()
    for _ in range(3):
        td = env.rand_step(td)
        td = td["next"].exclude("reward", "done", "terminated", "truncated")
    before = td["pearl_precision"].clone()
    assert bool((before > 0).all())
    reset = env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, [3]).update(td))
    assert bool((reset["pearl_precision"][0] == 0).all())
    torch.testing.assert_close(reset["pearl_precision"][1:], before[1:])
    torch.testing.assert_close(reset["latent"][1:], td["latent"][1:])


def test_bad_inputs():
    enc = ContextEncoder(obs_dim=3, action_dim=2, layers=[4])
    with pytest.raises(ValueError, match="obs_dim=3"):
        TransformedEnv(PointRobotEnv(num_envs=2, variant="pearl"), PEARLPosterior(enc))
    with pytest.raises(ValueError, match="prior_episodes"):
        PEARLPosterior(enc, prior_episodes=0)
    with pytest.raises(TypeError, match="ContextEncoder"):
        PEARLPosterior(torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match="discrete"):
        TransformedEnv(TabularBAMDPEnv(varibad_gridworld(), num_envs=2, observation_mode="coords"),
                       PEARLPosterior(ContextEncoder(obs_dim=2, action_dim=2, layers=[4])))
    fits = ContextEncoder(obs_dim=2, action_dim=2, layers=[4])
    for kwargs, field in (({"reward_key": "bonus"}, "'bonus' reward"), ({"action_key": "force"}, "'force' action"),
                          ({"observation_key": "pixels"}, "'pixels' observation")):
        with pytest.raises(ValueError, match=f"PEARLPosterior: the env has no {field}"):
            TransformedEnv(PointRobotEnv(num_envs=2, variant="pearl"), PEARLPosterior(fits, **kwargs))


def test_a_skipped_sub_env_keeps_its_context():
    """TorchRL's partial steps (``ConditionalSkip`` skipping sub-env 1 at every step): its context statistics,
    episode count and latent stay as they were at the reset; sub-env 0's context grows."""
    from torchrl.envs import Compose, ConditionalSkip

    enc = ContextEncoder(obs_dim=2, action_dim=2, layers=[16])
    base = PointRobotEnv(num_envs=2, variant="pearl", episodes_per_trial=3, horizon=3, seed=0)
    skip = ConditionalSkip(lambda td: torch.tensor([False, True]))
    env = TransformedEnv(base, Compose(PEARLPosterior(enc), skip))
    td = env.reset()
    at_reset = td.clone()
    keys = ["latent", "pearl_precision", "pearl_weighted_mean", "pearl_episodes"]
    rollout = env.rollout(7, tensordict=td, auto_reset=False)
    for key in keys:
        seen = rollout["next", key][1]
        assert torch.equal(seen, at_reset[key][1].expand_as(seen)), key
    assert rollout["next", "pearl_episodes"][0, -1] == 2  # sub-env 0 stepped on: two inner episodes ended
