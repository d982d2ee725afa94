"""VAEBelief and PEARLPosterior must not run a stale encoder copy in ParallelEnv workers: refused at
construction (VAEBelief naming the policy-side VAEBeliefModule); SerialEnv (same process, shared encoder)
and the outer env of a ParallelEnv are fine (the latter is run by tests/transforms/test_belief_checklist.py)."""
import functools

import pytest
from torchrl.envs import EnvCreator, ParallelEnv, SerialEnv, TransformedEnv

from brl_envs import PointRobotEnv, TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import PEARLPosterior, VAEBelief
from brl_torchrl.beliefs.vae import in_torchrl_worker
from brl_torchrl.modules import ContextEncoder, TrajectoryEncoder


def make_env(encoder):
    base = TabularBAMDPEnv(varibad_gridworld(), 1, episodes_per_trial=2, horizon=3, observation_mode="one_hot",
                           seed=0)
    return TransformedEnv(base, VAEBelief(encoder))


@pytest.mark.parametrize("creator", [False, True])
def test_vae_belief_inside_parallel_env_workers_is_refused(creator):
    enc = TrajectoryEncoder(obs_dim=25, action_dim=5, latent_dim=3, hidden_size=8)
    fn = functools.partial(make_env, enc)
    with pytest.raises(RuntimeError, match=r"brl_torchrl\.modules\.VAEBeliefModule") as err:
        ParallelEnv(2, EnvCreator(fn) if creator else fn, mp_start_method="spawn")
    assert "OUTER env" in str(err.value) and "stale" in str(err.value)


def test_vae_belief_inside_serial_env_shares_the_encoder():
    enc = TrajectoryEncoder(obs_dim=25, action_dim=5, latent_dim=3, hidden_size=8)
    env = SerialEnv(2, functools.partial(make_env, enc))
    assert env.rollout(3)["next", "belief_mean"].shape == (2, 1, 3, 3)
    assert in_torchrl_worker() is None


def test_pearl_posterior_inside_parallel_env_workers_is_refused():
    fn = functools.partial(_pearl_env, ContextEncoder(2, 2, layers=[8]))
    with pytest.raises(RuntimeError, match=r"PEARLPosterior cannot run in a worker process") as err:
        ParallelEnv(2, fn, mp_start_method="spawn")
    assert "OUTER env" in str(err.value) and "latent z" in str(err.value)
    assert SerialEnv(2, fn).rollout(3)["next", "latent"].shape == (2, 2, 3, 5)


def _pearl_env(encoder):
    return TransformedEnv(PointRobotEnv(num_envs=2, variant="pearl", horizon=5, seed=0), PEARLPosterior(encoder))
