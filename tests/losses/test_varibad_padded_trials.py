"""The variBAD ELBO on padded trials of different lengths (a robot that falls ends its trial early): a mask
(``("collector", "mask")``, as TorchRL's ``split_trajectories`` writes it) marks each trial's steps, and the
loss is that of each trial alone."""
import pytest
import torch
from tensordict import TensorDict

from brl_torchrl.losses import VariBADLoss
from brl_torchrl.modules import RewardRegressionDecoder, StateTransitionDecoder, TrajectoryEncoder

MASK = ("collector", "mask")


def _loss(**kw):
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=3, action_dim=2, latent_dim=4, hidden_size=16, discrete_actions=False)
    rdec = RewardRegressionDecoder(4, 3, 2, (8,), input_state=True, input_action=True, discrete_actions=False)
    sdec = StateTransitionDecoder(4, 3, 2, (8,), discrete_actions=False)
    return VariBADLoss(enc, reward_decoder=rdec, state_decoder=sdec, kl_weight=0.5, **kw)


def _trial(T, seed):
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(T + 1, 3, generator=g)
    return TensorDict({"observation": s[:-1], "action": torch.rand(T, 2, generator=g) * 2 - 1,
                       ("next", "reward"): torch.randn(T, 1, generator=g),
                       ("next", "final_observation"): s[1:]}, [T])


def _padded(trials, T, garbage_seed=0):
    """The trials stacked into ``[B, T]``, each padded after its last step with random values (a real
    buffer would hold zeros or the next trial's start: the loss must not read them)."""
    g = torch.Generator().manual_seed(garbage_seed)
    rows = []
    for tr in trials:
        pad = tr[:1].expand(T - tr.shape[0]).clone().apply(lambda x: 100 * torch.randn(x.shape, generator=g))
        row = torch.cat([tr, pad]) if pad.shape[0] else tr.clone()
        row.set(MASK, torch.arange(T) < tr.shape[0])
        rows.append(row)
    return torch.stack(rows)


@pytest.fixture
def no_noise(monkeypatch):
    """``m_t = μ_t``: the loss's reparameterised draw without its noise, so that a trial decoded alone and
    the same trial inside a padded batch see the same latents."""
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)


@pytest.mark.parametrize("kw", [{}, {"kl_to": "prior"}, {"average_terms": True}, {"decode_only_past": True},
                                {"kl_trials": "sum"}])
def test_a_padded_batch_gives_the_mean_of_each_trials_own_loss(no_noise, kw):
    lengths, T = (7, 3, 10), 10
    trials = [_trial(n, seed) for seed, n in enumerate(lengths)]
    loss = _loss(**kw)
    out = loss(_padded(trials, T))
    alone = [loss(tr.unsqueeze(0)) for tr in trials]
    for key in ("loss_reward", "loss_state", "kl"):
        want = sum(a[key] for a in alone) / len(trials)
        assert out[key].item() == pytest.approx(want.item(), rel=1e-5), key
    kl = sum(a["loss_kl"] for a in alone) / (1 if kw.get("kl_trials") == "sum" else len(trials))
    assert out["loss_kl"].item() == pytest.approx(kl.item(), rel=1e-5)


@pytest.mark.parametrize("rescale", [True, False])
def test_subsampled_terms_are_drawn_within_each_trial(rescale):
    """With subsampling the loss reads no padded step: the same trials padded with other values give the
    same loss under the same seed, also for a trial shorter than the subsample (drawn with replacement, as
    the variBAD reference does)."""
    lengths, T = (12, 2, 9), 12
    trials = [_trial(n, seed) for seed, n in enumerate(lengths)]
    loss = _loss(elbo_subsample=5, decode_subsample=4, rescale_subsamples=rescale)
    outs = []
    for garbage in (0, 1):
        torch.manual_seed(3)
        outs.append(loss(_padded(trials, T, garbage)))
    for key in ("loss_reward", "loss_state", "loss_kl", "kl"):
        assert torch.isfinite(outs[0][key]) and outs[0][key].item() == pytest.approx(outs[1][key].item()), key


def test_a_mask_that_is_not_a_prefix_of_the_trial_is_refused():
    trials = [_trial(5, 0), _trial(3, 1)]
    td = _padded(trials, 5)
    loss = _loss()
    holes = td.clone()
    holes[MASK][0, 2] = False
    with pytest.raises(ValueError, match=r"collector.*mask.*trial 0.*first steps"):
        loss(holes)
    empty = td.clone()
    empty[MASK][1] = False
    with pytest.raises(ValueError, match=r"mask.*trial 1.*no step"):
        loss(empty)
    wrong = td.clone()
    wrong.set(MASK, torch.ones(2, 5, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"mask.*shape"):
        loss(wrong)
