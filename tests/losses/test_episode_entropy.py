"""EpisodeEntropyPPOLoss: the entropy bonus weighted per inner episode, everything else ClipPPOLoss's."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss

from brl_torchrl.losses import EpisodeEntropyPPOLoss


def _nets(seed=0):
    """A categorical actor on one linear layer (returned too), and a linear critic."""
    torch.manual_seed(seed)
    linear = torch.nn.Linear(3, 4)
    net = TensorDictModule(linear, in_keys=["observation"], out_keys=["logits"])
    actor = ProbabilisticActor(net, in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                               return_log_prob=True)
    return actor, ValueOperator(torch.nn.Linear(3, 1), in_keys=["observation"]), linear


def _batch(n=12, seed=1):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(n, 3, generator=g),
                       "action": torch.randint(4, (n,), generator=g),
                       "action_log_prob": -torch.rand(n, generator=g), "advantage": torch.randn(n, 1, generator=g),
                       "value_target": torch.randn(n, 1, generator=g),
                       "episode": torch.arange(n) % 4}, [n])


def test_one_coefficient_is_clip_ppo_with_that_entropy_coefficient():
    actor, critic, linear = _nets()
    ours = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[0.03], clip_epsilon=0.1, normalize_advantage=True)
    ref = ClipPPOLoss(actor, critic, entropy_coeff=0.03, clip_epsilon=0.1, normalize_advantage=True)
    a, b = ours(_batch()), ref(_batch())
    for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_the_entropy_term_weights_each_sample_by_its_episodes_coefficient():
    """loss_entropy = -mean_i c[e_i] H(pi(.|s_i)), the categorical's exact entropy; episodes 2 and 3 take the
    list's last coefficient; the objective and the critic's loss do not change."""
    actor, critic, linear = _nets()
    td = _batch()
    loss = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[0.5, 0.02])
    out = loss(td.clone())
    logits = linear(td["observation"])
    entropy = torch.distributions.Categorical(logits=logits).entropy()
    weight = torch.where(td["episode"] == 0, 0.5, 0.02)
    torch.testing.assert_close(out["loss_entropy"], -(weight * entropy).mean().detach(), rtol=1e-6, atol=1e-7)
    ref = ClipPPOLoss(actor, critic, entropy_coeff=0.5)(td.clone())
    torch.testing.assert_close(out["loss_objective"], ref["loss_objective"], rtol=0, atol=0)
    torch.testing.assert_close(out["loss_critic"], ref["loss_critic"], rtol=0, atol=0)


def test_the_gradient_of_the_entropy_term_follows_the_weights():
    """With weight 0 on every episode but the first, the later samples add no entropy gradient."""
    actor, critic, linear = _nets()
    td = _batch()
    first = td[td["episode"] == 0]
    loss = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[1.0, 0.0])
    loss(td.clone())["loss_entropy"].backward()
    grad = linear.weight.grad.clone()
    assert grad.abs().sum() > 0
    actor.zero_grad()
    only_first = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[1.0])
    (only_first(first.clone())["loss_entropy"] * first.numel() / td.numel()).backward()
    torch.testing.assert_close(linear.weight.grad, grad, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize(("coeffs", "message"), [([], "one or more coefficients"), ([0.1, -0.01], "each >= 0"),
                                                 ([float("nan")], "each >= 0")])
def test_bad_coefficients_are_refused(coeffs, message):
    actor, critic, linear = _nets()
    with pytest.raises(ValueError, match=message):
        EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=coeffs)


def test_set_entropy_coeffs_replaces_the_coefficients_in_place():
    """A schedule's new coefficients weight the next forward exactly as if built with them; a list of
    another length, or a negative coefficient, is refused and leaves the old ones."""
    actor, critic, linear = _nets()
    loss = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[0.5, 0.02])
    buffer = loss.episode_entropy_coeffs
    loss.set_entropy_coeffs([0.2, 0.1])
    assert loss.episode_entropy_coeffs is buffer and buffer.tolist() == pytest.approx([0.2, 0.1])
    built = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[0.2, 0.1])
    torch.testing.assert_close(loss(_batch())["loss_entropy"], built(_batch())["loss_entropy"], rtol=0, atol=0)
    for bad, message in (([0.1], "2 coefficients"), ([0.1, -1.0], "each >= 0")):
        with pytest.raises(ValueError, match=message):
            loss.set_entropy_coeffs(bad)
    assert buffer.tolist() == pytest.approx([0.2, 0.1])


def test_samples_without_an_episode_index_are_refused():
    actor, critic, linear = _nets()
    loss = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[0.1, 0.01])
    with pytest.raises(KeyError, match="no 'episode' entry"):
        loss(_batch().exclude("episode"))
