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
    opt = torch.optim.SGD(q.parameters(), lr=0.005)  # summed loss: a tabular step per transition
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
    opt = torch.optim.SGD(v.parameters(), lr=0.002)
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
