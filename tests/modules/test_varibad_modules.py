"""variBAD networks built on TorchRL's modules: ``torchrl.modules.MLP`` and ``GRUModule``."""
import math

import pytest
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP, GRUModule, set_recurrent_mode

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import VAEBelief
from brl_torchrl.modules import (
    GridCellOneHot,
    MultiHeadBernoulliRewardDecoder,
    RewardRegressionDecoder,
    StateTransitionDecoder,
    TaskDecoder,
    TrajectoryEncoder,
    VAEBeliefModule,
    mlp,
)
from brl_torchrl.transforms import RL2Inputs


def _hand_built(in_dim, layers, out_dim, activation=nn.ReLU):
    """The helper's previous, hand-written body."""
    mods, d = [], in_dim
    for width in layers:
        mods += [nn.Linear(d, width), activation()]
        d = width
    if out_dim is not None:
        mods.append(nn.Linear(d, out_dim))
    return nn.Sequential(*mods)


def _count(module):
    return sum(p.numel() for p in module.parameters())


@pytest.mark.parametrize("in_dim,layers,out_dim,act", [
    (3, [8, 9], 4, nn.Tanh), (5, [16], 1, nn.ReLU), (2, [], 7, nn.ReLU), (6, [4, 4, 4], None, nn.ELU),
    (6, [12], None, nn.ReLU),
])
def test_mlp_is_a_torchrl_mlp_with_the_old_layers_and_parameters(in_dim, layers, out_dim, act):
    torch.manual_seed(0)
    new = mlp(in_dim, layers, out_dim, act)
    torch.manual_seed(0)
    old = _hand_built(in_dim, layers, out_dim, act)
    assert isinstance(new, MLP)
    assert _count(new) == _count(old)
    assert [type(m) for m in new] == [type(m) for m in old]
    assert list(new.state_dict()) == list(old.state_dict())  # checkpoints keep their parameter names
    # Same seeded default nn.Linear initialisation, hence the same function.
    for name, p in old.state_dict().items():
        assert torch.equal(new.state_dict()[name], p), name
    x = torch.randn(10, in_dim)
    assert torch.equal(new(x), old(x))
    # Forward semantics with copied weights (independent of the initialisation).
    new.load_state_dict({k: torch.randn_like(v) for k, v in old.state_dict().items()})
    old.load_state_dict(new.state_dict())
    assert torch.allclose(new(x), old(x))


def test_mlp_without_layers_is_the_identity_and_sizes_are_checked():
    net = mlp(4, [], None)
    x = torch.randn(3, 4)
    assert _count(net) == 0 and torch.equal(net(x), x)
    with pytest.raises(ValueError, match=r"layers\[1\]"):
        mlp(3, [4, 0], 2)


def test_the_encoder_and_decoders_use_torchrl_mlps():
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=16, layers_after_gru=(12, 7))
    assert isinstance(enc.after, MLP) and enc.after(torch.zeros(1, 16)).shape == (1, 7)
    assert isinstance(enc.after[-1], nn.ReLU)  # the layers after the GRU are activated
    # hidden 16 → 12 → 7, heads 7 → 3 (×2); GRU 16 ← 16 embeddings; reward / state embeddings 1 → 8, 2 → 8
    gru = 3 * (16 * 16 + 16 * 16 + 2 * 16)
    assert _count(enc) == (16 * 12 + 12) + (12 * 7 + 7) + 2 * (7 * 3 + 3) + gru + (8 + 8) + (2 * 8 + 8)
    assert isinstance(TrajectoryEncoder(obs_dim=2, action_dim=5).after, nn.Sequential)
    for dec in (MultiHeadBernoulliRewardDecoder(3, 25), RewardRegressionDecoder(3, 2, 5),
                StateTransitionDecoder(3, 2, 5), TaskDecoder(3, num_tasks=25)):
        assert isinstance(dec.net, MLP)
    assert _count(MultiHeadBernoulliRewardDecoder(3, 25)) == (3 * 32 + 32) + (32 * 32 + 32) + (32 * 25 + 25)


def test_the_task_decoders_probabilities_are_its_likelihood_of_each_task_id():
    torch.manual_seed(0)
    dec = TaskDecoder(3, num_tasks=25)
    m = torch.randn(4, 1, 3)
    p = dec.probabilities(m)  # [4, 1, 25]
    torch.testing.assert_close(p.sum(-1), torch.ones(4, 1))
    for i in (0, 7, 24):  # exp(−nll) of task id i at the same latent
        nll = dec.nll(m, torch.full((4, 1), float(i)))
        torch.testing.assert_close(p[..., i], (-nll).exp())
    with pytest.raises(ValueError, match="no distribution over task ids"):
        TaskDecoder(3, task_dim=2).probabilities(m)


def _module_env(module, N=5, k=2, H=4, seed=3):
    base = TabularBAMDPEnv(varibad_gridworld(), num_envs=N, episodes_per_trial=k, horizon=H,
                           observation_mode="coords", seed=seed)
    return TransformedEnv(base, Compose(RL2Inputs(), InitTracker(), module.make_tensordict_primer()))


def test_belief_module_is_built_on_gru_module_sharing_the_encoders_gru():
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=16)
    module = VAEBeliefModule(enc)
    assert isinstance(module, TensorDictSequential)
    assert isinstance(module.gru_module, GRUModule)
    assert module.gru_module.gru is enc.gru
    for name, p in enc.gru.named_parameters():
        assert getattr(module.gru_module.gru, name).data_ptr() == p.data_ptr(), name
    # Every encoder weight is reachable from the module (weight sync), each counted once.
    assert {p.data_ptr() for p in module.parameters()} == {p.data_ptr() for p in enc.parameters()}
    assert module.in_keys == ["prev_action", "prev_reward", "final_observation", "vae_hidden", "is_init"]
    assert module.out_keys == ["belief_mean", "belief_logvar", ("next", "vae_hidden")]
    # An update of the encoder is seen at once by the module.
    with torch.no_grad():
        enc.gru.weight_hh_l0.add_(1.0)
    assert torch.equal(module.gru_module.gru.weight_hh_l0, enc.gru.weight_hh_l0)


def test_belief_module_gives_the_same_beliefs_as_the_transform_on_a_rollout(replay_actions):
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=16)
    module = VAEBeliefModule(enc)
    base_t = TabularBAMDPEnv(varibad_gridworld(), num_envs=5, episodes_per_trial=2, horizon=4,
                             observation_mode="coords", seed=3)
    env_t = TransformedEnv(base_t, VAEBelief(enc))
    env_m = _module_env(module)
    check_env_specs(env_m)
    steps = 11  # one whole trial (8 steps), a reset, then a new trial
    actions = torch.randint(5, (5, steps))

    a = env_t.rollout(steps, replay_actions(actions), break_when_any_done=False)
    b = env_m.rollout(steps, replay_actions(actions, module), break_when_any_done=False)
    assert bool(b["is_init"][:, 8].all())  # the second trial started
    assert torch.allclose(a["belief_mean"], b["belief_mean"], atol=1e-6)
    assert torch.allclose(a["belief_logvar"], b["belief_logvar"], atol=1e-6)
    # The carried key keeps the transform's [*B, hidden] layout; the module's h_t is the transform's h_t.
    assert b["next", "vae_hidden"].shape == a["vae_hidden"].shape == (5, steps, 16)
    assert torch.allclose(b["next", "vae_hidden"], a["vae_hidden"], atol=1e-6)
    assert not b["belief_mean"].requires_grad
    # Only the declared outputs are written: no private keys of the inner modules.
    keys = set(b.keys(True, True))
    assert not any(isinstance(k, str) and k.startswith("_") or isinstance(k, tuple) and k[-1].startswith("_")
                   for k in keys), keys


def test_belief_module_is_the_prior_at_trial_start_and_runs_in_a_collector():
    from torchrl.collectors import Collector

    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=16)
    module = VAEBeliefModule(enc)
    env = _module_env(module, N=4, k=2, H=3)
    td = module(env.reset())
    prior_mean, prior_logvar = enc.posterior(enc.initial_hidden((4,)))
    assert torch.allclose(td["belief_mean"], prior_mean) and torch.allclose(td["belief_logvar"], prior_logvar)
    assert torch.equal(td["next", "vae_hidden"], enc.initial_hidden((4,)))

    actor = TensorDictModule(nn.Linear(3, 5), in_keys=["belief_mean"], out_keys=["logits"])
    pick = TensorDictModule(lambda logits: logits.argmax(-1), in_keys=["logits"], out_keys=["action"])
    policy = TensorDictSequential(module, actor, pick)
    collector = Collector(env, policy, frames_per_batch=4 * 6, total_frames=4 * 12,
                          auto_register_policy_transforms=False)
    for batch in collector:
        assert batch["belief_mean"].shape == (4, 6, 3)
        assert torch.equal(batch["vae_hidden"][:, 1:], batch["next", "vae_hidden"][:, :-1])
        assert bool((batch["vae_hidden"][:, 0] == 0).all())
    collector.shutdown()


def test_belief_module_refuses_recurrent_mode_and_other_init_keys():
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=16)
    module = VAEBeliefModule(enc)
    td = _module_env(module, N=2).reset()
    with set_recurrent_mode(True), pytest.raises(NotImplementedError, match="step by step"):
        module(td)
    with pytest.raises(ValueError, match="is_init"):
        VAEBeliefModule(enc, init_key="trial_start")
    with pytest.raises(TypeError, match="TrajectoryEncoder"):
        VAEBeliefModule(nn.GRU(3, 4))


def test_grid_cell_one_hot_features_equal_feeding_the_one_hot_observation():
    """``TrajectoryEncoder(obs_dim=2, state_features=GridCellOneHot(5))`` on ``(x, y)`` coordinates is the
    encoder of a one-hot observation with the same weights, in the batched forward and in a
    ``VAEBelief`` on the env (the same trial, coordinates against one-hot observations)."""
    torch.manual_seed(0)
    cells = GridCellOneHot(5)
    assert cells.out_features == 25
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=16, state_features=cells)
    plain = TrajectoryEncoder(obs_dim=25, action_dim=5, latent_dim=3, hidden_size=16)
    plain.load_state_dict(enc.state_dict())
    idx = torch.randint(0, 25, (4, 7))
    coords = torch.stack([idx // 5, idx % 5], -1).float()
    action, reward = torch.randint(0, 5, (4, 7)), torch.randn(4, 7, 1)
    torch.testing.assert_close(enc(action, reward, coords), plain(action, reward, torch.eye(25)[idx]))

    beliefs = []
    for obs, e in (("coords", enc), ("one_hot", plain)):
        base = TabularBAMDPEnv(varibad_gridworld(), num_envs=3, episodes_per_trial=2, horizon=4,
                               observation_mode=obs, seed=5)
        env = TransformedEnv(base, VAEBelief(e))
        check_env_specs(env)
        torch.manual_seed(1)
        beliefs.append(env.rollout(8, break_when_any_done=False)["next", "belief_mean"])
    torch.testing.assert_close(beliefs[0], beliefs[1])


def test_grid_cell_one_hot_refuses_off_grid_coordinates_and_encoders_check_the_features():
    with pytest.raises(ValueError, match=r"must lie in \[0, 4\]"):
        GridCellOneHot(5)(torch.tensor([[5.0, 0.0]]))
    with pytest.raises(ValueError, match="coordinates in the last dimension"):
        GridCellOneHot(5)(torch.zeros(3, 25))
    with pytest.raises(ValueError, match="size must be an integer >= 1"):
        GridCellOneHot(0)
    with pytest.raises(ValueError, match="state_features must be a module with an integer out_features"):
        TrajectoryEncoder(obs_dim=2, action_dim=5, state_features=nn.Identity())


def _module_step(enc, h, action, reward, next_obs):
    """The encoder's step and posterior through module calls (``nn.GRU`` on a one-step sequence)."""
    parts = []
    if enc.embed_action is not None:
        parts.append(enc.embed_action(enc._action_input(action, reward.ndim - 1)))
    parts.append(enc.embed_reward(reward))
    s = next_obs if enc.state_features is None else enc.state_features(next_obs)
    parts.append(enc.embed_state(s))
    e = torch.cat(parts, -1).reshape(-1, 1, enc.gru.input_size)
    _, h2 = enc.gru(e, h.reshape(1, -1, enc.hidden_size).contiguous())
    h2 = h2.reshape(h.shape)
    x = enc.after(h2)
    return h2, enc.fc_mean(x), enc.fc_logvar(x)


@pytest.mark.parametrize("kwargs", [
    dict(obs_dim=20, action_dim=6, hidden_size=128, action_embedding=16, reward_embedding=16,
         state_embedding=32, discrete_actions=False),  # cheetah-vel's encoder
    dict(obs_dim=2, action_dim=5, hidden_size=16, layers_after_gru=(12, 7)),  # gridworld, layers after the GRU
    dict(obs_dim=2, action_dim=5, hidden_size=16, action_embedding=4, state_features=GridCellOneHot(5)),
])
@pytest.mark.parametrize("B", [(3, 4), (12,), ()], ids=["2 batch dims", "1 batch dim", "unbatched"])
def test_encoder_step_equals_the_module_calls_bit_for_bit_values_and_gradients(kwargs, B):
    """The step runs ``torch.gru_cell`` and functional layers on the modules' weights; the values and the
    gradients are those of calling the modules (``nn.GRU`` on a one-step sequence)."""
    torch.manual_seed(0)
    enc = TrajectoryEncoder(**kwargs)
    continuous = not enc.discrete_actions
    action = torch.randn(*B, enc.action_dim) if continuous else torch.randint(0, enc.action_dim, B)
    reward = torch.randn(*B, 1)
    next_obs = (torch.randn(*B, enc.obs_dim) if enc.state_features is None
                else torch.randint(0, 5, (*B, 2)).float())
    h = torch.randn(*B, enc.hidden_size)
    with torch.no_grad():
        fast = (h2 := enc.step(h, action, reward, next_obs)), *enc.posterior(h2)
        ref = _module_step(enc, h, action, reward, next_obs)
    for a, b in zip(fast, ref, strict=True):
        assert a.shape == b.shape and torch.equal(a, b)
    grads = []
    for fn in (lambda: (lambda h2: (h2, *enc.posterior(h2)))(enc.step(h, action, reward, next_obs)),
               lambda: _module_step(enc, h, action, reward, next_obs)):
        enc.zero_grad()
        sum(t.square().sum() for t in fn()).backward()
        grads.append({n: p.grad.clone() for n, p in enc.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and len(grads[0]) == len(list(enc.parameters()))
    for n in grads[0]:
        assert torch.allclose(grads[0][n], grads[1][n], atol=1e-6), n


def test_encoder_step_keeps_hooks_and_other_grus():
    """A forward hook on a layer, or a GRU that ``torch.gru_cell`` cannot run, goes through the module."""
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, hidden_size=8)
    seen = []
    enc.embed_state[0].register_forward_hook(lambda m, i, o: seen.append("state"))
    enc.gru.register_forward_hook(lambda m, i, o: seen.append("gru"))
    enc.fc_mean.register_forward_hook(lambda m, i, o: seen.append("mean"))
    h = enc.step(enc.initial_hidden((3,)), torch.tensor([0, 1, 2]), torch.zeros(3, 1), torch.ones(3, 2))
    enc.posterior(h)
    assert seen == ["state", "gru", "mean"]
    two = TrajectoryEncoder(obs_dim=2, action_dim=5, hidden_size=8)
    two.gru = nn.GRU(two.gru.input_size, 8, num_layers=1, bias=False, batch_first=True)
    for B in ((3,), (2, 3)):
        action = torch.arange(math.prod(B)).reshape(B) % 5
        h = two.step(two.initial_hidden(B), action, torch.zeros(*B, 1), torch.ones(*B, 2))
        e = two.embed(action, torch.zeros(*B, 1), torch.ones(*B, 2)).reshape(-1, 1, two.gru.input_size)
        want = two.gru(e, torch.zeros(1, e.shape[0], 8))[1].reshape(*B, 8)
        assert h.shape == (*B, 8) and torch.equal(h, want)
