import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import VAEBelief
from brl_torchrl.transforms import RL2Inputs
from brl_torchrl.modules import TrajectoryEncoder


def _env(N=6, k=3, H=4, obs="coords", transforms=None, seed=0):
    base = TabularBAMDPEnv(varibad_gridworld(), num_envs=N, episodes_per_trial=k, horizon=H,
                           observation_mode=obs, seed=seed)
    enc = TrajectoryEncoder(obs_dim=2 if obs == "coords" else 25, action_dim=5, latent_dim=3, hidden_size=16)
    return TransformedEnv(base, transforms(enc) if transforms else VAEBelief(enc)), enc


@pytest.mark.parametrize("obs", ["coords", "one_hot"])
def test_specs_on_a_batched_env(obs):
    env, _ = _env(obs=obs, transforms=lambda e: Compose(VAEBelief(e), RL2Inputs()))
    check_env_specs(env)


def test_hidden_state_resets_at_trial_start_only_under_partial_resets():
    torch.manual_seed(0)
    N, k, H = 6, 3, 4
    env, enc = _env(N, k, H)
    td = env.reset()
    h0 = enc.initial_hidden((N,))
    assert torch.equal(td["vae_hidden"], h0)
    prior_mean, prior_logvar = enc.posterior(h0)
    assert torch.allclose(td["belief_mean"], prior_mean) and torch.allclose(td["belief_logvar"], prior_logvar)
    # Replay the encoder by hand over the whole trial: the hidden state carries over inner episode ends.
    h = h0.clone()
    for t in range(k * H):
        td["action"] = torch.randint(5, (N,))
        out = env.step(td)
        nxt = out["next"]
        with torch.no_grad():
            h = enc.step(h, td["action"], nxt["reward"], nxt["final_observation"])
        assert torch.allclose(nxt["vae_hidden"], h, atol=1e-6), t
        if bool(nxt["inner_done"].any()) and t < k * H - 1:
            assert not torch.equal(nxt["vae_hidden"], h0)  # an inner episode end keeps the belief
        td = env.step_mdp(out) if hasattr(env, "step_mdp") else out["next"]
    assert bool(out["next", "done"].all())
    # Partial reset: only sub-envs 1 and 4 start a new trial.
    mask = torch.zeros(N, 1, dtype=torch.bool)
    mask[[1, 4]] = True
    td["_reset"] = mask
    before = td["vae_hidden"].clone()
    reset = env.reset(td)
    assert torch.equal(reset["vae_hidden"][[1, 4]], h0[[1, 4]])
    keep = [0, 2, 3, 5]
    assert torch.equal(reset["vae_hidden"][keep], before[keep])


def test_rl2_inputs_are_zero_at_trial_start_and_carry_the_previous_transition():
    env, _ = _env(N=4, k=2, H=3, transforms=lambda e: RL2Inputs())
    td = env.rollout(6, break_when_any_done=False)
    assert (td["prev_action"][:, 0] == 0).all() and (td["prev_reward"][:, 0] == 0).all()
    assert torch.equal(td["next", "prev_action"].argmax(-1), td["action"])
    assert torch.equal(td["next", "prev_reward"], td["next", "reward"])
    assert torch.equal(td["next", "prev_inner_done"].bool(), td["next", "inner_done"])
    assert bool(td["next", "prev_inner_done"][:, 2].all())  # the end of inner episode 1 is flagged


def test_encoder_sizes_must_match_the_env():
    base = TabularBAMDPEnv(varibad_gridworld(), num_envs=2, episodes_per_trial=2, horizon=3,
                           observation_mode="coords", seed=0)
    with pytest.raises(ValueError, match="obs_dim=3.*obs_dim=2"):
        TransformedEnv(base, VAEBelief(TrajectoryEncoder(obs_dim=3, action_dim=5)))
    with pytest.raises(ValueError, match="action_dim=4"):
        TransformedEnv(base, VAEBelief(TrajectoryEncoder(obs_dim=2, action_dim=4)))
    index = TabularBAMDPEnv(varibad_gridworld(), num_envs=2, episodes_per_trial=2, horizon=3, seed=0)
    with pytest.raises(ValueError, match="discrete index"):
        TransformedEnv(index, VAEBelief(TrajectoryEncoder(obs_dim=1, action_dim=5)))


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_latent_size_must_be_positive(bad):
    with pytest.raises(ValueError, match="latent_dim"):
        TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=bad)


def test_at_least_one_input_is_fed():
    with pytest.raises(ValueError, match="at least one"):
        TrajectoryEncoder(2, 5, action_embedding=0, reward_embedding=0, state_embedding=0)


def test_policy_side_module_gives_the_same_beliefs_as_the_transform(replay_actions):
    from torchrl.envs import InitTracker

    from brl_torchrl.modules import VAEBeliefModule

    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=16)
    module = VAEBeliefModule(enc)

    def make(transforms):
        base = TabularBAMDPEnv(varibad_gridworld(), num_envs=5, episodes_per_trial=2, horizon=4,
                               observation_mode="coords", seed=3)
        return TransformedEnv(base, transforms)

    env_t = make(VAEBelief(enc))
    env_m = make(Compose(RL2Inputs(), InitTracker(), module.make_tensordict_primer()))
    check_env_specs(env_m)
    actions = torch.randint(5, (5, 8))

    from tensordict.nn import TensorDictModule  # noqa: F401  (policies are plain callables here)

    a = env_t.rollout(8, replay_actions(actions), break_when_any_done=False)
    b = env_m.rollout(8, replay_actions(actions, module), break_when_any_done=False)
    assert torch.allclose(a["belief_mean"], b["belief_mean"], atol=1e-6)
    assert torch.allclose(a["belief_logvar"], b["belief_logvar"], atol=1e-6)


def test_a_collector_carries_the_belief_and_its_gru_state():
    from torchrl.collectors import Collector
    from torchrl.envs.utils import RandomPolicy

    env, enc = _env(N=4, k=2, H=3)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=4 * 6, total_frames=4 * 12,
                          auto_register_policy_transforms=False)
    for batch in collector:
        assert batch["next", "belief_mean"].shape == (4, 6, 3)
        # within a trial the next step starts from the hidden state the previous step wrote
        assert torch.equal(batch["vae_hidden"][:, 1:], batch["next", "vae_hidden"][:, :-1])
        assert torch.equal(batch["vae_hidden"][:, 0], enc.initial_hidden((4,)))  # trials start each batch
    collector.shutdown()
