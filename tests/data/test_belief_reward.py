"""BeliefReward: the Bayes-adaptive reward R⁺ = E_{m ~ b_t}[R] of stored trials, against Bayes' rule worked
out by brute force over the goals, hand-computed values and decoders with known outputs."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import GoalPosterior
from brl_torchrl.data import BeliefReward
from brl_torchrl.modules import MultiHeadBernoulliRewardDecoder, RewardRegressionDecoder
from brl_torchrl.modules.varibad import grid_cell_index

PRIOR = varibad_gridworld()


def _grid_trials(cells: torch.Tensor, goals: torch.Tensor, done_every: int | None = None) -> TensorDict:
    """Trials ``[N, T]`` reaching ``cells [N, T]`` (grid coordinates as observations) under ``goals [N]``."""
    n, t = cells.shape
    xy = PRIOR.coords[cells].float()
    reward = torch.where(cells == goals[:, None], PRIOR.goal_reward, PRIOR.step_reward).float().unsqueeze(-1)
    done = torch.zeros(n, t, 1, dtype=torch.bool)
    done[:, (done_every or t) - 1::done_every or t] = True
    start = PRIOR.coords[torch.zeros(n, 1, dtype=torch.long)].float()
    return TensorDict({"observation": torch.cat([start, xy[:, :-1]], 1),
                       "next": {"observation": xy, "final_observation": xy, "reward": reward, "done": done}},
                      batch_size=[n, t])


def _random_walk(t: int, gen: torch.Generator) -> torch.Tensor:
    pos, out = torch.tensor([0, 0]), []
    moves = torch.tensor([[0, 0], [0, 1], [1, 0], [0, -1], [-1, 0]])
    for _ in range(t):
        pos = (pos + moves[torch.randint(5, (1,), generator=gen)][0]).clamp(0, 4)
        out.append(int(pos[0] * 5 + pos[1]))
    return torch.tensor(out)


def test_exact_belief_reward_is_bayes_rule_over_the_goals():
    """For one path and every goal g, R⁺_t is the mean of R(c_{t+1}, g') over the goals g' that give the
    same rewards as g up to t (uniform prior): brute force against the transform, 3 random walks."""
    gen = torch.Generator().manual_seed(3)
    goals = PRIOR.goal_cells
    for _ in range(3):
        path = _random_walk(30, gen)
        td = _grid_trials(path.expand(len(goals), -1), goals)
        got = BeliefReward(GoalPosterior(PRIOR))(td)["next", "belief_reward"].squeeze(-1)
        rew = td["next", "reward"].squeeze(-1)  # [G, T]
        for i in range(len(goals)):
            for t in range(30):
                same = (rew[:, :t] == rew[i, :t]).all(-1)  # goals consistent with g_i's history
                want = rew[same, t].mean()
                assert got[i, t].item() == pytest.approx(want.item(), abs=1e-6)
        # in expectation over the goals, R⁺ pays what the rewards pay
        assert got.mean(0) == pytest.approx(rew.mean(0), abs=1e-6)


def test_exact_belief_reward_hand_values_and_trial_restart():
    """Cells 2, 3, 2, then goal 4 found and kept: −1/21, −0.9/20, −0.1 (eliminated), −0.8/19, 1; a second
    trial in the same row starts from the prior again."""
    cells = torch.tensor([[2, 3, 2, 4, 4, 2, 3, 2, 4, 4]])
    td = _grid_trials(cells, torch.tensor([4]), done_every=5)
    got = BeliefReward(GoalPosterior(PRIOR))(td)["next", "belief_reward"].squeeze(-1)[0]
    want = torch.tensor([-1 / 21, -0.9 / 20, -0.1, -0.8 / 19, 1.0]).repeat(2)
    torch.testing.assert_close(got, want)
    assert td["next", "reward"][0, 4].item() == got[4].item() == 1.0  # once the goal is known, R⁺ = R


def _posterior(td, mean: torch.Tensor, logvar: float):
    td["belief_mean"] = mean.expand(*td.batch_size, mean.shape[-1]).clone()
    td["belief_logvar"] = torch.full_like(td["belief_mean"], logvar)
    return td


def test_bernoulli_decoder_belief_reward_is_its_success_probability_mixed():
    """A decoder whose heads ignore the latent (zero last-layer weights, bias = logit p_c) gives
    R⁺ = p_c' r_goal + (1 − p_c') r_step at the cell reached, whatever the posterior."""
    dec = MultiHeadBernoulliRewardDecoder(3, 25, [8], cell_index=grid_cell_index(5))
    p = torch.linspace(0.02, 0.98, 25)
    with torch.no_grad():
        dec.net[-1].weight.zero_()
        dec.net[-1].bias.copy_(torch.log(p / (1 - p)))
    cells = torch.tensor([[2, 3, 7, 24], [0, 12, 12, 13]])
    td = _posterior(_grid_trials(cells, torch.tensor([7, 13])), torch.randn(3), 0.5)
    br = BeliefReward(dec, goal_reward=1.0, step_reward=-0.1, num_samples=5,
                      generator=torch.Generator().manual_seed(0))
    got = br(td)["next", "belief_reward"].squeeze(-1)
    torch.testing.assert_close(got, p[cells] * 1.0 + (1 - p[cells]) * -0.1)


def test_normalised_heads_are_one_goal_distribution_per_draw():
    """normalise=True: heads of constant probabilities p_c give p_c / Σ p at the cell reached."""
    dec = MultiHeadBernoulliRewardDecoder(3, 25, [8], cell_index=grid_cell_index(5))
    p = torch.linspace(0.02, 0.5, 25)
    with torch.no_grad():
        dec.net[-1].weight.zero_()
        dec.net[-1].bias.copy_(torch.log(p / (1 - p)))
    cells = torch.tensor([[2, 3, 7, 24]])
    td = _posterior(_grid_trials(cells, torch.tensor([7])), torch.zeros(3), 0.0)
    got = BeliefReward(dec, goal_reward=1.0, step_reward=-0.1, num_samples=4, normalise=True)(td)
    q = p[cells] / p.sum()
    torch.testing.assert_close(got["next", "belief_reward"].squeeze(-1), q * 1.1 - 0.1)
    with pytest.raises(ValueError, match="normalise=True applies to a MultiHeadBernoulliRewardDecoder"):
        BeliefReward(GoalPosterior(PRIOR), normalise=True)


def test_decoder_belief_reward_averages_over_posterior_samples():
    """With a latent-dependent decoder: a near-zero posterior variance gives the decoder at the mean; a wide
    one gives the Monte-Carlo mean over draws of the same generator."""
    torch.manual_seed(0)
    dec = MultiHeadBernoulliRewardDecoder(3, 25, [8], cell_index=grid_cell_index(5))
    cells = torch.tensor([[2, 3, 7]])
    mean = torch.tensor([0.3, -1.0, 2.0])
    td = _posterior(_grid_trials(cells, torch.tensor([7])), mean, -40.0)
    got = BeliefReward(dec, goal_reward=1.0, step_reward=-0.1, num_samples=3)(td)["next", "belief_reward"]
    at_mean = dec.probabilities(mean)[cells[0]]
    torch.testing.assert_close(got.squeeze(), at_mean * 1.1 - 0.1)

    td = _posterior(_grid_trials(cells, torch.tensor([7])), mean, math.log(4.0))
    got = BeliefReward(dec, goal_reward=1.0, step_reward=-0.1, num_samples=7,
                       generator=torch.Generator().manual_seed(5))(td)["next", "belief_reward"].squeeze()
    z = mean + 2.0 * torch.randn((3, 7, 3), generator=torch.Generator().manual_seed(5))
    want = dec.probabilities(z)[torch.arange(3), :, cells[0]].mean(-1) * 1.1 - 0.1
    torch.testing.assert_close(got, want)


def test_regression_decoder_belief_reward_is_the_mean_prediction():
    torch.manual_seed(1)
    dec = RewardRegressionDecoder(4, obs_dim=2, action_dim=2, layers=[16], input_state=True, input_action=True,
                                  discrete_actions=False)
    n, t = 3, 5
    td = TensorDict({"observation": torch.randn(n, t, 2), "action": torch.randn(n, t, 2),
                     "next": {"observation": torch.randn(n, t, 2), "reward": torch.zeros(n, t, 1),
                              "done": torch.zeros(n, t, 1, dtype=torch.bool)}}, batch_size=[n, t])
    mean = torch.randn(n, t, 4)
    td["belief_mean"], td["belief_logvar"] = mean, torch.full((n, t, 4), -40.0)
    got = BeliefReward(dec, num_samples=2)(td)["next", "belief_reward"]
    want = dec.net(torch.cat([mean, td["observation"], td["action"], td["next", "observation"]], -1))
    torch.testing.assert_close(got, want)


def test_bad_input_is_refused_with_the_field():
    with pytest.raises(TypeError, match="belief must be one of GoalPosterior"):
        BeliefReward(torch.nn.Linear(2, 2))
    dec = MultiHeadBernoulliRewardDecoder(3, 25, [8], cell_index=grid_cell_index(5))
    with pytest.raises(ValueError, match="give goal_reward and step_reward"):
        BeliefReward(dec)
    with pytest.raises(ValueError, match="num_samples must be >= 1"):
        BeliefReward(GoalPosterior(PRIOR), num_samples=0)
    td = _grid_trials(torch.tensor([[2, 3]]), torch.tensor([4]))
    with pytest.raises(KeyError, match="belief_mean"):
        BeliefReward(dec, goal_reward=1.0, step_reward=-0.1)(td)
    with pytest.raises(ValueError, match=r"expects trials \[\*B, T\]"):
        BeliefReward(GoalPosterior(PRIOR))(td[0, 0])
