"""Bad arguments to the agents fail at construction with clear messages."""
import pytest
from torchrl.envs import TransformedEnv

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import bernoulli_bandit, chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.policies import (
    BEBPolicy,
    ExploitPolicy,
    MBIEEBPolicy,
    OptimisticADPPolicy,
    PSRLPolicy,
    ThompsonSamplingPolicy,
    UCRL2Policy,
    known_rewards,
)


@pytest.fixture
def belief():
    prior = chain(prior="tied")
    b = DirichletBelief.from_prior(prior)
    TransformedEnv(TabularBAMDPEnv(prior, 2, seed=0), b)
    return b, known_rewards(prior, b)


def test_bad_agent_arguments(belief):
    b, r = belief
    with pytest.raises(ValueError, match="beta must be a finite number >= 0"):
        BEBPolicy(b, -1.0, rewards=r)
    with pytest.raises(ValueError, match="beta must be a finite number >= 0"):
        MBIEEBPolicy(b, "big", rewards=r)
    with pytest.raises(ValueError, match="schedule must be one of"):
        PSRLPolicy(b, schedule="weekly", rewards=r)
    with pytest.raises(ValueError, match="every must be a positive integer"):
        PSRLPolicy(b, schedule="steps", every=0, rewards=r)
    with pytest.raises(ValueError, match="discount must lie in"):
        ExploitPolicy(b, rewards=r, discount=1.0)
    with pytest.raises(ValueError, match="rewards are unknown to the agent"):
        ExploitPolicy(b)
    with pytest.raises(ValueError, match="rewards must be"):
        ExploitPolicy(b, rewards=r[:2])
    with pytest.raises(ValueError, match="delta must lie in"):
        UCRL2Policy(b, rewards=r, delta=2.0)
    with pytest.raises(ValueError, match="n_e must be a positive integer"):
        OptimisticADPPolicy(b, r_plus=10.0, n_e=0, rewards=r)
    with pytest.raises(TypeError, match="belief must be a DirichletBelief"):
        ExploitPolicy("counts", rewards=r)


def test_bandit_policies_need_a_bandit(belief):
    b, _ = belief
    with pytest.raises(ValueError, match="one-state env and a DirichletBelief with reward_model='beta'"):
        ThompsonSamplingPolicy(b)
    prior = bernoulli_bandit(3)
    ThompsonSamplingPolicy(DirichletBelief.from_prior(prior))


def test_ucrl2_refuses_terminal_states():
    """UCRL2 optimises the average reward of a communicating MDP: a terminal state ends the trial, and
    its undiscounted values would count what the env never pays after it. Refused, not planned."""
    from brl_envs.domains import russell_norvig

    prior = russell_norvig()
    b = DirichletBelief.from_prior(prior)
    TransformedEnv(TabularBAMDPEnv(prior, 2, seed=0), b)
    with pytest.raises(ValueError, match="UCRL2Policy: .*terminal states"):
        UCRL2Policy(b, rewards=known_rewards(prior, b))


@pytest.mark.parametrize("bad", [dict(max_iterations=0), dict(max_iterations=2.5), dict(max_iterations=True),
                                 dict(epsilon=float("inf")), dict(epsilon=True), dict(discount=True)])
def test_planner_settings_are_checked(belief, bad):
    """max_iterations=0 planned with no sweep at all on the compiled path (actions all 1 on Chain, return 12
    against 114); an infinite epsilon stopped after one sweep."""
    b, r = belief
    with pytest.raises(ValueError, match=next(iter(bad))):
        ExploitPolicy(b, rewards=r, **bad)


def test_planner_rewards_must_be_finite(belief):
    import torch

    b, r = belief
    for bad in (torch.full_like(r, float("nan")), r.clone().index_fill_(0, torch.tensor([0]), float("inf"))):
        with pytest.raises(ValueError, match="rewards must be finite"):
            ExploitPolicy(b, rewards=bad)
    for r_plus in (float("nan"), float("-inf"), float("inf")):
        with pytest.raises(ValueError, match="r_plus must be a finite number"):
            OptimisticADPPolicy(b, r_plus=r_plus, rewards=r)


def test_bamcp_settings_are_checked():
    from brl_envs.domains import double_loop
    from brl_torchrl.policies import BAMCPPolicy

    prior = double_loop()
    b = DirichletBelief.from_prior(prior)
    TransformedEnv(TabularBAMDPEnv(prior, 1, seed=0), b)
    r = known_rewards(prior, b)
    for bad, match in [(dict(rollout_lr=float("nan")), "rollout_lr"), (dict(rollout_lr=-5.0), "rollout_lr"),
                       (dict(rollout_lr=1.5), "rollout_lr"), (dict(exploration=float("inf")), "exploration"),
                       (dict(lazy_sampling="no"), "lazy_sampling")]:
        with pytest.raises(ValueError, match=match):
            BAMCPPolicy(b, rewards=r, num_simulations=20, **bad)
