"""Tabular TD losses and passive RL against exact values."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.modules import EGreedyModule, QValueActor

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain, russell_norvig
from brl_torchrl.losses import ExpectedSARSALoss, QLearningLoss, SARSALoss, TD0Loss, add_next_actions
from brl_torchrl.modules import BoltzmannActionSelector, TabularQFunction, TabularValueFunction
from brl_torchrl.passive import PassiveADP, direct_utility_estimation
from brl_torchrl.planning import policy_evaluation, value_iteration


def _batch(s, a, r, s2, term=False, a2=None):
    n = len(s)
    td = TensorDict({
        "observation": torch.tensor(s), "action": torch.tensor(a),
        "next": {"observation": torch.tensor(s2), "reward": torch.tensor(r, dtype=torch.float32).view(n, 1),
                 "terminated": torch.full((n, 1), term)},
    }, [n])
    if a2 is not None:
        td["next", "action"] = torch.tensor(a2)
    return td


def test_one_sgd_step_is_the_tabular_update():
    q = TabularQFunction(3, 2)
    with torch.no_grad():
        q.table.copy_(torch.tensor([[1.0, 2.0], [3.0, 5.0], [0.0, 0.0]]))
    alpha, gamma = 0.5, 0.9
    opt = torch.optim.SGD(q.parameters(), lr=alpha)
    td = _batch([0], [1], [1.0], [1])
    QLearningLoss(q, gamma)(td)["loss_td"].backward()
    opt.step()
    # Q(0,1) <- 2 + 0.5 (1 + 0.9 * 5 - 2) = 3.75
    assert q.table[0, 1].item() == pytest.approx(3.75)
    assert q.table[0, 0].item() == 1.0 and q.table[1].tolist() == [3.0, 5.0]


def test_sarsa_expected_sarsa_and_terminal_targets():
    q = TabularQFunction(2, 2)
    with torch.no_grad():
        q.table.copy_(torch.tensor([[0.0, 0.0], [1.0, 3.0]]))
    sarsa = SARSALoss(q, 1.0, reduction="none")
    out = sarsa(_batch([0], [0], [0.0], [1], a2=[0]))
    assert out["td_error"].item() == pytest.approx(1.0)  # target 0 + Q(1, 0) = 1
    exp = ExpectedSARSALoss(q, 1.0, epsilon=0.5)
    # π(·|1) = (0.25, 0.75): target = 0.25 * 1 + 0.75 * 3 = 2.5
    assert exp(_batch([0], [0], [0.0], [1]))["td_error"].item() == pytest.approx(2.5)
    soft = ExpectedSARSALoss(q, 1.0, temperature=1.0)
    w = torch.softmax(torch.tensor([1.0, 3.0]), -1)
    expected = (w * torch.tensor([1.0, 3.0])).sum().item()
    assert soft(_batch([0], [0], [0.0], [1]))["td_error"].item() == pytest.approx(expected, rel=1e-5)
    # terminated: no bootstrapping
    assert QLearningLoss(q, 1.0)(_batch([0], [0], [2.0], [1], term=True))["td_error"].item() == pytest.approx(2.0)


def test_q_learning_through_a_collector_learns_the_chain_policy():
    torch.manual_seed(0)
    env = TabularBAMDPEnv(chain(), 64, seed=0)
    q = TabularQFunction(5, 2)
    actor = QValueActor(q, in_keys=["observation"], spec=env.action_spec_unbatched)
    explore = TensorDictSequential(actor, EGreedyModule(env.action_spec_unbatched, eps_init=0.3, eps_end=0.3))
    loss = QLearningLoss(q, gamma=0.95)
    opt = torch.optim.SGD(q.parameters(), lr=0.1)  # one tabular step of size α per (s, a) in the batch
    col = Collector(env, explore, frames_per_batch=64 * 4, total_frames=64 * 4 * 600,
                    auto_register_policy_transforms=False)
    for batch in col:
        opt.zero_grad()
        loss(batch.reshape(-1))["loss_td"].backward()
        opt.step()
    col.shutdown()
    assert q.table.argmax(-1).tolist() == [0, 0, 0, 0, 0]
    v_star = value_iteration(chain().true_mdp(discount=0.95), stop="sup", epsilon=1e-8).values
    assert q.table.max(-1).values[0].item() == pytest.approx(v_star[0].item(), rel=0.15)


def test_td0_converges_to_the_policy_value():
    prior = russell_norvig()
    mdp = prior.true_mdp()
    pi = value_iteration(mdp, stop="sup", epsilon=1e-10).policy
    exact = policy_evaluation(mdp, pi)
    env = TabularBAMDPEnv(prior, 256, horizon=None, episodes_per_trial=10**6, seed=0)
    table = pi.clone()
    policy = TensorDictModule(lambda s: table[s], in_keys=["observation"], out_keys=["action"])
    v = TabularValueFunction(prior.num_states)
    loss = TD0Loss(v, gamma=1.0)
    opt = torch.optim.SGD(v.parameters(), lr=0.05)  # one step per visited state and batch
    td = env.reset()
    visits = torch.zeros(prior.num_states)
    for _ in range(1500):
        visits += torch.bincount(td["observation"], minlength=prior.num_states)
        td = env.step(policy(td))
        # the inner episode ended on entering a terminal state: no bootstrapping from the reset state
        step = td.select("observation", "action").set("next", td["next"].clone())
        step["next", "terminated"] = td["next", "inner_done"]
        step["next", "observation"] = td["next", "final_observation"]
        opt.zero_grad()
        loss(step)["loss_td"].backward()
        opt.step()
        td = env.step_mdp(td)
    often = (visits > 20000) & ~mdp.terminal  # states the optimal policy actually visits
    assert often.sum() >= 5
    err = (v.table[:, 0].detach().double() - exact)[often].abs().max().item()
    assert err < 0.05


def test_direct_utility_estimation_and_passive_adp_on_the_4x3_world():
    prior = russell_norvig()
    mdp = prior.true_mdp()
    pi = value_iteration(mdp, stop="sup", epsilon=1e-10).policy
    exact = policy_evaluation(mdp, pi)
    env = TabularBAMDPEnv(prior, 500, horizon=None, episodes_per_trial=10**6, seed=0)
    policy = TensorDictModule(lambda s: pi[s], in_keys=["observation"], out_keys=["action"])
    traj = env.rollout(60, policy, break_when_any_done=False)
    values, visits = direct_utility_estimation(traj, prior.num_states, gamma=1.0)
    start = prior.state_of[(1, 1)]
    assert visits[start] > 1000
    assert values[start].item() == pytest.approx(exact[start].item(), abs=0.02)
    adp = PassiveADP(prior.num_states, 4, gamma=1.0, terminal=prior.terminal)
    adp.update(traj)
    v = adp.values(pi)
    visited = (visits > 200) & ~prior.terminal
    assert (v - exact)[visited].abs().max().item() < 0.02


def test_boltzmann_selector_follows_the_softmax():
    from torchrl.data import Categorical

    g = torch.Generator().manual_seed(0)
    sel = BoltzmannActionSelector(Categorical(2), temperature=1.0, generator=g)
    td = TensorDict({"action_value": torch.tensor([0.0, 1.0]).expand(20000, 2)}, [20000])
    freq = sel(td)["action"].float().mean().item()
    assert freq == pytest.approx(torch.sigmoid(torch.tensor(1.0)).item(), abs=0.015)


def test_bad_loss_arguments():
    q = TabularQFunction(2, 2)
    with pytest.raises(ValueError, match="gamma must lie in"):
        QLearningLoss(q, 1.5)
    with pytest.raises(ValueError, match="exactly one of epsilon"):
        ExpectedSARSALoss(q, 0.9)
    with pytest.raises(TypeError, match="TabularQFunction"):
        QLearningLoss(torch.nn.Linear(2, 2), 0.9)
    with pytest.raises(ValueError, match="num_states must be a positive integer"):
        TabularQFunction(0, 2)


def test_add_next_actions_masks_the_unknown_steps():
    td = TensorDict({"action": torch.tensor([[0, 1, 1], [1, 0, 1]]),
                     "next": {"done": torch.tensor([[False, True, False], [False, False, False]]).unsqueeze(-1)}},
                    [2, 3])
    add_next_actions(td)
    assert td["next", "action"].tolist() == [[1, 1, 1], [0, 1, 1]]
    assert td["sarsa_mask"].tolist() == [[True, False, False], [True, True, False]]


# ---------------------------------------------------------------- silent wrong results, now right or refused
def test_integer_one_hot_observations_from_gymenv_are_read_through_the_spec():
    from torchrl.envs import GymEnv

    env = GymEnv("FrozenLake-v1")  # int64 OneHot observations
    spec = env.observation_spec["observation"]
    td = env.reset()
    obs = td["observation"]
    assert obs.dtype == torch.int64 and obs.shape == (16,)
    q = TabularQFunction(16, 4, observation_spec=spec)
    assert q(obs).shape == (4,)
    torch.testing.assert_close(q(obs), q.table[0])
    # without the spec an integer one-hot vector is ambiguous (16 indices or one state): refused
    with pytest.raises(ValueError, match="observation_spec"):
        TabularQFunction(16, 4)(obs)


def test_q_learning_loss_reads_one_hot_batches_with_the_same_rule_as_the_table():
    q = TabularQFunction(3, 2)
    loss = QLearningLoss(q, gamma=0.5)
    eye = torch.eye(3, dtype=torch.int64)
    td = TensorDict({"observation": eye[[0, 2]], "action": torch.tensor([[1, 0], [0, 1]]),
                     "next": {"observation": eye[[1, 1]], "reward": torch.ones(2, 1),
                              "terminated": torch.zeros(2, 1, dtype=torch.bool)}}, [2])
    opt = torch.optim.SGD(q.parameters(), lr=0.5)
    loss(td)["loss_td"].backward()
    opt.step()
    assert q.table[0, 0].item() == pytest.approx(0.5) and q.table[2, 1].item() == pytest.approx(0.5)
    assert q.table.sum().item() == pytest.approx(1.0)


def test_a_replay_batch_with_repeated_pairs_applies_one_tabular_update_per_pair():
    # k copies of the same (s, a) in one batch: Q moves by α (ȳ − Q) once, not k·α (which overshoots)
    q = TabularQFunction(2, 2)
    loss = QLearningLoss(q, gamma=0.0)
    k = 4
    rewards = torch.tensor([1.0, 2.0, 3.0, 6.0, 0.5]).unsqueeze(-1)
    td = TensorDict({"observation": torch.tensor([0] * k + [1]), "action": torch.tensor([1] * k + [0]),
                     "next": {"observation": torch.tensor([1] * (k + 1)), "reward": rewards,
                              "terminated": torch.zeros(k + 1, 1, dtype=torch.bool)}}, [k + 1])
    opt = torch.optim.SGD(q.parameters(), lr=0.5)
    loss(td)["loss_td"].backward()
    opt.step()
    assert q.table[0, 1].item() == pytest.approx(0.5 * 3.0)  # α · mean target (1+2+3+6)/4
    assert q.table[1, 0].item() == pytest.approx(0.5 * 0.5)
    # the same with one table per run: pairs are counted per run
    qb = TabularQFunction(2, 2, num_tables=2)
    lb = QLearningLoss(qb, gamma=0.0)
    tdb = TensorDict({"observation": torch.zeros(2, 3, dtype=torch.long),
                      "action": torch.ones(2, 3, dtype=torch.long),
                      "next": {"observation": torch.zeros(2, 3, dtype=torch.long),
                               "reward": torch.tensor([[1.0, 1.0, 4.0], [2.0, 2.0, 2.0]]).unsqueeze(-1),
                               "terminated": torch.zeros(2, 3, 1, dtype=torch.bool)}}, [2, 3])
    optb = torch.optim.SGD(qb.parameters(), lr=1.0)
    lb(tdb)["loss_td"].backward()
    optb.step()
    assert qb.table[:, 0, 1].tolist() == pytest.approx([2.0, 2.0])


def _one_step(s, a, s2, r=1.0):
    from tensordict import TensorDict

    return TensorDict({"observation": torch.tensor([[s]]), "action": torch.tensor([[a]]),
                       "next": {"observation": torch.tensor([[s2]]), "reward": torch.tensor([[[r]]]),
                                "done": torch.tensor([[[True]]])}}, batch_size=[1, 1])


def test_passive_adp_refuses_transitions_outside_its_sizes():
    """(s, a, s') were flattened into one index unchecked: action 1 with one action counted as (s+1, 0)."""
    from brl_torchrl.passive import PassiveADP, direct_utility_estimation

    adp = PassiveADP(num_states=3, num_actions=1)
    with pytest.raises(ValueError, match="action"):
        adp.update(_one_step(0, 1, 0, 5.0))
    with pytest.raises(ValueError, match="state"):
        PassiveADP(num_states=3, num_actions=2).update(_one_step(0, 0, 3))
    assert adp.counts.sum() == 0  # nothing was added by the refused batch
    adp.update(_one_step(0, 0, 2, 5.0))
    assert adp.counts[0, 0, 2] == 1
    for bad in [dict(num_states=0, num_actions=1), dict(num_states=True, num_actions=2),
                dict(num_states=3, num_actions=2.5)]:
        with pytest.raises(ValueError, match="positive integer"):
            PassiveADP(**bad)
    with pytest.raises(ValueError, match="state"):
        direct_utility_estimation(_one_step(3, 0, 0), num_states=3)
