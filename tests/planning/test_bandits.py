"""Bayes-optimal Bernoulli bandits and Gittins indices against the exact anchors."""
import pytest
import torch

from brl_torchrl.planning.bandits import (
    bayes_optimal_bandit_value,
    bernoulli_bandit_dp,
    gittins_index,
    gittins_table,
)

ANCHORS = {1: 0.5, 2: 1.083333, 3: 1.666667, 5: 2.888889, 10: 6.021786, 20: 12.431265, 50: 31.996712}


@pytest.mark.parametrize("horizon,value", list(ANCHORS.items()))
def test_two_armed_bayes_optimal_values(horizon, value):
    assert round(bernoulli_bandit_dp(horizon).value, 6) == pytest.approx(value, abs=1e-6)


def test_generic_recursion_agrees_with_the_vectorised_dp():
    for T in (3, 7, 12):
        assert bayes_optimal_bandit_value(T, [(1, 1), (1, 1)]) == pytest.approx(bernoulli_bandit_dp(T).value)
    priors = [(2, 3), (5, 1)]
    assert bayes_optimal_bandit_value(8, priors) == pytest.approx(bernoulli_bandit_dp(8, priors).value)


@pytest.mark.parametrize("gamma,index", [(0.5, 0.5590), (0.9, 0.7029), (0.95, 0.7614), (0.99, 0.8699)])
def test_gittins_index_of_a_uniform_arm(gamma, index):
    assert gittins_index(1, 1, gamma) == pytest.approx(index, abs=5e-5)


def test_gittins_other_posteriors_and_the_table():
    assert gittins_index(2, 1, 0.9) == pytest.approx(0.8001, abs=5e-5)
    assert gittins_index(1, 2, 0.9) == pytest.approx(0.5001, abs=5e-5)
    table = gittins_table(1, 1, 0.9, 6)
    for s, f in [(0, 0), (1, 0), (0, 1), (3, 2)]:
        assert table[s, f].item() == pytest.approx(gittins_index(1 + s, 1 + f, 0.9), abs=2 / 4096)


def test_the_motivating_example():
    """Records (1, 2) and (21, 19) -- successes, failures -- under uniform priors: with one pull
    left the Bayes-optimal agent pulls the better-looking arm B; with 100 left it pulls A, whose
    mean is uncertain enough for the information to be worth more than the 0.12 lower mean."""
    arms = [(1 + 1, 1 + 2), (1 + 21, 1 + 19)]
    one = bernoulli_bandit_dp(1, arms).q(0, 0, 0, 0)
    assert one.argmax().item() == 1 and one[1].item() == pytest.approx(22 / 42)
    hundred = bernoulli_bandit_dp(100, arms).q(0, 0, 0, 0)
    assert hundred.argmax().item() == 0
    assert hundred[0].item() - hundred[1].item() == pytest.approx(0.0261, abs=5e-4)


def test_bad_bandit_arguments():
    with pytest.raises(ValueError, match="horizon must be a positive integer"):
        bernoulli_bandit_dp(0)
    with pytest.raises(ValueError, match="a, b > 0"):
        bernoulli_bandit_dp(5, [(1, 1), (0, 1)])
    with pytest.raises(ValueError, match="gamma must lie in"):
        gittins_index(1, 1, 1.0)


# ------------------------------------------------------------------------------- inputs that mean nothing
INF = float("inf")


@pytest.mark.parametrize("call", [
    lambda: gittins_index(INF, 1, 0.9),
    lambda: gittins_index(1, float("nan"), 0.9),
    lambda: gittins_table(1, INF, 0.9, 3),
    lambda: bernoulli_bandit_dp(5, ((INF, 1), (1, 1))),
    lambda: bayes_optimal_bandit_value(5, [(INF, 1), (1, 1)]),
    lambda: bayes_optimal_bandit_value(5, [(1, 1), (True, 1)]),
], ids=["gittins_index", "gittins_index_nan", "gittins_table", "bernoulli_bandit_dp", "bayes_optimal", "bool"])
def test_infinite_or_non_numeric_beta_priors_are_refused(call):
    with pytest.raises(ValueError, match="finite"):
        call()


def test_a_prior_that_is_not_a_pair_or_a_bandit_without_arms_is_refused():
    with pytest.raises(ValueError, match=r"prior must be Beta parameters \(a, b\)"):
        bayes_optimal_bandit_value(5, [(1, 1, 1), (1, 1)])
    with pytest.raises(ValueError, match="priors must give at least one arm"):
        bayes_optimal_bandit_value(5, [])


@pytest.mark.parametrize("kwargs, match", [
    ({"depth": 0}, "depth must be a positive integer"),
    ({"depth": -3}, "depth must be a positive integer"),
    ({"depth": 2.5}, "depth must be a positive integer"),
    ({"depth": True}, "depth must be a positive integer"),
    ({"tol": 0.0}, "tol must be a positive finite number"),
    ({"tol": float("nan")}, "tol must be a positive finite number"),
])
def test_gittins_index_refuses_a_bad_depth_or_tolerance(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gittins_index(1, 1, 0.9, **kwargs)
    assert gittins_index(1, 1, 0.9, depth=1) == pytest.approx(gittins_table(1, 1, 0.9, 0, depth=1)[0, 0].item(),
                                                              abs=2 / 4096)


@pytest.mark.parametrize("kwargs, match", [
    ({"resolution": 0}, "resolution must be a positive integer"),
    ({"resolution": -5}, "resolution must be a positive integer"),
    ({"resolution": 10.0}, "resolution must be a positive integer"),
    ({"depth": -100}, "depth must be a positive integer"),
    ({"depth": 0}, "depth must be a positive integer"),
])
def test_gittins_table_refuses_a_bad_grid_or_depth(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gittins_table(1, 1, 0.9, 3, **kwargs)


@pytest.mark.parametrize("args, match", [
    ((2, -1, 0, 0), r"counts .*non-negative"),
    ((2, 0, 0, -1), r"counts .*non-negative"),
    ((2, 2, 2, 0), r"counts .*non-negative"),  # f2 = 2 - 4 < 0
    ((2, 1.0, 0, 0), "integer"),
    ((True, 0, 0, 0), "t must be an integer"),
    ((2, torch.tensor([0, 3]), 0, 0), r"counts .*non-negative"),
])
def test_two_arm_dp_refuses_counts_that_are_not_a_state(args, match):
    dp = bernoulli_bandit_dp(5)
    with pytest.raises(ValueError, match=match):
        dp.q(*args)


def test_two_arm_dp_q_on_valid_counts_is_unchanged():
    dp = bernoulli_bandit_dp(5)
    q = dp.q(2, torch.tensor([0, 1, 2, 0]), torch.tensor([0, 1, 0, 0]), torch.tensor([1, 0, 0, 0]))
    assert q.shape == (4, 2)
    assert q[0].tolist() == dp.q(2, 0, 0, 1).tolist()
