"""The batched BAMDP env: specs, trial semantics, partial resets, seeding, devices, errors."""
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy, check_env_specs

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import (
    bernoulli_bandit,
    chain,
    dearden_maze,
    generalised_chain,
    random_dirichlet_mdp,
    russell_norvig,
    taxi,
    varibad_gridworld,
)

CONFIGS = {
    "chain-tied-k3": (chain(prior="tied"), dict(tasks="prior", horizon=7, episodes_per_trial=3)),
    "chain-true-onehot": (chain(), dict(observation_mode="one_hot", horizon=20)),
    "gridworld-coords-task": (varibad_gridworld(), dict(horizon=15, episodes_per_trial=4,
                                                        observation_mode="coords", expose_task=True)),
    "maze-onehot-actions": (dearden_maze(), dict(horizon=30, action_encoding="one_hot")),
    "taxi-terminal": (taxi(), dict(horizon=40, episodes_per_trial=2)),
    "4x3-terminal": (russell_norvig(), dict(horizon=50, episodes_per_trial=2)),
    "bandit": (bernoulli_bandit(3), dict(horizon=5, episodes_per_trial=2, expose_task=True)),
    "random-mdp-gaussian": (random_dirichlet_mdp(), dict(horizon=20)),
    "bbrl-gc": (generalised_chain(), dict(horizon=25)),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_check_env_specs(name):
    prior, kw = CONFIGS[name]
    env = TabularBAMDPEnv(prior, 8, seed=0, **kw)
    check_env_specs(env, seed=0)
    td = env.rollout(60, break_when_any_done=False)
    assert env.observation_spec.is_in(td[..., -1]["next"].select(*env.observation_spec.keys()))


def test_inner_episode_boundary_resets_state_and_keeps_task():
    k, H = 3, 6
    env = TabularBAMDPEnv(chain(prior="tied"), 64, tasks="prior", horizon=H, episodes_per_trial=k,
                          expose_task=True, seed=1)
    td = env.rollout(k * H, break_when_any_done=False)
    nxt = td["next"]
    inner = nxt["inner_done"].squeeze(-1)
    # inner episodes end exactly every H steps; the trial ends after k of them
    expected = torch.zeros(k * H, dtype=torch.bool)
    expected[H - 1 :: H] = True
    assert (inner == expected).all()
    done = nxt["done"].squeeze(-1)
    assert done[:, : k * H - 1].sum() == 0 and done[:, -1].all()
    assert nxt["truncated"][:, -1].all() and not nxt["terminated"].any()
    # the state is reset to the start inside the same step; final_observation keeps the real one
    at_boundary = nxt["observation"][:, expected[:-1].nonzero().squeeze(-1)]
    assert (at_boundary == 0).all()
    moved = nxt["final_observation"][:, H - 1] != nxt["observation"][:, H - 1]
    assert moved.any()
    # the task is the same in every step of the trial, and differs across sub-envs
    task = nxt["task"]
    assert (task == task[:, :1]).all()
    assert task[:, 0].unique(dim=0).shape[0] > 1
    assert nxt["episode"][:, -2].eq(k - 1).all() and nxt["episode"][:, 0].eq(0).all()


def test_terminal_states_end_the_inner_episode():
    env = TabularBAMDPEnv(russell_norvig(), 256, horizon=None, episodes_per_trial=2, seed=0)
    td = env.rollout(400, break_when_any_done=False)
    nxt = td["next"]
    terminal = env.prior.terminal
    ended = nxt["inner_done"].squeeze(-1)
    hit = terminal[nxt["final_observation"]]
    assert (ended == hit).all()
    assert ended.any()
    # the reward on entering a terminal cell includes its +1 / -1
    r = nxt["reward"].squeeze(-1)[ended]
    near = ((r - 0.96).abs() < 1e-6) | ((r + 1.04).abs() < 1e-6)
    assert near.all()


def test_transitions_follow_the_model():
    env = TabularBAMDPEnv(chain(), 4096, horizon=None, seed=0)
    env.reset()
    fwd = TensorDict({"action": torch.zeros(4096, dtype=torch.long)}, batch_size=[4096])
    counts = torch.zeros(2)
    for _ in range(20):
        td = env.step(fwd.clone())
        s2 = td["next", "observation"]
        slip = s2 == 0
        counts += torch.tensor([slip.sum(), (~slip).sum()], dtype=torch.float)
        # rewards are those of the executed action: 2 when sent back to 0
        assert (td["next", "reward"].squeeze(-1)[slip] == 2).all()
        fwd = TensorDict({"action": torch.zeros(4096, dtype=torch.long)}, batch_size=[4096])
    p_slip = counts[0] / counts.sum()
    assert abs(p_slip.item() - 0.2) < 0.01  # 81920 draws: sd 0.0014


def test_bandit_rewards_are_bernoulli_with_the_task_means():
    env = TabularBAMDPEnv(bernoulli_bandit(2), 2000, horizon=50, expose_task=True, seed=0)
    from tensordict.nn import TensorDictModule

    arm0 = TensorDictModule(lambda obs: torch.zeros_like(obs), in_keys=["observation"],
                            out_keys=["action"])
    td = env.rollout(50, policy=arm0)
    r = td["next", "reward"].squeeze(-1)
    assert set(r.unique().tolist()) <= {0.0, 1.0}
    means = td["next", "task"][:, 0, 0]
    err = (r.mean(-1) - means).abs().mean()
    assert err.item() < 0.08  # each arm mean from 50 draws


def test_seeded_runs_repeat_exactly():
    def run(seed):
        env = TabularBAMDPEnv(chain(prior="full"), 32, tasks="prior", horizon=10,
                              episodes_per_trial=2, expose_task=True)
        env.set_seed(seed)
        torch.manual_seed(0)  # the random policy draws from the global generator
        return env.rollout(50, break_when_any_done=False)

    a, b, c = run(7), run(7), run(8)
    assert (a == b).all()
    assert not (a["next", "observation"] == c["next", "observation"]).all()


def _state(env):
    return env._state.clone(), env._episode.clone(), env._t.clone(), env.current_tasks().clone()


@settings(max_examples=25, deadline=None)
@given(mask=st.lists(st.booleans(), min_size=6, max_size=6), steps=st.integers(1, 12))
def test_partial_resets_touch_only_the_masked_sub_envs(mask, steps):
    env = TabularBAMDPEnv(chain(prior="tied"), 6, tasks="prior", horizon=4, episodes_per_trial=3,
                          expose_task=True, seed=3)
    td = env.reset()
    for _ in range(steps):
        td = env.step_mdp(env.step(env.rand_action(td)))
    state, episode, t, task = _state(env)
    m = torch.tensor(mask)
    td.set("_reset", m.unsqueeze(-1))
    out = env.reset(td)
    s2, e2, t2, task2 = _state(env)
    assert (s2[~m] == state[~m]).all() and (e2[~m] == episode[~m]).all()
    assert (t2[~m] == t[~m]).all() and (task2[~m] == task[~m]).all()
    assert (s2[m] == 0).all() and (e2[m] == 0).all() and (t2[m] == 0).all()
    assert (out["observation"][m] == 0).all()
    assert not out["done"][m].any()  # the others keep their previous values


def test_collector_resets_sub_envs_at_trial_ends_only():
    env = TabularBAMDPEnv(chain(prior="semi"), 16, tasks="prior", horizon=5, episodes_per_trial=2,
                          expose_task=True, seed=0)
    col = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=16 * 25,
                    total_frames=16 * 50, auto_register_policy_transforms=False)
    batches = list(col)
    col.shutdown()
    data = torch.cat(batches, -1)
    assert data.shape == (16, 50)
    done = data["next", "done"].squeeze(-1)
    assert done.sum() == 16 * 5  # a trial is 10 steps
    task = data["task"]
    # within a trial the task is constant; a new trial (after done) may draw a new one
    for i in range(9):
        assert (task[:, i] == task[:, i + 1]).all()
    assert (task[:, 10] != task[:, 9]).any()
    assert (data["episode"][:, 10] == 0).all() and (data["episode"][:, 5] == 1).all()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_runs_on_cuda():
    env = TabularBAMDPEnv(dearden_maze(), 1024, horizon=50, device="cuda", seed=0)
    check_env_specs(env)
    td = env.rollout(20)
    assert td.device.type == "cuda"


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(num_envs=0), "num_envs must be a positive integer"),
        (dict(horizon=0), "horizon must be a positive integer or None"),
        (dict(episodes_per_trial=1.5), "episodes_per_trial must be a positive integer"),
        (dict(observation_mode="pixels"), "observation_mode must be one of"),
        (dict(action_encoding="binary"), "action_encoding must be"),
        (dict(tasks="random"), "tasks must be 'auto', 'prior' or 'true'"),
    ],
)
def test_bad_arguments(kwargs, match):
    args = dict(num_envs=4)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TabularBAMDPEnv(chain(), **args)


def test_bad_arguments_that_depend_on_the_domain():
    with pytest.raises(ValueError, match="needs a grid domain; chain-full has no coordinates"):
        TabularBAMDPEnv(chain(), 2, observation_mode="coords")
    with pytest.raises(ValueError, match="has no true MDP"):
        TabularBAMDPEnv(bernoulli_bandit(2), 2, tasks="true")
    with pytest.raises(TypeError, match="prior must be a TabularPrior"):
        TabularBAMDPEnv("chain", 2)


def test_set_tasks_puts_sub_envs_on_given_goals_until_their_next_trial():
    from brl_envs.domains import varibad_gridworld

    prior = varibad_gridworld()
    env = TabularBAMDPEnv(prior, num_envs=21, episodes_per_trial=1, horizon=15, expose_task=True, seed=0)
    env.reset()
    env.set_tasks(prior.task_for_goals(prior.goal_cells))
    assert torch.equal(env.current_tasks()[:, 0].long(), prior.goal_cells)
    # two steps up from (0, 0) reach cell (0, 2) = 2: only the sub-env whose goal is 2 is paid +1
    td = env.reset()
    env.set_tasks(prior.task_for_goals(prior.goal_cells))
    for _ in range(2):
        td["action"] = torch.ones(21, dtype=torch.long)
        td = env.step(td)
        reward = td["next", "reward"].squeeze(-1)
        td = td["next"]
    assert torch.equal(reward == 1.0, prior.goal_cells == 2)
    with pytest.raises(ValueError, match="batch size"):
        env.set_tasks(prior.task_for_goals(prior.goal_cells[:3]))
    two = prior.task_for_goals(prior.goal_cells[:2])
    for ids, match in (([0, -1], r"env_ids must lie in 0\.\.20 \(the env's sub-envs\), got \[-1\]"),
                       ([3, 21], r"got \[21\]"), ([4, 4], "env_ids must be distinct"),
                       (torch.tensor([0.0, 1.0]), "env_ids must be integer indices")):
        with pytest.raises(ValueError, match=match):
            env.set_tasks(two, env_ids=ids)
    env.set_tasks(two, env_ids=[20, 0])
    assert env.current_tasks()[[20, 0], 0].long().tolist() == prior.goal_cells[:2].tolist()
    fixed = TabularBAMDPEnv(chain(), num_envs=2, tasks="true")
    with pytest.raises(ValueError, match="tasks='prior'"):
        fixed.set_tasks(chain().sample(2))


# ---------------------------------------------------------------- bad input where it enters
@pytest.mark.parametrize("bad", [2, 7, -1])
def test_an_action_outside_the_spec_is_refused_not_executed(bad):
    env = TabularBAMDPEnv(chain(), 3, seed=0)
    td = env.reset()
    td["action"] = torch.tensor([0, bad, 1])
    with pytest.raises(ValueError, match=r"action must lie in \[0, 2\)"):
        env.step(td)


def test_a_one_hot_action_that_is_not_one_hot_is_refused():
    env = TabularBAMDPEnv(chain(), 2, action_encoding="one_hot", seed=0)
    td = env.reset()
    td["action"] = torch.tensor([[1, 1], [0, 0]])
    with pytest.raises(ValueError, match="one-hot"):
        env.step(td)


def test_random_mdp_reward_prior_parameters_set_the_noise_scale():
    # a = b large: precision τ ~ Gamma(a, rate a) ≈ 1, so the noise std is 1 and μ ~ N(μ0, 1/λ)
    gen = torch.Generator().manual_seed(0)
    mu, std = random_dirichlet_mdp(reward_mu0=2.0, reward_lam=4.0, reward_a=1e6, reward_b=1e6).reward_prior.sample(
        (2000,), gen, (10, 5))
    torch.testing.assert_close(std, torch.ones_like(std), rtol=0, atol=0.01)
    assert abs(mu.mean().item() - 2.0) < 0.01 and abs(mu.std().item() - 0.5) < 0.01
    # the default (a = b = 1) draws the precision from Exp(1): heavy-tailed noise scales
    _, std1 = random_dirichlet_mdp().reward_prior.sample((2000,), gen, (10, 5))
    assert std1.max() > 10 and 0.5 < std1.median() < 1.5


@pytest.mark.parametrize("make, kwargs", [
    (lambda: chain(prior="tied"), {}),  # no noise, fixed start, continuing
    (lambda: bernoulli_bandit(3), {"episodes_per_trial": 1, "horizon": 7, "tasks": "prior"}),  # Bernoulli rewards
    (lambda: random_dirichlet_mdp(), {"episodes_per_trial": 3, "horizon": 5, "tasks": "prior"}),  # Gaussian
    (lambda: varibad_gridworld(), {"episodes_per_trial": 4, "horizon": 15, "tasks": "prior",
                                   "observation_mode": "coords", "start": "uniform"}),  # random restarts
    (lambda: russell_norvig(), {"episodes_per_trial": 5, "horizon": 30}),  # terminal states
])
def test_compiled_step_takes_the_torch_steps_trajectories(make, kwargs):
    """The compiled step (numba) draws the same random numbers in the same order and gives the same
    observations, rewards, inner-episode ends and trial ends as the tensor step, bit for bit."""
    pytest.importorskip("numba")
    envs = [TabularBAMDPEnv(make(), 16, backend=b, seed=3, **kwargs) for b in ("torch", "numba")]
    assert envs[0]._compiled is None and envs[1]._compiled is not None
    gen = torch.Generator().manual_seed(0)
    tds = [env.reset() for env in envs]
    steps = 0
    for _ in range(120):
        action = torch.randint(envs[0].num_actions, (16,), generator=gen)
        outs = []
        for i, env in enumerate(envs):
            out, tds[i] = env.step_and_maybe_reset(tds[i].set("action", action.clone()))
            outs.append(out["next"])
        for key in ("observation", "final_observation", "reward", "inner_done", "episode", "done", "terminated",
                    "truncated"):
            assert torch.equal(outs[0][key], outs[1][key]), key
            assert outs[0][key].dtype == outs[1][key].dtype, key
        steps += int(outs[0]["inner_done"].sum())
    assert steps > 0 or "horizon" not in kwargs  # the check crossed inner-episode ends


def test_backend_is_checked():
    with pytest.raises(ValueError, match="backend must be one of"):
        TabularBAMDPEnv(chain(), 2, backend="cuda")


@pytest.mark.parametrize("backend", ["torch", "auto"])
@pytest.mark.parametrize("observation_mode", ["index", "coords"])
def test_a_reset_leaves_the_stored_outputs_of_earlier_steps_alone(backend, observation_mode):
    """A trial's last step returns the state reached and the last episode's index; the reset that
    follows must not write the start state or episode 0 into those stored outputs (``env.rollout``
    keeps the step's tensors, it does not copy them)."""
    env = TabularBAMDPEnv(varibad_gridworld(), 4, episodes_per_trial=2, horizon=4, tasks="prior", seed=0,
                          observation_mode=observation_mode, backend=backend)
    right = TensorDictModule(lambda obs: torch.full((4,), 2), in_keys=["observation"], out_keys=["action"])
    td = env.rollout(20, right, break_when_any_done=False)
    end = td["next", "done"].squeeze(-1)
    assert end.sum() == 8  # two trials of 8 steps ended in each sub-env
    assert torch.equal(td["next", "observation"][end], td["next", "final_observation"][end])
    assert (td["next", "episode"][end] == 1).all()
    start = env.prior.coords[0] if observation_mode == "coords" else torch.tensor(0)
    assert not (td["next", "observation"][end] == start).all()  # moving right leaves the start cell


def test_task_mdp_reports_the_start_distribution_the_env_draws_from():
    from brl_torchrl.planning import value_iteration

    prior = chain()
    env = TabularBAMDPEnv(prior, 4000, start="uniform", tasks="true", seed=0)
    starts = env.reset()["observation"].reshape(-1)
    mdp = env.task_mdp(discount=0.95)
    empirical = torch.bincount(starts, minlength=5).double() / starts.numel()
    torch.testing.assert_close(mdp.initial, torch.full_like(mdp.initial, 0.2))
    assert float((empirical - mdp.initial[0]).abs().max()) < 0.03
    res = value_iteration(mdp, epsilon=1e-10)
    # the value of a uniform start is the mean of the states' values, not the value of state 0
    torch.testing.assert_close(res.value_from_start(mdp), res.values.mean(-1))
    assert torch.equal(TabularBAMDPEnv(prior, 1, tasks="true").task_mdp().initial.reshape(-1),
                       prior.initial.to(torch.float64))


@pytest.mark.parametrize("backend", ["auto", "torch"])
def test_a_fractional_action_is_refused_not_truncated(backend):
    """An index action of 1.9 was truncated to 1 by the compiled step (the torch step raised an IndexError);
    a one-hot action [1.7, 0.2] was read as action 0."""
    env = TabularBAMDPEnv(chain(), 2, seed=0, backend=backend)
    td = env.reset()
    with pytest.raises(ValueError, match="integer"):
        env.step(td.set("action", torch.tensor([1.9, 0.0])))
    hot = TabularBAMDPEnv(chain(), 1, seed=0, backend=backend, action_encoding="one_hot")
    td = hot.reset()
    with pytest.raises(ValueError, match="one-hot"):
        hot.step(td.set("action", torch.tensor([[1.7, 0.2]])))
    out = hot.step(hot.reset().set("action", torch.tensor([[1.0, 0.0]])))  # a float one-hot of 0s and 1s is fine
    assert out["next", "reward"].shape == (1, 1)
