"""The belief planners' compiled per-step solve (numba) against their torch path: the same seeds
give the same actions, hence the same rewards, step for step."""
import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import chain
from brl_torchrl.beliefs import DirichletBelief
from brl_torchrl.policies import (BEBPolicy, ExploitPolicy, MBIEEBPolicy, OptimisticADPPolicy, PSRLPolicy,
                                  known_rewards)

AGENTS = {
    "exploit": lambda b, r, **kw: ExploitPolicy(b, rewards=r, seed=0, **kw),
    "beb": lambda b, r, **kw: BEBPolicy(b, 20.0, rewards=r, seed=0, **kw),
    "mbie_eb": lambda b, r, **kw: MBIEEBPolicy(b, 5.0, rewards=r, seed=0, **kw),
    "psrl_steps": lambda b, r, **kw: PSRLPolicy(b, schedule="steps", every=5, rewards=r, seed=0, **kw),
    "psrl_doubling": lambda b, r, **kw: PSRLPolicy(b, schedule="doubling", rewards=r, seed=0, **kw),
}


def rollout(name, steps=150, runs=32, reward_model=None, **kw):
    prior = chain(prior="full", alpha=0.2)
    belief = DirichletBelief.from_prior(prior) if reward_model is None else DirichletBelief.from_prior(
        prior, reward_model=reward_model)
    # the torch path end to end: the env's tensor step too (its compiled step draws the same numbers)
    env_backend = "torch" if kw.get("backend") == "torch" else "auto"
    env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=0, backend=env_backend), belief)
    rewards = known_rewards(prior, belief) if reward_model is None else None
    policy = AGENTS[name](belief, rewards, **kw)
    env = env.append_transform(get_env_transforms_from_module(policy))
    td = env.rollout(steps, policy, break_when_any_done=False)
    return td["next", "reward"], td["planner_values"]


@pytest.mark.parametrize("name", list(AGENTS))
def test_the_compiled_solve_takes_the_torch_paths_actions(name):
    ref, v_ref = rollout(name, backend="torch")
    got, v_got = rollout(name, backend="numba")
    assert torch.equal(got, ref)
    torch.testing.assert_close(v_got, v_ref, rtol=0, atol=1e-8)


def test_the_compiled_solve_with_a_learnt_reward_model():  # Chain pays 0, 2, 10: Normal-Gamma rewards
    ref, _ = rollout("beb", reward_model="normal_gamma", backend="torch")
    got, _ = rollout("beb", reward_model="normal_gamma", backend="numba")
    assert torch.equal(got, ref)


@pytest.mark.parametrize("name", ["beb", "psrl_steps"])
def test_policy_iteration_plans_on_the_exact_values(name):
    # exact V* instead of value iteration's ε-optimal midpoint: the values agree within ε/2 and the
    # actions (hence the chain's rewards) are those of value iteration except at near-ties
    vi, v_vi = rollout(name, backend="numba")
    pi, v_pi = rollout(name, backend="numba", solver="policy_iteration")
    torch.testing.assert_close(v_pi[:, :20], v_vi[:, :20], rtol=0, atol=1e-3)
    assert (pi == vi).float().mean() > 0.99


def test_bad_solver_settings_are_refused():
    with pytest.raises(ValueError, match="solver must be one of"):
        rollout("beb", steps=1, solver="simplex")
    with pytest.raises(ValueError, match="backend must be one of"):
        rollout("beb", steps=1, backend="gpu")


def test_without_numba_auto_takes_the_torch_path_and_numba_is_refused(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else real(name, *a))
    ref, _ = rollout("psrl_steps", steps=30, backend="torch")
    got, _ = rollout("psrl_steps", steps=30, backend="auto")
    assert torch.equal(got, ref)
    with pytest.raises(ValueError, match="needs the numba package"):
        rollout("beb", steps=2, backend="numba")


def test_the_compiled_action_choice_breaks_ties_as_random_argmax():
    """``greedy_at``'s compiled loop takes ``random_argmax``'s action on the same uniforms: exact ties,
    near ties within the tolerance, infinite and NaN rows."""
    pytest.importorskip("numba")
    from brl_torchrl.policies._base import greedy_at, random_argmax

    gen = torch.Generator().manual_seed(1)
    q = torch.randint(0, 3, (500, 4, 3), generator=gen).to(torch.float64)  # many exact ties
    q[:50] += 1e-12 * torch.rand(50, 4, 3, generator=gen, dtype=torch.float64)  # ties within the tolerance
    q[50:60, :, 1] = float("inf")
    q[60:70] = float("-inf")
    q[70:80, :, 2] = float("nan")
    s = torch.randint(0, 4, (500,), generator=gen)
    picks = []
    for compiled in (True, False):
        g = torch.Generator().manual_seed(7)
        picks.append(torch.stack([greedy_at(q, s, g, compiled=compiled) for _ in range(20)]))
    g = torch.Generator().manual_seed(7)
    ref = torch.stack([random_argmax(q[torch.arange(500), s], g) for _ in range(20)])
    assert torch.equal(picks[0], ref) and torch.equal(picks[1], ref)
    assert (picks[0][:, 100:] != picks[0][0, 100:]).any()  # ties were broken differently across draws
    # a state outside q, or fewer rows than states: refused, never read past the end
    with pytest.raises(IndexError, match=r"greedy_at: states \(500,\) in \[0, 4\)"):
        greedy_at(q, torch.full((500,), 4), g)
    with pytest.raises(IndexError, match="one state per row"):
        greedy_at(q[:10], s, g)


TERMINAL_AGENTS = {
    "exploit": lambda b, r, **kw: ExploitPolicy(b, rewards=r, seed=0, epsilon=1e-9, **kw),
    "beb": lambda b, r, **kw: BEBPolicy(b, 0.0, rewards=r, seed=0, epsilon=1e-9, **kw),
    "mbie_eb": lambda b, r, **kw: MBIEEBPolicy(b, 0.0, rewards=r, seed=0, epsilon=1e-9, **kw),
    "psrl": lambda b, r, **kw: PSRLPolicy(b, schedule="steps", every=1000, rewards=r, seed=0, epsilon=1e-9, **kw),
    "adp": lambda b, r, **kw: OptimisticADPPolicy(b, r_plus=1.0, n_e=1, rewards=r, seed=0, epsilon=1e-9,
                                                  **{k: v for k, v in kw.items() if k != "backend"}),
}


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("name", list(TERMINAL_AGENTS))
def test_the_planners_stop_at_terminal_states(name, backend):
    """A terminal state is worth 0 (the episode ends there): the planners' values there are 0, and the
    posterior-mean planners' start value is that of the posterior-mean MDP solved with its terminal states."""
    from brl_envs.domains import russell_norvig
    from brl_torchrl.planning import SparseTabularMDP, value_iteration

    prior = russell_norvig()
    belief = DirichletBelief.from_prior(prior)
    rewards = known_rewards(prior, belief)
    env = TransformedEnv(TabularBAMDPEnv(prior, 2, seed=0, tasks="true"), belief)
    policy = TERMINAL_AGENTS[name](belief, rewards, discount=0.95, backend=backend)
    env = env.append_transform(get_env_transforms_from_module(policy))
    td = env.reset()
    policy(td)
    v = td["next", "planner_values"]
    assert bool(prior.terminal.any()) and float(v[:, prior.terminal].abs().max()) == 0.0
    if name in ("exploit", "beb", "mbie_eb"):  # a bonus of weight 0: the posterior mean
        post = belief.posterior
        mdp = SparseTabularMDP(post.successors, post.mean_probs(td["transition_counts"].double()),
                               rewards.expand(2, *rewards.shape), terminal=post.terminal, discount=0.95)
        ref = value_iteration(mdp, epsilon=1e-10).values
        torch.testing.assert_close(v.double(), ref, rtol=0, atol=1e-6)
