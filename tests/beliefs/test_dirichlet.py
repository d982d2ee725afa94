"""DirichletBelief: closed-form posteriors with tying, reward posteriors, trial-start resets."""
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.envs import Compose, GymEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import bernoulli_bandit, chain, random_dirichlet_mdp, varibad_gridworld
from brl_torchrl.beliefs import DirichletBelief, ExplorationBonus, TransitionTying


def _step_sequence(env, actions):
    td = env.reset()
    out = []
    for a in actions:
        td["action"] = torch.full(env.batch_size, a, dtype=torch.long)
        td = env.step(td)
        out.append(td.clone())
        td = env.step_mdp(td)
    return torch.stack(out, -1)


@pytest.mark.parametrize("variant", ["tied", "semi", "full"])
def test_posterior_equals_the_closed_form(variant):
    prior = chain(prior=variant, alpha=0.5)
    belief = DirichletBelief.from_prior(prior, outputs=("counts", "mean"))
    env = TransformedEnv(TabularBAMDPEnv(prior, 3, horizon=None, seed=0), belief)
    actions = [0, 0, 1, 0, 0, 0, 1, 1, 0, 0, 0, 0]
    td = _step_sequence(env, actions)
    s = td["observation"]
    s2 = td["next", "observation"]
    a = torch.tensor(actions).expand(3, -1)
    counts = td["next", "transition_counts"][:, -1]
    for i in range(3):
        expected = torch.zeros_like(counts[i])
        for t in range(len(actions)):
            si, ai, s2i = int(s[i, t]), int(a[i, t]), int(s2[i, t])
            if variant == "full":
                g, k = si * 2 + ai, s2i
            else:
                g = 0 if variant == "tied" else ai
                intended = 0 if ai == 1 else min(si + 1, 4)
                slipped = 0 if ai == 0 else min(si + 1, 4)
                # outcome 0: the intended action was executed; 1: the other one (a slip)
                k = 0 if s2i == intended and not (si == 4 and ai == 0 and s2i == 0) else 1
                if intended == slipped:  # impossible in Chain: the two outcomes always differ
                    raise AssertionError
            expected[g, k] += 1
        torch.testing.assert_close(counts[i], expected)
    # posterior-mean model: (α + n) / Σ(α + n) over each (s, a)'s group, scattered to next states
    alpha = belief.posterior.prior_alpha + counts
    mean = td["next", "transition_mean"][:, -1]
    for i in range(3):
        for s_, a_ in [(0, 0), (3, 1), (4, 0)]:
            g = belief.posterior.group[s_, a_]
            row = torch.zeros(5)
            for k in range(belief.posterior.num_outcomes):
                if belief.posterior.valid[s_, a_, k]:
                    row[belief.posterior.successors[s_, a_, k]] += alpha[i, g, k]
            torch.testing.assert_close(mean[i, s_, a_], row / row.sum())


def test_tied_prior_shares_one_parameter():
    prior = chain(prior="tied")
    belief = DirichletBelief.from_prior(prior)
    assert (belief.posterior.num_groups, belief.posterior.num_outcomes) == (1, 2)
    assert belief.posterior.tying.num_groups == 1
    semi = DirichletBelief.from_prior(chain(prior="semi"))
    assert semi.posterior.num_groups == 2
    full = DirichletBelief.from_prior(chain(prior="full"))
    assert (full.posterior.num_groups, full.posterior.num_outcomes) == (10, 5)


def test_beta_reward_posterior():
    prior = bernoulli_bandit(2, alpha=2.0, beta=3.0)
    belief = DirichletBelief.from_prior(prior, outputs=("counts", "features"))
    assert belief.reward_model == "beta" and belief.posterior.reward_prior == (2.0, 3.0)
    env = TransformedEnv(TabularBAMDPEnv(prior, 5, horizon=20, seed=0), belief)
    td = _step_sequence(env, [0, 1, 1, 0, 1, 1, 1])
    r = td["next", "reward"].squeeze(-1)
    stats = td["next", "reward_stats"][:, -1, 0]  # [5, A, 2]
    for arm, pulls in ((0, [0, 3]), (1, [1, 2, 4, 5, 6])):
        wins = r[:, pulls].sum(-1)
        torch.testing.assert_close(stats[:, arm, 0], wins)
        torch.testing.assert_close(stats[:, arm, 1], len(pulls) - wins)
        mean = belief.posterior.reward_mean(td["next", "reward_stats"][:, -1])[:, 0, arm]
        torch.testing.assert_close(mean, (2 + wins) / (5 + len(pulls)))


def test_normal_gamma_reward_posterior_mean():
    prior = random_dirichlet_mdp()
    belief = DirichletBelief.from_prior(prior)
    assert belief.reward_model == "normal_gamma"
    env = TransformedEnv(TabularBAMDPEnv(prior, 2, horizon=50, seed=0), belief)
    td = _step_sequence(env, [3] * 10)
    stats = td["next", "reward_stats"][:, -1]
    s, r = td["observation"], td["next", "reward"].squeeze(-1)
    mu0, lam0, _, _ = belief.posterior.reward_prior
    for i in range(2):
        st0 = int(s[i, 0])
        sel = s[i] == st0
        n, total = sel.sum(), r[i][sel].sum()
        assert stats[i, st0, 3, 0] == n
        torch.testing.assert_close(belief.posterior.reward_mean(stats)[i, st0, 3],
                                   (lam0 * mu0 + total) / (lam0 + n))


def test_specs_with_k_inner_episodes_and_bonus():
    prior = chain(prior="semi")
    belief = DirichletBelief.from_prior(prior, outputs=("counts", "mean", "features"))
    env = TransformedEnv(TabularBAMDPEnv(prior, 6, tasks="prior", horizon=4, episodes_per_trial=3, seed=0),
                         Compose(belief, ExplorationBonus(2.0, belief=belief)))
    check_env_specs(env, seed=0)
    td = env.rollout(30, break_when_any_done=False)
    total = td["next", "transition_counts"].sum((-1, -2))
    # counts grow by one per step within a trial of 12 steps (3 inner episodes) and restart after it
    expected = torch.tensor([(t % 12) + 1 for t in range(30)], dtype=torch.float32)
    assert (total == expected).all()
    assert td["next", "belief"].shape == (6, 30, belief.posterior.feature_dim())


def _counts_state(td, belief):
    return td.get(belief.counts_key).clone()


@settings(max_examples=20, deadline=None)
@given(mask=st.lists(st.booleans(), min_size=5, max_size=5), steps=st.integers(1, 11))
def test_belief_reset_at_trial_start_only_under_partial_resets(mask, steps):
    prior = chain(prior="full")
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 5, tasks="prior", horizon=3, episodes_per_trial=4,
                                         seed=1), belief)
    td = env.reset()
    for _ in range(steps):
        td = env.step_mdp(env.step(env.rand_action(td)))
        # inner-episode ends never reset the belief: one count per step of the trial
        assert (td.get(belief.counts_key).sum((-1, -2)) == td["episode"] * 3 + env.base_env._t).all()
    before = _counts_state(td, belief)
    m = torch.tensor(mask)
    td.set("_reset", m.unsqueeze(-1))
    out = env.reset(td)
    after = out.get(belief.counts_key)
    assert (after[m] == 0).all()
    assert (after[~m] == before[~m]).all()


def test_gym_envs_with_discrete_spaces():
    for name, kw in (("FrozenLake-v1", {}), ("Taxi-v4", {"categorical_action_encoding": True})):
        env = TransformedEnv(GymEnv(name, **kw), DirichletBelief(outputs=("counts", "features")))
        check_env_specs(env, seed=0)
        td = env.rollout(8)
        assert td["next", "transition_counts"][-1].sum() == td.shape[0]
        env.close()


def test_refuses_envs_it_cannot_serve():
    with pytest.raises(ValueError, match="observation.*must be discrete.*Bounded"):
        TransformedEnv(GymEnv("Pendulum-v1"), DirichletBelief())
    with pytest.raises(ValueError, match="observation.*must be discrete"):
        TransformedEnv(TabularBAMDPEnv(varibad_gridworld(), 2, observation_mode="coords"),
                       DirichletBelief())
    with pytest.raises(ValueError, match="built for 5 states x 2 actions but the env has 16 x 4"):
        TransformedEnv(GymEnv("FrozenLake-v1"), DirichletBelief(5, 2))


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(prior_counts=0.0), "prior_counts must be > 0"),
        (dict(prior_counts=-1.0), "prior_counts must be > 0"),
        (dict(prior_counts=torch.full((10, 5), -0.5)), "prior_counts must be > 0"),
        (dict(prior_counts=torch.ones(3, 5)), r"\[G, K\] = \[10, 5\] tensor"),
        (dict(reward_model="poisson"), "reward_model must be one of"),
        (dict(reward_model="beta", reward_prior=(1.0, 0.0)), "must be > 0"),
        (dict(outputs=("counts", "histogram")), "outputs must be a non-empty subset"),
    ],
)
def test_bad_priors_and_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DirichletBelief(5, 2, **kwargs)


def test_bad_tying_maps():
    succ = torch.arange(5).expand(5, 2, 5).clone()
    group = torch.arange(10).view(5, 2)
    group[3, 1] = -1
    with pytest.raises(ValueError, match=r"\(s=3, a=1\) has no parameter group.*cover every transition"):
        TransitionTying(group, succ)
    bad = succ.clone()
    bad[0, 0] = -1
    with pytest.raises(ValueError, match=r"\(s=0, a=0\) has no possible next state"):
        TransitionTying(torch.arange(10).view(5, 2), bad)
    dup = succ.clone()
    dup[1, 0, 1] = 0
    with pytest.raises(ValueError, match="same next state for two outcomes"):
        TransitionTying(torch.arange(10).view(5, 2), dup)


def test_transition_outside_the_tying_map_is_reported():
    # a tying map that only allows staying put, on Chain
    tying = TransitionTying(torch.zeros(5, 2, dtype=torch.long), torch.arange(5).view(5, 1, 1).expand(5, 2, 1))
    env = TransformedEnv(TabularBAMDPEnv(chain(), 1, seed=0), DirichletBelief(tying=tying))
    td = env.reset()
    td["action"] = torch.zeros(1, dtype=torch.long)
    with pytest.raises(ValueError, match=r"observed transition \(s=0, a=0, s'=\d\) is impossible"):
        env.step(td)


def test_taxi_navigation_factoring():
    from brl_envs.domains import taxi
    from brl_torchrl.planning import value_iteration

    factored, plain = taxi(prior="factored"), taxi()
    vf = value_iteration(factored.true_mdp(), stop="sup", epsilon=1e-9)
    vp = value_iteration(plain.true_mdp(), stop="sup", epsilon=1e-9)
    torch.testing.assert_close(vf.values, vp.values)
    belief = DirichletBelief.from_prior(factored)
    assert belief.posterior.num_groups == 100 + 2 * 500  # 100 navigation groups, pick-up/drop-off per (s, a)
    env = TransformedEnv(TabularBAMDPEnv(factored, 8, horizon=200, seed=0), belief)
    td = env.rollout(50)
    nav = td["next", "transition_counts"][:, -1, :100].sum()
    moves = (td["action"] < 4).sum()
    assert nav == moves  # every navigation step lands in a shared group


@pytest.mark.parametrize("make", [lambda: DirichletBelief(), lambda: ExplorationBonus(1.0)])
def test_one_hot_bool_actions_are_read(make):
    """TabularBAMDPEnv(action_encoding="one_hot") has a bool OneHot action spec: reading it raised
    'argmax(): does not support bool input'. The counts equal those of the same moves given as indices."""
    check_env_specs(TransformedEnv(TabularBAMDPEnv(chain(), 2, seed=0, action_encoding="one_hot"), make()))
    hot = TransformedEnv(TabularBAMDPEnv(chain(), 2, seed=0, action_encoding="one_hot"), make())
    idx = TransformedEnv(TabularBAMDPEnv(chain(), 2, seed=0), make())
    forward = torch.tensor([[True, False], [True, False]])
    a = hot.rollout(6, lambda td: td.set("action", forward))
    b = idx.rollout(6, lambda td: td.set("action", torch.zeros(2, dtype=torch.long)))
    key = "transition_counts" if "transition_counts" in a["next"].keys() else "bonus_counts"
    assert torch.equal(a["next", key], b["next", key])
    assert a["next", key][:, -1].sum() == 12  # 6 steps in each of 2 sub-envs
