"""Priors, domain builders and TabularBAMDPEnv.set_tasks validate their inputs where they enter."""
import math

import pytest
import torch

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import (
    bernoulli_bandit,
    chain,
    dearden_maze,
    grid,
    random_dirichlet_mdp,
    riverswim,
    varibad_gridworld,
)
from brl_torchrl.priors import BetaRewards, DirichletMDPPrior, GoalPrior


def _prior(**kw):
    # S = 2, A = 1, K = 2; (0, 0) is learned (group 0), (1, 0) is known
    args = dict(
        successors=torch.tensor([[[0, 1]], [[0, 1]]]),
        group=torch.tensor([[0], [-1]]),
        alpha=torch.tensor([[1.0, 1.0]]),
        rewards=torch.zeros(2, 1, 2),
        known_probs=torch.tensor([[[0.0, 0.0]], [[0.3, 0.7]]]),
    )
    args.update(kw)
    return DirichletMDPPrior(**args)


def test_valid_prior_constructs():
    p = _prior()
    assert p.sample(2)["probs"].shape == (2, 2, 1, 2)


@pytest.mark.parametrize("bad", [math.inf, math.nan])
def test_alpha_must_be_finite(bad):
    with pytest.raises(ValueError, match="alpha"):
        _prior(alpha=torch.tensor([[1.0, bad]]))


def test_known_rows_must_sum_to_one():
    with pytest.raises(ValueError, match=r"known_probs.*s=1, a=0.*0\.4"):
        _prior(known_probs=torch.tensor([[[0.0, 0.0]], [[0.1, 0.3]]]))
    with pytest.raises(ValueError, match="known_probs"):
        _prior(known_probs=torch.tensor([[[0.0, 0.0]], [[-0.5, 1.5]]]))
    with pytest.raises(ValueError, match="known_probs"):
        _prior(known_probs=torch.zeros(3, 1, 2))


def test_successors_must_be_states():
    with pytest.raises(ValueError, match=r"successors.*7.*\[0, 2\)"):
        _prior(successors=torch.tensor([[[0, 1]], [[0, 7]]]))


@pytest.mark.parametrize("bad", [1.5, -0.1, math.nan, "0.9"])
def test_discount_in_unit_interval(bad):
    with pytest.raises(ValueError, match="discount"):
        _prior(discount=bad)


def test_initial_validated():
    with pytest.raises(ValueError, match="initial"):
        _prior(initial=5)
    with pytest.raises(ValueError, match="initial"):
        _prior(initial=-1)
    with pytest.raises(ValueError, match=r"initial.*sum"):
        _prior(initial=torch.tensor([1.0, 2.0]))
    with pytest.raises(ValueError, match="initial"):
        _prior(initial=torch.tensor([1.0, 0.0, 0.0]))
    assert _prior(initial=torch.tensor([0.25, 0.75])).initial.tolist() == [0.25, 0.75]
    assert _prior(initial=1).initial.tolist() == [0.0, 1.0]


@pytest.mark.parametrize(("build", "match"), [
    # a NaN or infinite reward-prior parameter draws NaN rewards (a Bernoulli env would pay 0 for ever)
    (lambda: bernoulli_bandit(alpha=math.inf),
     "BetaRewards: alpha must be finite and > 0"),
    (lambda: BetaRewards(math.nan, 1.0),
     "BetaRewards: alpha must be finite and > 0"),
    (lambda: random_dirichlet_mdp(reward_mu0=math.nan),
     "NormalGammaRewards: mu0 must be finite"),
    (lambda: random_dirichlet_mdp(reward_lam=math.inf),
     "NormalGammaRewards: lam must be finite and > 0"),
    (lambda: random_dirichlet_mdp(reward_a=math.inf),
     "NormalGammaRewards: a must be finite and > 0"),
    (lambda: random_dirichlet_mdp(num_actions=0),
     "random_dirichlet_mdp: num_actions must be a positive integer, got 0"),
    (lambda: random_dirichlet_mdp(num_states=0),
     "random_dirichlet_mdp: num_states must be a positive integer, got 0"),
    (lambda: random_dirichlet_mdp(concentration=math.nan),
     "random_dirichlet_mdp: concentration must be a finite number > 0"),
])
def test_reward_priors_and_random_mdp_sizes_are_checked(build, match):
    with pytest.raises(ValueError, match=match):
        build()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"initial": -1}, r"initial: start state -1 is not a state in \[0, 25\)"),  # wrapped to state 24
    ({"initial": 1.5}, "GoalPrior: initial must be a start state index"),
    ({"discount": 5.0}, r"discount must lie in \[0, 1\], got 5.0"),
    ({"discount": math.nan}, r"discount must lie in \[0, 1\]"),
    ({"goal_reward": math.nan}, "GoalPrior: goal_reward must be a finite number"),
    ({"goal_reward": -0.1, "step_reward": -0.1}, "goal_reward and step_reward must differ"),
])
def test_goal_prior_checks_its_arguments(kwargs, match):
    g = varibad_gridworld()
    with pytest.raises(ValueError, match=match):
        GoalPrior(g.successors, g.goal_cells.tolist(), **kwargs)


# ---------------------------------------------------------------- domain builders name their argument
@pytest.mark.parametrize(("build", "match"), [
    # reshape(1, 2) of three means: "shape '[1, 2]' is invalid for input of size 3"
    (lambda: bernoulli_bandit(2, means=[0.1, 0.2, 0.3]),
     r"bernoulli_bandit: means must give one mean per arm \(2\), got 3"),
    # a NaN mean was reported as the arm's expected reward while the env paid 0/1
    (lambda: bernoulli_bandit(2, means=[math.nan, 0.5]), r"bernoulli_bandit: means must lie in \[0, 1\], got"),
    (lambda: bernoulli_bandit(2, means=[1.5, 0.5]), r"bernoulli_bandit: means must lie in \[0, 1\], got"),
    (lambda: bernoulli_bandit(True), "bernoulli_bandit: num_arms must be a positive integer, got True"),
    # "probs has a negative entry -0.25" did not name success
    (lambda: dearden_maze(success=1.5), r"dearden_maze: success must lie in \[0, 1\], got 1.5"),
    (lambda: dearden_maze(success=math.nan), r"dearden_maze: success must lie in \[0, 1\], got nan"),
    (lambda: dearden_maze(alpha=0.0), "dearden-maze: alpha must be a finite number > 0, got 0.0"),
    (lambda: riverswim(alpha=math.inf), "riverswim: alpha must be a finite number > 0, got inf"),
    (lambda: grid(2.5), "grid: size must be an integer >= 2, got 2.5"),
])
def test_domain_builders_refuse_bad_arguments_by_name(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_bernoulli_bandit_means_are_the_true_task():
    assert bernoulli_bandit(2, means=[0.25, 0.5]).true_task()["rewards"].flatten().tolist() == [0.25, 0.5]


# ---------------------------------------------------------------- set_tasks checks the tasks it takes
def _chain_env_and_task():
    prior = chain(prior="tied")
    env = TabularBAMDPEnv(prior, 1, horizon=5, tasks="prior", seed=0)
    env.reset()
    return env, prior.sample(1, torch.Generator().manual_seed(0))


@pytest.mark.parametrize(("edit", "match"), [
    # rows summing to 0.3 were renormalised silently
    (lambda t: t.set("probs", t["probs"] * 0.3),
     r"set_tasks: the next-state distribution of task 0 at \(s=0, a=0\) sums to 0.3, expected 1"),
    (lambda t: t.set("probs", torch.full_like(t["probs"], math.nan)),
     r"set_tasks: task\['probs'\] must be finite"),
    (lambda t: t.set("probs", t["probs"] * torch.tensor([-1.0, 3.0], dtype=torch.float64)),
     "set_tasks: task\\['probs'\\] must be finite and >= 0"),
    # NaN rewards were paid
    (lambda t: t.set("rewards", torch.full_like(t["rewards"], math.nan)),
     r"set_tasks: task\['rewards'\] must be finite, got nan at task 0, \(s=0, a=0, k=0\)"),
    (lambda t: t.set("rewards", torch.full_like(t["rewards"], math.inf)), r"task\['rewards'\] must be finite"),
    # a task of another prior ran into "shape '[10, -1]' is invalid"
    (lambda t: varibad_gridworld().sample(1),
     r"set_tasks: task\['probs'\] must be \[n, S, A, K\] = \[1, 5, 2, 2\] for this env's prior 'chain-tied', "
     r"got \(1, 25, 5, 1\)"),
])
def test_set_tasks_refuses_tasks_that_are_not_mdps(edit, match):
    env, task = _chain_env_and_task()
    with pytest.raises(ValueError, match=match):
        env.set_tasks(edit(task))


@pytest.mark.parametrize("goal", [99, -1, 25])
def test_set_tasks_refuses_a_goal_outside_the_grid(goal):
    # the task of goal 99 paid -0.1 everywhere: no goal at all, while current_tasks reported 99
    prior = varibad_gridworld()
    env = TabularBAMDPEnv(prior, 1, horizon=15, episodes_per_trial=4, tasks="prior", seed=0)
    env.reset()
    task = prior.task_for_goals(prior.goal_cells[:1])
    task["goal"] = torch.tensor([goal])
    task["rewards"] = torch.full_like(task["rewards"], prior.step_reward)
    with pytest.raises(ValueError, match=rf"set_tasks: goal {goal} is not a state in \[0, 25\)"):
        env.set_tasks(task)
    env.set_tasks(prior.task_for_goals(torch.tensor([0])))  # a cell outside goal_cells is still a goal
    assert env.task_mdp().rewards.max().item() == pytest.approx(1.0)


def test_set_tasks_takes_valid_tasks_of_any_float_dtype():
    env, task = _chain_env_and_task()
    env.set_tasks(task.apply(lambda x: x.float() if x.is_floating_point() else x))
    torch.testing.assert_close(env.task_mdp().probs[0], task["probs"][0], atol=1e-6, rtol=0)


# ---------------------------------------------------------------- DirichletMDPPrior / GoalPrior arguments


def _bandit(**kw):
    args = dict(successors=torch.zeros(1, 2, 1, dtype=torch.long), group=torch.full((1, 2), -1),
                alpha=torch.zeros(0, 1), rewards=torch.zeros(1, 2, 1), known_probs=torch.ones(1, 2, 1),
                reward_prior=BetaRewards(torch.ones(1, 2), torch.ones(1, 2)), discount=1.0, name="two-arms")
    args.update(kw)
    return DirichletMDPPrior(**args)


@pytest.mark.parametrize(("build", "match"), [
    # [[1, 1, 50, 50]] for K = 2 was reshaped into two groups of which the second is used by no pair
    (lambda: _prior(alpha=torch.tensor([[1.0, 1.0, 50.0, 50.0]])),
     r"alpha must be \[G, K\] \(K = 2 outcomes\), or \[K\] for one group, got shape \(1, 4\)"),
    (lambda: _prior(alpha=torch.ones(4)), r"alpha must be \[G, K\].*got shape \(4,\)"),
    # NaN rewards without a true_theta were paid by the env
    (lambda: _prior(rewards=torch.full((2, 1, 2), math.nan)), "rewards must be finite"),
    (lambda: _prior(rewards=torch.full((2, 1, 2), math.inf)), "rewards must be finite"),
    (lambda: _prior(rewards=torch.zeros(3)), r"rewards must be \[S, A, K\] = \[2, 1, 2\] \(or broadcast to it\)"),
    # a true_theta of two groups for one group: row 1 was ignored
    (lambda: _prior(true_theta=torch.tensor([[0.5, 0.5], [0.2, 0.8]])),
     r"true_theta must be \[G, K\] = \[1, 2\], got \(2, 2\)"),
    # Bernoulli means outside [0, 1] were reported as the expected reward while the env paid 0/1
    (lambda: _bandit(true_reward_means=torch.tensor([[1.7, -0.3]])),
     r"'two-arms': true_reward_means must lie in \[0, 1\] \(Bernoulli rewards\), got 1.7 at \(s=0, a=0\)"),
    (lambda: _bandit(true_reward_means=torch.tensor([[math.nan, 0.5]])),
     r"true_reward_means must lie in \[0, 1\].*got nan at \(s=0, a=0\)"),
    (lambda: _bandit(true_reward_means=torch.tensor([0.5, 0.5, 0.5])),
     r"true_reward_means must be \[S, A\] = \[1, 2\], got \(3,\)"),
    (lambda: _bandit(reward_prior=None, true_reward_means=torch.tensor([[0.5, 0.5]])),
     "true_reward_means needs a reward_prior"),
    (lambda: _bandit(reward_prior=BetaRewards(torch.ones(3), torch.ones(3))),
     r"'two-arms': reward_prior BetaRewards alpha of shape \(3,\) does not broadcast to \[S, A\] = \[1, 2\]"),
    # 2.7 became cell 2
    (lambda: GoalPrior(varibad_gridworld().successors, [2.7]),
     r"goal_cells must be a non-empty list of states in \[0, 25\), got 2.7"),
])
def test_dirichlet_and_goal_priors_refuse_bad_arguments_by_name(build, match):
    with pytest.raises(ValueError, match=match):
        build()


@pytest.mark.parametrize("goal", [99, -1, 25, 2.7])
def test_task_for_goals_refuses_a_goal_that_is_not_a_state(goal):
    # goal 99 built a task with no goal (reward -0.1 everywhere); 2.7 became cell 2
    with pytest.raises(ValueError, match=rf"task_for_goals: goal {goal} is not a state in \[0, 25\)"):
        varibad_gridworld().task_for_goals(torch.tensor([goal]))


@pytest.mark.parametrize("batch_size", [True, 2.5, (2, False)])
def test_sample_refuses_a_batch_size_that_is_not_integers(batch_size):
    # True raised "expand() takes 1 positional argument but 3 were given", 2.5 "'float' object is not iterable"
    with pytest.raises(ValueError, match=r"batch_size must be non-negative integers, got"):
        chain().sample(batch_size)


def test_a_shared_beta_reward_prior_draws_each_arm_of_each_task():
    # a scalar BetaRewards drew one mean per *task* and laid the batch along the arms: params [2, 1]
    prior = _bandit(reward_prior=BetaRewards(1.0, 9.0))
    task = prior.sample(3, torch.Generator().manual_seed(0))
    assert task["params"].shape == (3, prior.param_dim) == (3, 2)
    means = task["rewards"][..., 0]  # [3, 1, 2]
    assert means.unique().numel() == 6


def test_the_one_group_and_known_reward_forms_still_construct():
    assert _prior(alpha=torch.tensor([1.0, 1.0])).alpha.shape == (1, 2)
    assert _prior(rewards=torch.zeros(2, 1, 1)).rewards.shape == (2, 1, 2)
    assert _bandit(true_reward_means=[[0.2, 0.7]]).true_mdp().expected_rewards().flatten().tolist() == [0.2, 0.7]
    assert varibad_gridworld().task_for_goals(torch.tensor([24, 2]))["goal"].tolist() == [24, 2]
    assert GoalPrior(varibad_gridworld().successors, [2.0, 24.0]).goal_cells.tolist() == [2, 24]
