import pytest
import torch
from tensordict import TensorDict
from torch.distributions import Normal, kl_divergence

from brl_torchrl.losses import VariBADLoss, gaussian_kl
from brl_torchrl.modules import (
    MultiHeadBernoulliRewardDecoder,
    RewardRegressionDecoder,
    StateTransitionDecoder,
    TaskDecoder,
    TrajectoryEncoder,
    grid_cell_index,
)


def _batch(B=3, T=5, seed=0):
    """Hand-made gridworld trials: random moves on a 5×5 grid, reward +1 on cell (2, 3)."""
    g = torch.Generator().manual_seed(seed)
    pos = torch.randint(0, 5, (B, T + 1, 2), generator=g).float()
    pos[:, 2] = torch.tensor([2.0, 3.0])  # everyone reaches the goal at step 1
    reward = torch.where((pos[:, 1:] == torch.tensor([2.0, 3.0])).all(-1, keepdim=True), 1.0, -0.1)
    return TensorDict({
        "observation": pos[:, :-1], "action": torch.randint(5, (B, T), generator=g),
        "task": torch.full((B, T, 1), 13.0),
        ("next", "reward"): reward, ("next", "final_observation"): pos[:, 1:],
    }, [B, T])


def _loss(**kw):
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=4, hidden_size=16)
    dec = MultiHeadBernoulliRewardDecoder(4, 25, (16,), cell_index=grid_cell_index(5))
    return VariBADLoss(enc, reward_decoder=dec, **kw)


def test_gaussian_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(1)
    mq, lq, mp, lp = (torch.randn(7, 5, generator=g) for _ in range(4))
    ref = kl_divergence(Normal(mq, (0.5 * lq).exp()), Normal(mp, (0.5 * lp).exp())).sum(-1)
    assert torch.allclose(gaussian_kl(mq, lq, mp, lp), ref, atol=1e-5)
    assert torch.allclose(gaussian_kl(mq, lq, mq, lq), torch.zeros(7), atol=1e-6)


def _closed_form_kl(mq, lq, mp, lp):
    return 0.5 * (lp - lq + (lq.exp() + (mq - mp).pow(2)) / lp.exp() - 1).sum(-1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gaussian_kl_equals_the_closed_form_and_passes_gradients(seed):
    g = torch.Generator().manual_seed(seed)
    shape = (4, 6, 5)
    mq, mp = (3 * torch.randn(shape, generator=g, dtype=torch.float64) for _ in range(2))
    lq, lp = (4 * torch.rand(shape, generator=g, dtype=torch.float64) - 2 for _ in range(2))  # logvar ∈ [−2, 2]
    args = [x.clone().requires_grad_() for x in (mq, lq, mp, lp)]
    ref_args = [x.clone().requires_grad_() for x in (mq, lq, mp, lp)]
    kl, ref = gaussian_kl(*args), _closed_form_kl(*ref_args)
    assert kl.shape == (4, 6)
    assert torch.allclose(kl, ref, rtol=1e-10, atol=1e-10)
    # float32, as in training
    kl32 = gaussian_kl(*(x.float() for x in (mq, lq, mp, lp)))
    assert torch.allclose(kl32, ref.detach().float(), rtol=1e-5, atol=1e-5)
    # gradients flow to all four inputs and agree with the closed form's
    w = torch.randn(4, 6, generator=g, dtype=torch.float64)
    grads = torch.autograd.grad((kl * w).sum(), args)
    ref_grads = torch.autograd.grad((ref * w).sum(), ref_args)
    for a, b in zip(grads, ref_grads, strict=True):
        assert torch.isfinite(a).all() and a.abs().sum() > 0
        assert torch.allclose(a, b, rtol=1e-9, atol=1e-9)
    # broadcasting against a standard-normal prior, as with kl_to="prior"
    z = torch.zeros(shape, dtype=torch.float64)
    assert torch.allclose(gaussian_kl(mq, lq, z, z), _closed_form_kl(mq, lq, z, z), rtol=1e-10, atol=1e-10)


def test_the_kl_loss_term_trains_the_encoder():
    loss = _loss(kl_weight=1.0)
    out = loss(_batch())
    out["loss_kl"].backward()
    grads = [p.grad for p in loss.encoder.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert loss.encoder.fc_logvar.weight.grad.abs().sum() > 0
    assert loss.encoder.gru.weight_hh_l0.grad.abs().sum() > 0


def test_kl_to_previous_posterior_is_the_closed_form_chain():
    loss = _loss(kl_weight=0.5)
    td = _batch()
    mean, logvar = loss.posteriors(td)
    assert mean.shape == (3, 6, 4) and logvar.shape == (3, 6, 4)
    q = Normal(mean, (0.5 * logvar).exp())
    prev = Normal(torch.cat([torch.zeros_like(mean[:, :1]), mean[:, :-1]], 1),
                  torch.cat([torch.ones_like(mean[:, :1]), (0.5 * logvar[:, :-1]).exp()], 1))
    expected = kl_divergence(q, prev).sum(-1).sum(-1).mean()
    out = loss(td)
    assert torch.allclose(out["kl"], expected, atol=1e-5)
    assert torch.allclose(out["loss_kl"], 0.5 * expected, atol=1e-5)
    prior_out = _loss(kl_to="prior")(td)
    mean, logvar = loss.posteriors(td)
    to_prior = kl_divergence(Normal(mean, (0.5 * logvar).exp()), Normal(0.0, 1.0)).sum(-1).sum(-1).mean()
    assert torch.allclose(prior_out["kl"], to_prior, atol=1e-5)


def test_reward_term_decodes_every_timestep_from_every_posterior():
    loss = _loss()
    td = _batch()
    B, T = td.shape
    torch.manual_seed(5)
    out = loss(td)
    # Recompute by hand with the same noise: Σ_t Σ_j BCE(logit_t[cell_j], [r_j = 1]), mean over trials.
    torch.manual_seed(5)
    mean, logvar = loss.posteriors(td)
    z = mean + (0.5 * logvar).exp() * torch.randn_like(mean)
    logits = loss.reward_decoder(z)  # [B, T+1, 25]
    pos = td["next", "final_observation"].long()
    cells = pos[..., 0] * 5 + pos[..., 1]
    target = (td["next", "reward"].squeeze(-1) == 1).float()
    total = 0.0
    for b in range(B):
        for t in range(T + 1):
            for j in range(T):
                total = total + torch.nn.functional.binary_cross_entropy_with_logits(
                    logits[b, t, cells[b, j]], target[b, j])
    assert torch.allclose(out["loss_reward"], total / B, rtol=1e-5)
    assert out["loss_reward"] > 0 and out["loss_kl"] >= 0
    assert set(out.keys()) == {"loss_reward", "loss_kl", "kl"}


def test_every_decoder_and_the_subsampling_options():
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=4, hidden_size=16, action_embedding=4)
    loss = VariBADLoss(enc, reward_decoder=RewardRegressionDecoder(4, 2, 5, (8,), input_action=True),
                       state_decoder=StateTransitionDecoder(4, 2, 5, (8,)),
                       task_decoder=TaskDecoder(4, num_tasks=25),
                       elbo_subsample=3, decode_subsample=2)
    out = loss(_batch(T=7))
    for key in ("loss_reward", "loss_state", "loss_task", "loss_kl"):
        assert out[key].shape == () and torch.isfinite(out[key]) and out[key] >= 0, key
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    total.backward()
    assert all(p.grad is not None for p in enc.parameters())
    past = _loss(decode_only_past=True)(_batch())
    full = _loss()(_batch())
    assert past["loss_reward"] < full["loss_reward"]  # fewer (j < t) terms


def _constant_regression_loss(**kw):
    """An encoder and a regression decoder with all weights zero: every decode predicts 0, so each
    squared error is r² = 0.25, every posterior is N(0, I) (KL 0 to the prior and to each other)."""
    enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=3, hidden_size=8)
    dec = RewardRegressionDecoder(3, 2, 5, (4,))
    for p in list(enc.parameters()) + list(dec.parameters()):
        torch.nn.init.zeros_(p)
    return VariBADLoss(enc, reward_decoder=dec, kl_weight=1.0, **kw)


def test_subsampled_sums_rescaled_or_as_drawn():
    """T = 9 steps, 10 posteriors, 4 of them x 3 decodes drawn. Rescaled (the default): the sums estimate
    the full ones, 10 x 9 x 0.25 = 22.5; ``rescale_subsamples=False`` (the variBAD reference's
    subsampling): the sum over the drawn terms only, 4 x 3 x 0.25 = 3.0; the KL likewise."""
    B, T = 2, 9
    td = TensorDict({"observation": torch.zeros(B, T, 2), "action": torch.zeros(B, T, dtype=torch.long),
                     ("next", "reward"): torch.full((B, T, 1), 0.5),
                     ("next", "final_observation"): torch.zeros(B, T, 2)}, [B, T])
    full = _constant_regression_loss()(td)
    rescaled = _constant_regression_loss(elbo_subsample=4, decode_subsample=3)(td)
    drawn = _constant_regression_loss(elbo_subsample=4, decode_subsample=3, rescale_subsamples=False)(td)
    assert full["loss_reward"].item() == pytest.approx(22.5)
    assert rescaled["loss_reward"].item() == pytest.approx(22.5)
    assert drawn["loss_reward"].item() == pytest.approx(3.0)
    # the KL: q_0 = N(0, I) is the prior, and every q_t equals q_{t-1}: 0 either way
    assert drawn["loss_kl"].item() == pytest.approx(0.0) and rescaled["loss_kl"].item() == pytest.approx(0.0)


def test_subsampled_sums_of_a_short_trial_rescaled_to_its_own_length():
    """Trials of 9 and 3 steps in a batch of 9: in full, (9 + 1) x 9 x 0.25 = 22.5 and 4 x 3 x 0.25 = 3.0,
    mean 12.75. Rescaled subsamples (4 posteriors x 2 decodes drawn) estimate each trial's own full sum, here
    exactly (every term is 0.25); as drawn, each trial sums its 4 x 2 drawn terms: 2.0."""
    B, T = 2, 9
    td = TensorDict({"observation": torch.zeros(B, T, 2), "action": torch.zeros(B, T, dtype=torch.long),
                     ("next", "reward"): torch.full((B, T, 1), 0.5),
                     ("next", "final_observation"): torch.zeros(B, T, 2),
                     ("collector", "mask"): torch.arange(T).expand(B, T) < torch.tensor([[9], [3]])}, [B, T])
    td["next", "reward"][1, 3:] = 1e3  # padding: never read
    assert _constant_regression_loss()(td)["loss_reward"].item() == pytest.approx(12.75)
    rescaled = _constant_regression_loss(elbo_subsample=4, decode_subsample=2)(td)
    assert rescaled["loss_reward"].item() == pytest.approx(12.75)
    drawn = _constant_regression_loss(elbo_subsample=4, decode_subsample=2, rescale_subsamples=False)(td)
    assert drawn["loss_reward"].item() == pytest.approx(2.0)


def test_unrescaled_kl_sums_the_drawn_elbo_terms_only():
    """With a posterior head biased to mean 1 (KL(q_0 || N(0, I)) = 0.5 x latent 3 = 1.5, later terms 0
    with kl_to="previous"; with kl_to="prior" each of the 10 terms is 1.5): the KL summed over all 10
    terms (15.0) when rescaled, over the 4 drawn ones (6.0) when not."""
    B, T = 2, 9
    td = TensorDict({"observation": torch.zeros(B, T, 2), "action": torch.zeros(B, T, dtype=torch.long),
                     ("next", "reward"): torch.zeros(B, T, 1),
                     ("next", "final_observation"): torch.zeros(B, T, 2)}, [B, T])
    out = {}
    for rescale in (True, False):
        loss = _constant_regression_loss(elbo_subsample=4, decode_subsample=3, kl_to="prior",
                                         rescale_subsamples=rescale)
        torch.nn.init.ones_(loss.encoder.fc_mean.bias)
        out[rescale] = loss(td)
    assert out[True]["loss_kl"].item() == pytest.approx(15.0)
    assert out[False]["loss_kl"].item() == pytest.approx(6.0)
    assert out[False]["kl"].item() == pytest.approx(15.0)  # the logged KL is the full one either way


def test_kl_summed_over_the_trials_of_the_batch_as_the_reference():
    """Posterior head biased to mean 1, ``kl_to="prior"``: each trial's KL is 10 terms x 1.5 = 15.0 and its
    reward error 10 posteriors x 9 decodes x 0.25 = 22.5. ``kl_trials="mean"`` (the default) averages both
    over the B = 3 trials; ``"sum"`` (the variBAD reference's reduction) sums the KL over them, 45.0, and
    still averages the decodes, 22.5. The logged ``kl`` is the per-trial mean either way."""
    B, T = 3, 9
    td = TensorDict({"observation": torch.zeros(B, T, 2), "action": torch.zeros(B, T, dtype=torch.long),
                     ("next", "reward"): torch.full((B, T, 1), 0.5),
                     ("next", "final_observation"): torch.zeros(B, T, 2)}, [B, T])
    out = {}
    for trials in ("mean", "sum"):
        loss = _constant_regression_loss(kl_to="prior", kl_trials=trials)
        torch.nn.init.ones_(loss.encoder.fc_mean.bias)
        out[trials] = loss(td)
    assert out["mean"]["loss_kl"].item() == pytest.approx(15.0)
    assert out["sum"]["loss_kl"].item() == pytest.approx(45.0)
    for trials in ("mean", "sum"):
        assert out[trials]["loss_reward"].item() == pytest.approx(22.5)
        assert out[trials]["kl"].item() == pytest.approx(15.0)
    with pytest.raises(ValueError, match="kl_trials must be one of"):
        _constant_regression_loss(kl_trials="max")


def test_bad_arguments():
    enc = TrajectoryEncoder(2, 5)
    with pytest.raises(ValueError, match="at least one decoder"):
        VariBADLoss(enc)
    dec = MultiHeadBernoulliRewardDecoder(5, 25)
    with pytest.raises(ValueError, match="kl_to"):
        VariBADLoss(enc, reward_decoder=dec, kl_to="next")
    with pytest.raises(ValueError, match="elbo_subsample"):
        VariBADLoss(enc, reward_decoder=dec, elbo_subsample=0)
    with pytest.raises(ValueError, match=r"\[B, T\]"):
        VariBADLoss(enc, reward_decoder=dec)(_batch().reshape(-1))


def test_truncated_backpropagation_keeps_the_values_and_cuts_the_gradient():
    """tbptt=k: the same hidden states, but the last posterior's gradient reaches only the last k inputs."""
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=3, action_dim=2, latent_dim=2, hidden_size=8, action_embedding=4,
                            discrete_actions=False)
    B, T, k = 2, 10, 4
    action = torch.randn(B, T, 2, requires_grad=True)
    reward, obs = torch.randn(B, T, 1), torch.randn(B, T, 3)
    full = enc(action, reward, obs)
    cut = enc(action, reward, obs, tbptt=k)
    assert torch.allclose(full, cut)
    (grad,) = torch.autograd.grad(cut[:, -1].sum(), action)
    reach = grad.abs().sum((0, 2)) > 0
    # chunks [0,4), [4,8), [8,10): h_10 sees the inputs of its own chunk only
    assert reach.tolist() == [False] * 8 + [True] * 2
    (grad_full,) = torch.autograd.grad(full[:, -1].sum(), action)
    assert bool((grad_full.abs().sum((0, 2)) > 0).all())
    with pytest.raises(ValueError, match="tbptt"):
        enc(action, reward, obs, tbptt=0)
    with pytest.raises(ValueError, match="tbptt"):
        VariBADLoss(enc, reward_decoder=RewardRegressionDecoder(2, 3, 2, discrete_actions=False), tbptt=0)
