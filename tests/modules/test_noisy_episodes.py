"""NoisyFirstEpisodes: ε-random actions in the first episodes of a share of the sub-envs, and the mask."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical

from brl_torchrl.modules import NoisyFirstEpisodes


def _td(n, episode, action):
    return TensorDict({"action": action, "episode": episode}, [n])


def test_the_mask_is_false_exactly_on_the_noisy_rows_first_episodes():
    """Rows below round(fraction * B) in an episode below ``episodes`` are masked out (whatever was drawn);
    with epsilon 0 the actions are the policy's."""
    n = 8
    episode = torch.tensor([0, 1, 2, 0, 1, 0, 0, 3])
    action = torch.arange(n) % 5
    out = NoisyFirstEpisodes(Categorical(5), fraction=0.5, epsilon=0.0, episodes=2)(_td(n, episode, action))
    assert out["policy_sample"].tolist() == [False, False, True, False, True, True, True, True]
    assert torch.equal(out["action"], action)


def test_noisy_steps_draw_uniform_actions_with_probability_epsilon():
    """With epsilon 0.3 about 30 % of the noisy steps change to a uniform action (so 0.3 · 4/5 of them
    differ from the policy's 0), each of the 5 actions about equally often; the other rows never change."""
    torch.manual_seed(0)
    n = 40_000
    noise = NoisyFirstEpisodes(Categorical(5), fraction=0.5, epsilon=0.3)
    out = noise(_td(n, torch.zeros(n, dtype=torch.long), torch.zeros(n, dtype=torch.long)))
    noisy, clean = out["action"][: n // 2], out["action"][n // 2:]
    assert torch.all(clean == 0)
    assert (noisy != 0).float().mean().item() == pytest.approx(0.3 * 0.8, abs=0.01)
    counts = torch.bincount(noisy[noisy != 0], minlength=5)[1:].float() / (n // 2)
    assert counts.tolist() == pytest.approx([0.3 / 5] * 4, abs=0.006)


def test_continuous_actions_are_drawn_within_the_bounds():
    torch.manual_seed(1)
    spec = Bounded(-0.1, 0.1, shape=(2,))
    n = 1000
    noise = NoisyFirstEpisodes(spec, fraction=1.0, epsilon=1.0)
    out = noise(_td(n, torch.zeros(n, 1, dtype=torch.long), torch.full((n, 2), 5.0)))
    assert out["action"].shape == (n, 2) and out["action"].abs().max() <= 0.1
    assert out["action"].std(0).min() > 0.05  # uniform on [-0.1, 0.1]: std 0.0577
    assert not out["policy_sample"].any()


@pytest.mark.parametrize(("kwargs", "message"), [(dict(fraction=1.5, epsilon=0.5), "fraction=1.5"),
                                                 (dict(fraction=0.5, epsilon=-0.1), "epsilon=-0.1"),
                                                 (dict(fraction=0.5, epsilon=0.5, episodes=0), "episodes=0")])
def test_bad_options_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NoisyFirstEpisodes(Categorical(5), **kwargs)
