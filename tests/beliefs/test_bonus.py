"""Exploration bonuses: BEB β/(1+n), MBIE-EB β/√n, extrinsic reward kept."""
import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief, ExplorationBonus, exploration_bonus


def test_bonus_formulas():
    n = torch.tensor([0.0, 1.0, 3.0, 16.0])
    torch.testing.assert_close(exploration_bonus(n, 2.0, "beb"), torch.tensor([2.0, 1.0, 0.5, 2 / 17]))
    torch.testing.assert_close(exploration_bonus(n, 2.0, "mbie_eb"), torch.tensor([2.0, 2.0, 2 / 3**0.5, 0.5]))


@pytest.mark.parametrize("kind", ["beb", "mbie_eb"])
def test_own_counts_bonus_matches_the_visits(kind):
    env = TransformedEnv(TabularBAMDPEnv(chain(), 4, horizon=10, episodes_per_trial=2, seed=0),
                         ExplorationBonus(3.0, kind))
    check_env_specs(env, seed=0)
    td = env.rollout(25, break_when_any_done=False)
    s, a = td["observation"], td["action"]
    bonus = (td["next", "reward"] - td["next", "extrinsic_reward"]).squeeze(-1)
    for i in range(4):
        visits = {}
        for t in range(25):
            if t % 20 == 0:
                visits = {}  # the trial (2 x 10 steps) restarts
            key = (int(s[i, t]), int(a[i, t]))
            visits[key] = visits.get(key, 0) + 1
            expected = exploration_bonus(torch.tensor(float(visits[key])), 3.0, kind)
            torch.testing.assert_close(bonus[i, t], expected)


def test_bonus_reads_the_belief_counts():
    prior = chain(prior="full")
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 3, seed=0), Compose(belief, ExplorationBonus(1.0, belief=belief)))
    check_env_specs(env, seed=0)
    td = env.rollout(12)
    n = belief.posterior.group_totals(td["next", "transition_counts"])  # [3, T, S, A]
    s, a = td["observation"], td["action"]
    n_sa = n.gather(-1, a[..., None, None].expand(*a.shape, 5, 1)).squeeze(-1)
    n_sa = n_sa.gather(-1, s.unsqueeze(-1)).squeeze(-1)
    bonus = (td["next", "reward"] - td["next", "extrinsic_reward"]).squeeze(-1)
    torch.testing.assert_close(bonus, 1.0 / (1.0 + n_sa))


def test_bad_bonus_arguments():
    with pytest.raises(ValueError, match="beta must be a finite number >= 0"):
        ExplorationBonus(-0.5)
    with pytest.raises(ValueError, match="kind must be one of"):
        ExplorationBonus(1.0, "ucb")
    with pytest.raises(TypeError, match="belief must be a DirichletBelief"):
        ExplorationBonus(1.0, belief="counts")


@pytest.mark.parametrize("beta", [float("inf"), float("nan"), -1.0, True, "2"])
def test_a_bonus_scale_that_is_not_a_finite_non_negative_number_is_refused(beta):
    with pytest.raises(ValueError, match="beta must be a finite number >= 0"):
        ExplorationBonus(beta=beta)


def test_a_reward_belief_after_the_bonus_is_refused():
    """A belief that models the env's reward must not learn from the bonus-augmented one: Compose(bonus,
    belief) fed Beta statistics rewards above 1 (negative failure counts, a mean reward above 1)."""
    from brl_envs import GoalPrior
    from brl_envs.domains import bernoulli_bandit, varibad_gridworld
    from brl_torchrl.beliefs import GoalPosterior

    dom = bernoulli_bandit(3)
    base = TabularBAMDPEnv(dom, 1, horizon=20, tasks="prior", seed=0)
    with pytest.raises(ValueError, match="ExplorationBonus.*before"):
        TransformedEnv(base, Compose(ExplorationBonus(1.0), DirichletBelief.from_prior(dom)))
    # the belief first is the supported order; a belief of the transitions alone may follow the bonus
    TransformedEnv(TabularBAMDPEnv(dom, 1, horizon=20, tasks="prior", seed=0),
                   Compose(DirichletBelief.from_prior(dom), ExplorationBonus(1.0)))
    TransformedEnv(TabularBAMDPEnv(chain(), 1, seed=0), Compose(ExplorationBonus(1.0), DirichletBelief(5, 2)))
    grid = varibad_gridworld()
    with pytest.raises(ValueError, match="ExplorationBonus.*before"):
        TransformedEnv(TabularBAMDPEnv(grid, 1, seed=0), Compose(ExplorationBonus(1.0), GoalPosterior(grid)))
    assert isinstance(grid, GoalPrior)


def test_the_beta_reward_model_refuses_rewards_outside_0_1():
    from brl_torchrl.posteriors import DirichletPosterior

    post = DirichletPosterior(num_states=1, num_actions=1, reward_model="beta")
    stats = torch.zeros(1, 1, 1, 2)
    out = post.update_reward_stats(stats, torch.tensor([0]), torch.tensor([0]), torch.tensor([1.0]))
    assert out.flatten().tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match=r"reward_model='beta'.*\[0, 1\].*5"):
        post.update_reward_stats(stats, torch.tensor([0]), torch.tensor([0]), torch.tensor([5.0]))


def test_the_stored_data_sizes_are_checked():
    """Sizes went through int() (5.9 and 2.2 accepted), and data outside them merged counts silently: with
    num_actions=1 on 2-action data the bonuses were those of other visit counts."""
    for bad in [dict(num_states=5.9, num_actions=2), dict(num_states=5, num_actions=2.2),
                dict(num_states=-5, num_actions=2), dict(num_states=True, num_actions=2)]:
        with pytest.raises(ValueError, match="positive integer"):
            ExplorationBonus(1.0, **bad)
    td = TabularBAMDPEnv(chain(), 1, horizon=3, seed=0).rollout(3, lambda td: td.set("action", torch.ones(
        1, dtype=torch.long)))
    with pytest.raises(ValueError, match="action"):
        ExplorationBonus(1.0, num_states=5, num_actions=1)(td.clone())
    forward = TabularBAMDPEnv(chain(), 1, horizon=3, seed=0).rollout(3, lambda td: td.set("action", torch.zeros(
        1, dtype=torch.long)))
    assert forward["observation"].max() > 0
    with pytest.raises(ValueError, match="state"):
        ExplorationBonus(1.0, num_states=1, num_actions=2)(forward.clone())
    out = ExplorationBonus(1.0, num_states=5, num_actions=2)(td.clone())
    assert out["next", "reward"].shape == td["next", "reward"].shape
