"""Bayes-optimal Bernoulli bandits and Gittins indices against the exact anchors."""
import pytest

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
