"""Exact planners against the exact reference values of the domains (docs/planning.md) and against
each other."""
import pytest
import torch

from brl_envs.domains import (
    chain,
    dearden_maze,
    double_loop,
    grid5,
    grid10,
    random_dirichlet_mdp,
    riverswim,
    russell_norvig,
    taxi,
)
from brl_torchrl.planning import (
    TabularMDP,
    average_reward,
    evaluate_policy_finite_horizon,
    finite_horizon,
    policy_evaluation,
    policy_iteration,
    value_iteration,
)


def test_chain_anchors():
    m = chain().true_mdp()
    assert average_reward(m).gain.item() == pytest.approx(3.6768, abs=5e-5)
    assert finite_horizon(m, 1000).value_from_start(m).item() == pytest.approx(3665.83, abs=5e-3)
    for gamma, ref in ((0.95, 61.379), (0.99, 354.768)):
        res = value_iteration(chain().true_mdp(discount=gamma), stop="sup", epsilon=1e-9)
        assert res.values[0].item() == pytest.approx(ref, abs=5e-4)
        assert res.policy.tolist() == [0, 0, 0, 0, 0]  # always forward


@pytest.mark.parametrize("variant", ["tied", "semi", "full"])
def test_chain_prior_variants_share_the_true_mdp(variant):
    m = chain(prior=variant).true_mdp(discount=0.95)
    res = value_iteration(m, stop="sup", epsilon=1e-9)
    assert res.values[0].item() == pytest.approx(61.379, abs=5e-4)


def test_russell_norvig_utilities():
    prior = russell_norvig()
    v = value_iteration(prior.true_mdp(), stop="sup", epsilon=1e-12).values
    book = {(1, 3): 0.812, (2, 3): 0.868, (3, 3): 0.918, (1, 2): 0.762, (3, 2): 0.660,
            (1, 1): 0.705, (2, 1): 0.655, (3, 1): 0.611, (4, 1): 0.388}
    for cell, u in book.items():
        assert round(v[prior.state_of[cell]].item(), 3) == u, cell
    pi = policy_iteration(prior.true_mdp())
    torch.testing.assert_close(pi.values, v, atol=1e-9, rtol=0)


@pytest.mark.parametrize(
    "prior,gamma",
    [(chain(), 0.95), (chain(), 0.99), (double_loop(), 0.95), (grid5(), 0.95),
     (riverswim(), 0.99), (dearden_maze(), 0.95), (russell_norvig(), 1.0)],
    ids=["chain95", "chain99", "double-loop", "grid5", "riverswim", "maze", "4x3"],
)
def test_policy_iteration_and_value_iteration_agree(prior, gamma):
    m = prior.true_mdp(discount=gamma)
    vi = value_iteration(m, stop="sup", epsilon=1e-10)
    pi = policy_iteration(m)
    assert bool(pi.converged.all()) and bool(vi.converged.all())
    torch.testing.assert_close(vi.values, pi.values, atol=1e-8, rtol=0)
    # both greedy policies are optimal: evaluating them gives V*
    torch.testing.assert_close(policy_evaluation(m, vi.policy), pi.values, atol=1e-8, rtol=0)


def test_span_rule_gives_an_epsilon_optimal_policy():
    prior = random_dirichlet_mdp()
    task = prior.sample(32, torch.Generator().manual_seed(1))
    m = prior.mdp(task, discount=0.99)
    eps = 1e-3
    span = value_iteration(m, stop="span", epsilon=eps)
    exact = policy_iteration(m)
    v_pi = policy_evaluation(m, span.policy)
    assert bool(((exact.values - v_pi) <= eps + 1e-9).all())
    # the sup-norm rule is strictly stronger than the span rule here
    sup = value_iteration(m, stop="sup", epsilon=eps)
    assert bool((sup.iterations >= span.iterations).all())
    assert (sup.values - exact.values).abs().max().item() < eps / 2


def test_batched_value_iteration_equals_single_solves():
    prior = chain(prior="full")
    task = prior.sample(50, torch.Generator().manual_seed(0))
    batch = prior.mdp(task, discount=0.95)
    res = value_iteration(batch, epsilon=1e-6)
    for i in (0, 17, 49):
        single = prior.mdp(task[i], discount=0.95)
        one = value_iteration(single, epsilon=1e-6)
        torch.testing.assert_close(res.values[i], one.values)
        assert res.iterations[i].item() == one.iterations.item()
        torch.testing.assert_close(res.policy[i], one.policy)


def test_batched_policy_iteration_on_a_batch_of_mdps():
    prior = random_dirichlet_mdp()
    m = prior.mdp(prior.sample(16, torch.Generator().manual_seed(3)), discount=0.9)
    pi = policy_iteration(m)
    vi = value_iteration(m, stop="sup", epsilon=1e-10)
    torch.testing.assert_close(pi.values, vi.values, atol=1e-8, rtol=0)


def test_domain_anchors_finite_horizon():
    for prior, ref in ((double_loop(), 400.0), (grid5(), 92.10), (grid10(), 43.21)):
        m = prior.true_mdp()
        assert finite_horizon(m, 1000).value_from_start(m).item() == pytest.approx(ref, abs=5e-3)
    maze = dearden_maze().true_mdp()
    fh = finite_horizon(maze, 20000)
    assert (maze.initial * fh.values[..., 19000, :]).sum().item() == pytest.approx(90.50, abs=5e-3)
    assert fh.value_from_start(maze).item() == pytest.approx(1825.96, abs=5e-3)
    vi = value_iteration(dearden_maze().true_mdp(discount=0.95), stop="sup", epsilon=1e-10)
    assert vi.values[0].item() == pytest.approx(0.7811, abs=5e-5)
    vi = value_iteration(double_loop().true_mdp(discount=0.95), stop="sup", epsilon=1e-10)
    assert vi.values[0].item() == pytest.approx(7.201, abs=5e-4)


def test_average_reward_on_periodic_and_aperiodic_mdps():
    assert average_reward(riverswim().true_mdp()).gain.item() == pytest.approx(0.42862, abs=5e-6)
    res = average_reward(double_loop().true_mdp())  # deterministic loops: periodic
    assert res.gain.item() == pytest.approx(0.4, abs=1e-9)
    assert res.policy[0].item() == 1  # take the long loop
    # the bias satisfies the average-reward optimality equation h + g = max_a [r + P h]
    m = riverswim().true_mdp()
    res = average_reward(m)
    q = m.expected_rewards() + m.expected_next(res.bias)
    torch.testing.assert_close(q.max(-1).values, res.bias + res.gain, atol=1e-7, rtol=0)


def test_finite_horizon_optimum_is_not_stationary():
    m = chain().true_mdp()
    fh = finite_horizon(m, 1000)
    # with one step left, "back" (0.8 * 2 + 0.2 * 0) beats "forward" in states 0-3
    assert fh.policy[-1].tolist() == [1, 1, 1, 1, 0]
    assert fh.policy[0].tolist() == [0, 0, 0, 0, 0]
    always_forward = evaluate_policy_finite_horizon(m, torch.zeros(5, dtype=torch.long), 1000)
    assert always_forward[0].item() < fh.values[0, 0].item()
    # over long horizons both approach 1000 x gain up to the transient
    assert always_forward[0].item() == pytest.approx(3676.8, abs=20)
    # a one-step horizon is just the best immediate reward
    assert finite_horizon(m, 1).values[0].tolist() == pytest.approx([1.6, 1.6, 1.6, 1.6, 8.4])


def test_taxi_tables():
    prior = taxi()
    m = prior.true_mdp()
    assert (m.num_states, m.num_actions) == (500, 6)
    assert int(m.terminal.sum()) == 4
    assert set(m.rewards.unique().tolist()) <= {-10.0, -1.0, 20.0}
    vi = value_iteration(prior.true_mdp(discount=0.95), epsilon=1e-8)
    pi = policy_iteration(prior.true_mdp(discount=0.95))
    torch.testing.assert_close(vi.value_from_start(m), pi.value_from_start(m), atol=1e-6, rtol=0)


def test_bad_planner_arguments():
    m = chain().true_mdp(discount=0.9)
    with pytest.raises(ValueError, match="epsilon must be a positive finite number"):
        value_iteration(m, epsilon=0)
    with pytest.raises(ValueError, match="stop must be 'span' or 'sup'"):
        value_iteration(m, stop="l2")
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        finite_horizon(m, 0)
    with pytest.raises(ValueError, match="aperiodicity"):
        average_reward(m, aperiodicity=0.0)


def test_improper_policy_with_gamma_one_is_reported():
    P = torch.tensor([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 1.0], [0.0, 1.0]]])
    m = TabularMDP(P, -torch.ones(2, 2), terminal=torch.tensor([False, True]), discount=1.0)
    with pytest.raises(ValueError, match="singular"):
        policy_evaluation(m, torch.tensor([0, 0]))
    assert value_iteration(m, stop="sup", epsilon=1e-9).values[0].item() == pytest.approx(-1.0)


# ---------------------------------------------------------------- the span rule returns trustworthy values
@pytest.mark.parametrize("gamma, ref", [(0.95, 61.3795), (0.99, 354.768)])
def test_span_rule_default_values_are_within_epsilon_of_the_exact_values(gamma, ref):
    # the README's first example: the default settings (span rule, ε = 1e-6) must give V*, not V* minus
    # the constant the span rule ignores (it used to print 11.76 for 61.379)
    mdp = chain().true_mdp(discount=gamma)
    span = value_iteration(mdp)
    sup = value_iteration(mdp, stop="sup", epsilon=1e-10)
    assert span.values[0].item() == pytest.approx(ref, abs=1e-3)
    assert (span.values - sup.values).abs().max().item() < 1e-6
    assert torch.equal(span.policy, sup.policy)


def test_span_rule_keeps_its_sweep_count_and_bounds_hold_on_every_domain():
    for make in (chain, double_loop, grid5, riverswim, dearden_maze):
        mdp = make().true_mdp(discount=0.95)
        exact = value_iteration(mdp, stop="sup", epsilon=1e-11).values
        for eps in (1e-2, 1e-4):
            res = value_iteration(mdp, epsilon=eps)
            assert (res.values - exact).abs().max().item() < eps, (make.__name__, eps)
            # the rule's threshold is ε(1-γ)/γ on the span: as few sweeps as the rule needs
            assert int(res.iterations) < int(value_iteration(mdp, stop="sup", epsilon=eps).iterations) + 1


def test_span_rule_values_keep_terminal_states_at_zero():
    m = russell_norvig().true_mdp(discount=0.9)
    res = value_iteration(m, epsilon=1e-4)
    assert (res.values[m.terminal] == 0).all()
    exact = value_iteration(m, stop="sup", epsilon=1e-11).values
    assert (res.values - exact).abs().max().item() < 1e-4


def test_finite_horizon_returns_the_action_values_behind_its_values_and_policy():
    from brl_envs.domains import chain

    mdp = chain().true_mdp()
    plain, res = finite_horizon(mdp, 12), finite_horizon(mdp, 12, return_q=True)
    assert plain.q_values is None and res.q_values.shape == (12, mdp.num_states, mdp.num_actions)
    torch.testing.assert_close(res.q_values.max(-1).values, res.values[:-1])
    assert torch.equal(res.q_values.argmax(-1), res.policy) and torch.equal(res.values, plain.values)
    # one backup by hand: Q_t(s, a) = r̄(s, a) + Σ_s' P(s' | s, a) V_{t+1}(s')
    dense = mdp.to_dense()
    torch.testing.assert_close(res.q_values[3], dense.expected_rewards() + dense.transitions @ res.values[4])
