"""TrialEnv: k episodes of any TorchRL env make one trial, so beliefs persist across the env's episodes."""
from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import GymEnv, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_torchrl.beliefs import DirichletBelief, ExplorationBonus, VAEBelief
from brl_torchrl.modules import TrajectoryEncoder
from brl_torchrl.transforms import TrialEnv

TERMINAL = {5, 7, 11, 12, 15}  # FrozenLake 4x4: holes and the goal


def frozen_lake():
    return GymEnv("FrozenLake-v1")


def rollout(env, steps, seed=0):
    env.set_seed(seed)
    torch.manual_seed(seed)
    return env.rollout(steps, break_when_any_done=False)


def trial_starts_online(td):
    """[..., T] True where a trial starts (t = 0 and after each trial end)."""
    done = td["next", "done"].squeeze(-1)
    start = torch.zeros_like(done)
    start[..., 0] = True
    start[..., 1:] = done[..., :-1]
    return start


def test_trial_semantics_on_frozen_lake():
    env = TrialEnv(frozen_lake(), 3)
    check_env_specs(env)
    td = rollout(env, 300)
    inner = td["next", "inner_done"].squeeze(-1)
    done = td["next", "done"].squeeze(-1)
    episode = td["next", "episode"]
    assert int(done.sum()) >= 2 and int(inner.sum()) > int(done.sum())
    ep, length = 0, 0
    for t in range(td.shape[0]):
        length += 1
        if inner[t]:
            assert bool(done[t]) == (ep == 2), t  # the trial ends with its 3rd episode only
            if not done[t]:
                ep += 1
                assert int(td["next", "observation"][t].argmax()) == 0  # reset in-step to the start
            if length < 100:  # not FrozenLake's time limit: the state reached is a hole or the goal
                assert int(td["next", "final_observation"][t].argmax()) in TERMINAL, t
            length = 0
        else:
            assert torch.equal(td["next", "final_observation"][t], td["next", "observation"][t])
        assert int(episode[t]) == ep, t
        if done[t]:
            ep = 0
    # terminated/truncated only at trial ends
    assert not bool((td["next", "terminated"] | td["next", "truncated"])[~td["next", "done"]].any())


def test_episodes_per_trial_none_never_ends_the_trial():
    env = TrialEnv(frozen_lake(), None)
    check_env_specs(env)
    td = rollout(env, 200)
    assert not bool(td["next", "done"].any())
    n_inner = int(td["next", "inner_done"].sum())
    assert n_inner >= 3 and int(td["next", "episode"][-1]) == n_inner


def test_bad_arguments():
    with pytest.raises(ValueError, match="episodes_per_trial"):
        TrialEnv(frozen_lake(), 0)
    with pytest.raises(TypeError, match="EnvBase"):
        TrialEnv("FrozenLake-v1", 2)


def test_batched_serial_env_with_partial_resets():
    env = TrialEnv(SerialEnv(2, frozen_lake), 2)
    check_env_specs(env)
    td = rollout(env, 150)
    inner = td["next", "inner_done"].squeeze(-1)
    assert not torch.equal(inner[0], inner[1])  # sub-envs end their episodes at different steps
    for b in range(2):
        ep = 0
        for t in range(td.shape[1]):
            if inner[b, t] and not td["next", "done"][b, t]:
                ep += 1
            assert int(td["next", "episode"][b, t]) == ep
            if td["next", "done"][b, t]:
                ep = 0
    inside = SerialEnv(2, functools.partial(TrialEnv, frozen_lake(), 2))
    check_env_specs(inside)


def test_batched_parallel_env():
    env = TrialEnv(ParallelEnv(2, frozen_lake, mp_start_method="spawn"), 2)
    try:
        check_env_specs(env)
        td = rollout(env, 60)
        assert td["next", "final_observation"].shape == td["next", "observation"].shape
        assert td["next", "episode"].shape == (2, 60)
    finally:
        env.close()


def _belief_env(transform, k=3):
    return TransformedEnv(TrialEnv(frozen_lake(), k), transform)


def _assert_grows_across_inner_episodes_and_resets_at_trial_start(td, key):
    totals = td["next", key].flatten(-2).sum(-1)
    start = trial_starts_online(td)
    steps = torch.zeros_like(totals)
    n = 0
    for t in range(totals.shape[0]):
        n = 1 if start[t] else n + 1
        steps[t] = n
    assert torch.equal(totals, steps)  # one count per step since the trial started
    inner = td["next", "inner_done"].squeeze(-1) & ~td["next", "done"].squeeze(-1)
    assert int(inner.sum()) >= 2  # the counts survived inner episode ends
    assert int(td["next", "done"].sum()) >= 1


def test_dirichlet_counts_persist_across_the_trial():
    belief = DirichletBelief()
    env = _belief_env(belief)
    check_env_specs(env)
    assert belief.next_observation_key == "final_observation"
    td = rollout(env, 200)
    _assert_grows_across_inner_episodes_and_resets_at_trial_start(td, "transition_counts")
    # the count of each step is (s, a, s') with s' the state reached (final_observation)
    s2 = td["next", "final_observation"].argmax(-1)
    s, a = td["observation"].argmax(-1), td["action"].argmax(-1)
    diff = td["next", "transition_counts"] - td["transition_counts"]
    rows = torch.arange(len(s))
    assert bool((diff.reshape(len(s), 16, 4, 16)[rows, s, a, s2] == 1).all())


def test_bonus_counts_persist_across_the_trial():
    env = _belief_env(ExplorationBonus(1.0))
    check_env_specs(env)
    td = rollout(env, 200)
    _assert_grows_across_inner_episodes_and_resets_at_trial_start(td, "bonus_counts")


def test_vae_hidden_state_persists_across_the_trial():
    enc = TrajectoryEncoder(obs_dim=16, action_dim=4, latent_dim=3, hidden_size=8)
    belief = VAEBelief(enc)
    env = _belief_env(belief)
    check_env_specs(env)
    assert belief.next_observation_key == "final_observation"
    td = rollout(env, 150)
    h0 = enc.initial_hidden(())
    start = trial_starts_online(td)
    for t in range(td.shape[0]):
        if start[t]:
            assert torch.equal(td["vae_hidden"][t], h0)
        else:
            assert torch.equal(td["vae_hidden"][t], td["next", "vae_hidden"][t - 1])
            assert not torch.equal(td["vae_hidden"][t], h0)
    inner = td["next", "inner_done"].squeeze(-1) & ~td["next", "done"].squeeze(-1)
    assert int(inner.sum()) >= 2
    # and the stored-data belief is the online one
    data = td.exclude("vae_hidden", "belief_mean", "belief_logvar", ("next", "vae_hidden"),
                      ("next", "belief_mean"), ("next", "belief_logvar"))
    got = VAEBelief(enc)(data)
    torch.testing.assert_close(got["next", "belief_mean"], td["next", "belief_mean"], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("make", ["point_robot", "chain"])
def test_an_env_that_writes_final_observation_itself_restarts_at_its_reset_state(make):
    """The library's envs write ``final_observation`` themselves. Wrapped with one episode per env-trial, a
    restart must show the reset state as ``observation`` and keep the state reached in ``final_observation``
    (the transition the beliefs record), not the other way round."""
    from brl_envs import PointRobotEnv, TabularBAMDPEnv
    from brl_envs.domains import chain

    if make == "point_robot":
        base = PointRobotEnv(1, horizon=3, episodes_per_trial=1, seed=0)
        env, action = TrialEnv(base, 2), torch.ones(1, 2)  # +0.1 in x and y per step
    else:
        base = TabularBAMDPEnv(chain(), 1, episodes_per_trial=1, horizon=4, tasks="true", seed=0)
        env, action = TrialEnv(base, 3), torch.zeros(1, dtype=torch.long)
    check_env_specs(env)
    td = env.rollout(8 if make == "chain" else 5, lambda td: td.set("action", action))  # within one trial
    nxt = td["next"]
    restart = nxt["inner_done"].squeeze(-1) & ~nxt["done"].squeeze(-1)
    assert restart.any()
    reset_obs = td["observation"][0, 0]  # where the trial started: the env's reset state
    # at a restart: the observation is the env's reset state, the final observation the state reached
    assert (nxt["observation"][restart] == reset_obs.expand_as(nxt["observation"][restart])).all()
    assert not (nxt["final_observation"][restart] == reset_obs.expand_as(nxt["observation"][restart])).all()
    # every transition the data show is one the env made: s' of a step is the next step's s unless it restarted
    assert (td["observation"][:, 1:] == nxt["observation"][:, :-1]).all()
    if make == "point_robot":  # the state reached moves by 0.1 from the state shown: no jump back
        moved = nxt["final_observation"] - td["observation"]
        assert torch.allclose(moved, torch.full_like(moved, 0.1))
    else:  # the env's own state is the one the last step shows
        assert int(base._state) == int(nxt["observation"][0, -1])
