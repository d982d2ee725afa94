"""Dense Dirichlet statistics of large spaces warn at construction, pointing to a factored prior and to
keeping the statistics out of replay buffers."""
import warnings

import pytest
from torchrl.envs import GymEnv, TransformedEnv

from brl_envs.domains import taxi
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.beliefs.dirichlet import DENSE_WARNING_BYTES, DenseBeliefWarning


def test_dense_taxi_belief_warns_with_the_size_and_the_remedies():
    with pytest.warns(DenseBeliefWarning) as record:
        belief = DirichletBelief(500, 6, reward_model="normal_gamma")
    assert issubclass(DenseBeliefWarning, UserWarning)
    assert belief.frame_bytes() > DENSE_WARNING_BYTES
    msg = str(record[0].message)
    assert "5.8 MB" in msg and "[3000, 500]" in msg
    assert "taxi(prior='factored')" in msg
    assert "ExcludeTransform('transition_counts', 'reward_stats')" in msg


def test_warns_when_the_sizes_come_from_a_gym_taxi():
    with pytest.warns(DenseBeliefWarning, match="MB of dense statistics per frame"):
        TransformedEnv(GymEnv("Taxi-v4"), DirichletBelief(reward_model="normal_gamma"))


def test_factored_taxi_and_small_domains_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DenseBeliefWarning)
        belief = DirichletBelief.from_prior(taxi(prior="factored"), reward_model="normal_gamma")
        DirichletBelief(16, 4, reward_model="beta")
    assert belief.frame_bytes() < DENSE_WARNING_BYTES
