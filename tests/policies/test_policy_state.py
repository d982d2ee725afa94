"""Per-sub-env policy state lives in the tensordict: the same returns in one process and across the
workers of a ParallelEnv, and a partial reset restarts only the reset sub-env's state."""
from functools import partial

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv, SerialEnv, TransformedEnv, check_env_specs
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.policies import BAMCPPolicy, PSRLPolicy, known_rewards

PRIOR = chain(prior="tied")
POLICIES = {
    "psrl": lambda belief: PSRLPolicy(belief, schedule="steps", every=3,
                                      rewards=known_rewards(PRIOR, belief), seed=0),
    "bamcp": lambda belief: BAMCPPolicy(belief, rewards=known_rewards(PRIOR, belief), num_simulations=30,
                                        max_depth=8, seed=0),
}


def _collect(batched, name):
    # two workers of 3 sub-envs, trials of 2 inner episodes x 5 steps: the collector resets the
    # trials while collecting, so the policies' state restarts several times
    fns = [partial(TabularBAMDPEnv, PRIOR, 3, episodes_per_trial=2, horizon=5, tasks="prior", seed=s)
           for s in (0, 1)]
    base = batched(2, fns)
    belief = DirichletBelief.from_prior(PRIOR)
    env = TransformedEnv(base, belief)
    policy = POLICIES[name](belief)
    collector = Collector(env, policy, frames_per_batch=6 * 8, total_frames=6 * 32,
                          auto_register_policy_transforms=True)
    batches = [b.clone() for b in collector]
    collector.shutdown()
    return torch.cat([b["next", "reward"] for b in batches]), torch.cat([b["action"] for b in batches])


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_parallel_workers_give_the_same_returns_as_one_process(name):
    rewards_serial, actions_serial = _collect(SerialEnv, name)
    rewards_parallel, actions_parallel = _collect(partial(ParallelEnv, mp_start_method="spawn"), name)
    assert torch.equal(actions_serial, actions_parallel)
    assert torch.equal(rewards_serial, rewards_parallel)
    assert rewards_serial.abs().sum() > 0  # the runs did collect rewards


def _psrl_env(n=4):
    belief = DirichletBelief.from_prior(PRIOR)
    env = TransformedEnv(TabularBAMDPEnv(PRIOR, n, episodes_per_trial=1, horizon=50, tasks="prior", seed=3),
                         belief)
    policy = PSRLPolicy(belief, schedule="steps", every=1000, rewards=known_rewards(PRIOR, belief), seed=1)
    return env.append_transform(get_env_transforms_from_module(policy)), policy


def test_policy_state_is_declared_for_check_env_specs():
    env, _ = _psrl_env()
    check_env_specs(env)
    keys = {"psrl_q", "psrl_total_at", "planner_values", "is_init"}  # the "steps" schedule's state
    assert keys <= set(env.observation_spec.keys())


def test_a_partial_reset_redraws_only_that_sub_envs_psrl_sample():
    env, policy = _psrl_env()
    td = env.reset()
    samples = []
    for _ in range(4):
        td = policy(td)
        samples.append(td["next", "psrl_q"].clone())
        td = env.step_mdp(env.step(td))
    # one sample per trial: no resampling within the trial (every=1000)
    assert all(torch.equal(samples[0], s) for s in samples)
    before = samples[-1]
    td["_reset"] = torch.tensor([True, False, False, False]).unsqueeze(-1)
    td = env.reset(td)
    assert td["is_init"].squeeze(-1).tolist() == [True, False, False, False]
    assert (td["transition_counts"][0] == 0).all() and (td["transition_counts"][1:].sum((-1, -2)) == 4).all()
    td = policy(td)
    after = td["next", "psrl_q"]
    assert torch.equal(after[1:], before[1:])  # untouched sub-envs keep their sample
    assert not torch.equal(after[0], before[0])  # the reset one drew a new MDP from the prior
    assert td["next", "psrl_total_at"].tolist() == [0.0, 0.0, 0.0, 0.0]


def test_a_policy_without_its_state_in_the_env_is_refused():
    belief = DirichletBelief.from_prior(PRIOR)
    env = TransformedEnv(TabularBAMDPEnv(PRIOR, 2, seed=0), belief)
    policy = PSRLPolicy(belief, rewards=known_rewards(PRIOR, belief), seed=0)
    with pytest.raises(RuntimeError, match="make_tensordict_primer"):
        env.rollout(2, policy)
