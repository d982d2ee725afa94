"""Belief transforms on stored data: ``forward`` on trajectories ``[*B, T]`` reproduces the online
beliefs (trial starts from ``is_init`` or the previous step's done), also as replay-buffer transforms."""
import pytest
import torch
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, GymEnv, InitTracker, TransformedEnv

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import bernoulli_bandit, chain, varibad_gridworld
from brl_torchrl.beliefs import DirichletBelief, ExplorationBonus, GoalPosterior
from brl_torchrl.transforms import TrialEnv, segment_cumsum, trial_starts

BELIEF_KEYS = ("transition_counts", "reward_stats", "transition_mean", "belief")


def _strip(td, keys):
    return td.exclude(*keys, *[("next", k) for k in keys])


def _assert_equal(got, want, keys):
    for key in keys:
        for k in (key, ("next", key)):
            if k in want.keys(True):
                assert torch.equal(got[k], want[k]), k


@pytest.mark.parametrize("reward_model", ["beta", "normal_gamma"])
def test_dirichlet_with_rewards_and_dense_outputs_equals_online(reward_model):
    prior = bernoulli_bandit(3) if reward_model == "beta" else chain()  # Beta statistics need rewards in [0, 1]
    kw = dict(reward_model=reward_model, outputs=("counts", "mean", "features"))
    env = TransformedEnv(TabularBAMDPEnv(prior, 3, episodes_per_trial=2, horizon=4, seed=0),
                         DirichletBelief.from_prior(prior, **kw))
    torch.manual_seed(0)
    online = env.rollout(21, break_when_any_done=False)
    assert bool(online["next", "done"].any())
    got = DirichletBelief.from_prior(prior, **kw)(_strip(online, BELIEF_KEYS))
    _assert_equal(got, online, BELIEF_KEYS)


def test_trial_starts_from_is_init_and_previous_done():
    env = TransformedEnv(TabularBAMDPEnv(chain(), 2, episodes_per_trial=1, horizon=3, seed=0),
                         Compose(InitTracker(), DirichletBelief(5, 2)))
    online = env.rollout(8, break_when_any_done=False)
    starts = trial_starts(online)
    assert torch.equal(starts, online["is_init"].squeeze(-1))
    assert torch.equal(trial_starts(online.exclude("is_init")), starts)
    got = DirichletBelief(5, 2)(_strip(online, BELIEF_KEYS))
    _assert_equal(got, online, BELIEF_KEYS)


def test_segment_cumsum_restarts_at_trial_starts():
    delta = torch.ones(1, 6, 2)
    start = torch.tensor([[True, False, False, True, False, False]])
    before, after = segment_cumsum(delta, start)
    assert before[0, :, 0].tolist() == [0, 1, 2, 0, 1, 2] and after[0, :, 0].tolist() == [1, 2, 3, 1, 2, 3]


def test_frozen_lake_trials_relabelled_from_a_replay_buffer():
    online_belief = DirichletBelief(reward_model="beta")
    env = TransformedEnv(TrialEnv(GymEnv("FrozenLake-v1"), 3),
                         Compose(online_belief, ExplorationBonus(0.5, belief=online_belief)))
    env.set_seed(0)
    online = env.rollout(120, break_when_any_done=False)
    data = _strip(online, BELIEF_KEYS)
    data["next", "reward"] = data["next", "extrinsic_reward"]
    data = data.exclude(("next", "extrinsic_reward"))
    rb = ReplayBuffer(storage=LazyTensorStorage(2), batch_size=1)
    belief = DirichletBelief(16, 4, reward_model="beta")
    rb.append_transform(belief)
    rb.append_transform(ExplorationBonus(0.5, belief=belief))
    rb.extend(data.unsqueeze(0))  # one stored trajectory of 120 steps
    sample = rb.sample()[0]
    _assert_equal(sample, online, BELIEF_KEYS + ("extrinsic_reward",))
    assert torch.equal(sample["next", "reward"], online["next", "reward"])
    # relabelling is idempotent: the bonus is added to the stored extrinsic reward
    again = Compose(DirichletBelief(16, 4, reward_model="beta"))(sample.clone())
    again = ExplorationBonus(0.5, belief=belief)(again)
    assert torch.equal(again["next", "reward"], online["next", "reward"])


def test_goal_posterior_reads_coordinates_without_an_env():
    prior = varibad_gridworld()
    env = TransformedEnv(TabularBAMDPEnv(prior, 4, episodes_per_trial=2, horizon=6, tasks="prior",
                                         observation_mode="coords", seed=0), GoalPosterior(prior))
    online = env.rollout(30, break_when_any_done=False)
    got = GoalPosterior(prior)(_strip(online, ["goal_posterior"]))
    _assert_equal(got, online, ["goal_posterior"])


def test_forward_needs_sizes_without_an_env():
    with pytest.raises(RuntimeError, match="num_states"):
        DirichletBelief()(TabularBAMDPEnv(chain(), 1, horizon=3, seed=0).rollout(2))
    with pytest.raises(RuntimeError, match="num_states"):
        ExplorationBonus(1.0)(TabularBAMDPEnv(chain(), 1, horizon=3, seed=0).rollout(2))


def test_slices_of_a_slice_sampler_each_start_a_trial():
    """TorchRL's SliceSampler returns its slices as one flat batch and the buffer's transform runs before the
    sampler marks their ends: each slice must start its own trial (a slice of another trajectory, or a
    non-contiguous one of the same, does not continue the previous slice's belief)."""
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer

    from brl_torchrl.transforms import RL2Inputs

    env = TabularBAMDPEnv(chain(prior="full"), 3, episodes_per_trial=1, horizon=20, tasks="prior", seed=0)
    col = Collector(env, None, frames_per_batch=3 * 40, total_frames=3 * 40, auto_register_policy_transforms=False)
    data = next(iter(col))
    col.shutdown()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000, ndim=2), batch_size=15,
                                sampler=SliceSampler(slice_len=5, traj_key=("collector", "traj_ids")))
    rb.append_transform(DirichletBelief(5, 2))
    rb.append_transform(RL2Inputs(num_actions=2))
    rb.extend(data)
    torch.manual_seed(0)
    for _ in range(5):
        s = rb.sample()
        totals = s["transition_counts"].sum((-1, -2)).reshape(3, 5)
        assert torch.equal(totals, torch.arange(5.0).expand(3, 5)), totals
        first = s["prev_action"].reshape(3, 5, -1)[:, 0]
        assert (first == 0).all()
