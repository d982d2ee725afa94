"""PEARLLoss: which losses reach the encoder, the KL term's value, the reward scale in the Bellman target,
the discrete-action variant, bad input."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from tensordict.nn.distributions import NormalParamExtractor
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import DiscreteSACLoss, SACLoss

from brl_torchrl.losses import PEARLLoss
from brl_torchrl.modules import ContextEncoder, prior_kl

S, A, D = 3, 2, 4


class Cat(torch.nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, *xs):
        return self.net(torch.cat(xs, -1))


def _continuous(zero_q=False, **kw):
    torch.manual_seed(0)
    actor = ProbabilisticActor(
        TensorDictModule(Cat(torch.nn.Sequential(MLP(in_features=S + D, out_features=2 * A, num_cells=[16]),
                                                 NormalParamExtractor())),
                         ["observation", "latent"], ["loc", "scale"]),
        in_keys=["loc", "scale"], distribution_class=TanhNormal)
    qnet = MLP(in_features=S + A + D, out_features=1, num_cells=[16])
    if zero_q:
        with torch.no_grad():
            qnet[-1].weight.zero_()
            qnet[-1].bias.zero_()
    q = ValueOperator(Cat(qnet), in_keys=["observation", "action", "latent"])
    sac = SACLoss(actor, q, fixed_alpha=True, loss_function="l2")
    enc = ContextEncoder(S, A, latent_dim=D, layers=[16])
    return PEARLLoss(enc, sac, **kw), enc


def _batch(T=3, B=8, C=5, reward=None):
    g = torch.Generator().manual_seed(1)
    r = torch.randn(T, B, 1, generator=g) if reward is None else reward
    return TensorDict({
        "transitions": TensorDict({"observation": torch.randn(T, B, S, generator=g),
                                   "action": torch.rand(T, B, A, generator=g) * 2 - 1,
                                   "next": {"observation": torch.randn(T, B, S, generator=g), "reward": r,
                                            "done": torch.zeros(T, B, 1, dtype=torch.bool),
                                            "terminated": torch.zeros(T, B, 1, dtype=torch.bool)}}, [T, B]),
        "context": torch.randn(T, C, S + A + 1, generator=g)}, [T])


def _encoder_grad(loss, enc, term):
    enc.zero_grad()
    loss.sac.zero_grad()
    out = loss(_batch())
    out[term].backward()
    return sum(p.grad.abs().sum() for p in enc.parameters() if p.grad is not None)


def test_the_critic_and_kl_train_the_encoder_the_actor_does_not():
    loss, enc = _continuous(kl_weight=0.1)
    assert _encoder_grad(loss, enc, "loss_qvalue") > 0
    assert _encoder_grad(loss, enc, "loss_kl") > 0
    assert _encoder_grad(loss, enc, "loss_actor") == 0
    enc.zero_grad()
    out = loss(_batch())
    out["loss_actor"].backward()
    params = loss.sac.actor_network_params.values(True, True)
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in params)


def test_kl_term_value():
    loss, enc = _continuous(kl_weight=0.3)
    batch = _batch()
    out = loss(batch)
    mean, var = enc(batch["context"])
    expected = 0.3 * prior_kl(mean, var).sum()  # summed over the latent dims and the tasks
    assert out["loss_kl"].item() == pytest.approx(expected.item(), rel=1e-5)
    assert out["kl"].item() == pytest.approx(expected.item() / 0.3, rel=1e-5)


def test_reward_scale_enters_the_bellman_target():
    # Q-networks output 0 and gamma = 0: the target is scale * r, each of the two critics' squared error
    loss, _ = _continuous(zero_q=True, reward_scale=5.0)
    loss.sac.make_value_estimator(gamma=0.0)
    r = torch.randn(3, 8, 1, generator=torch.Generator().manual_seed(3))
    out = loss(_batch(reward=r))
    assert out["loss_qvalue"].item() == pytest.approx(2 * (25 * r.pow(2)).mean().item(), rel=1e-5)


def test_the_scaled_reward_goes_where_the_sac_loss_reads_it():
    # a SACLoss whose reward key was changed with set_keys: the scaled reward must reach that key, not
    # ("next", "reward") beside it (here the sparse reward, which the critic must not learn from)
    loss, _ = _continuous(zero_q=True, reward_scale=5.0, rl_reward_key="dense_reward")
    loss.sac.set_keys(reward="dense_reward")
    loss.sac.make_value_estimator(gamma=0.0)
    batch = _batch()
    r = torch.randn(3, 8, 1, generator=torch.Generator().manual_seed(4))
    batch["transitions", "next", "dense_reward"] = r
    sparse = batch["transitions", "next", "reward"].clone()
    out = loss(batch)
    assert out["loss_qvalue"].item() == pytest.approx(2 * (25 * r.pow(2)).mean().item(), rel=1e-5)
    torch.testing.assert_close(batch["transitions", "next", "reward"], sparse)  # the input is not written


def test_rl_reward_key_and_context_tensordict():
    loss, enc = _continuous(rl_reward_key="dense_reward")
    batch = _batch()
    batch["transitions", "next", "dense_reward"] = torch.zeros(3, 8, 1)
    ctx = TensorDict({"observation": torch.randn(3, 5, S), "action": torch.rand(3, 5, A),
                      "next": {"reward": torch.randn(3, 5, 1)}}, [3, 5])
    batch["context"] = ctx
    out = loss(batch)
    assert torch.isfinite(out["loss_qvalue"])
    m, _ = loss.posterior(ctx)
    m2, _ = enc(enc.features(ctx["observation"], ctx["action"], ctx["next", "reward"]))
    torch.testing.assert_close(m, m2)


def test_discrete_actions():
    torch.manual_seed(0)
    n = 5
    actor = ProbabilisticActor(TensorDictModule(Cat(MLP(in_features=S + D, out_features=n, num_cells=[8])),
                                                ["observation", "latent"], ["logits"]),
                               in_keys=["logits"], distribution_class=torch.distributions.Categorical)
    q = TensorDictModule(Cat(MLP(in_features=S + D, out_features=n, num_cells=[8])), ["observation", "latent"],
                         ["action_value"])
    sac = DiscreteSACLoss(actor, q, num_actions=n, action_space="categorical", fixed_alpha=True)
    enc = ContextEncoder(S, n, latent_dim=D, layers=[8], discrete_actions=True)
    loss = PEARLLoss(enc, sac)
    T, B = 2, 6
    batch = TensorDict({
        "transitions": TensorDict({"observation": torch.randn(T, B, S), "action": torch.randint(n, (T, B)),
                                   "next": {"observation": torch.randn(T, B, S), "reward": torch.randn(T, B, 1),
                                            "done": torch.zeros(T, B, 1, dtype=torch.bool),
                                            "terminated": torch.zeros(T, B, 1, dtype=torch.bool)}}, [T, B]),
        "context": enc.features(torch.randn(T, 4, S), torch.randint(n, (T, 4)), torch.randn(T, 4, 1))}, [T])
    out = loss(batch)
    out["loss_qvalue"].backward()
    assert sum(p.grad.abs().sum() for p in enc.parameters()) > 0


def test_bad_input():
    loss, enc = _continuous()
    with pytest.raises(TypeError, match="SACLoss"):
        PEARLLoss(enc, torch.nn.Linear(1, 1))
    with pytest.raises(ValueError, match="kl_weight"):
        PEARLLoss(enc, loss.sac, kl_weight=-1.0)
    with pytest.raises(ValueError, match="kl_weight must be a finite number"):
        PEARLLoss(enc, loss.sac, kl_weight=float("inf"))
    value = ValueOperator(MLP(in_features=S + D, out_features=1, num_cells=[4]), in_keys=["observation", "latent"])
    with pytest.raises(ValueError, match="value network"):
        PEARLLoss(enc, SACLoss(loss.sac.actor_network, loss.sac.qvalue_network, value))
    with pytest.raises(ValueError, match="tasks, transitions"):
        loss(TensorDict({"transitions": _batch()["transitions"].reshape(-1), "context": torch.zeros(24, 6)}, []))
