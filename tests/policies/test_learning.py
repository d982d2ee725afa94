"""Learning behaviour with small budgets and fixed seeds (the full protocols are in the
`classical` recipe). Reference numbers: docs/domains.md."""
import torch
from torchrl.envs import TransformedEnv
from torchrl.modules.utils import get_env_transforms_from_module

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import bernoulli_bandit, chain, double_loop, riverswim
from brl_torchrl.beliefs import DirichletBelief, TransitionTying
from brl_torchrl.losses import QLearningLoss
from brl_torchrl.modules import TabularQFunction
from brl_torchrl.planning import average_reward
from brl_torchrl.policies import (
    BayesOptimalBanditPolicy,
    BEBPolicy,
    ExploitPolicy,
    PSRLPolicy,
    ThompsonSamplingPolicy,
    UCRL2Policy,
    known_rewards,
)


def _attach(env, policy):
    """The env with the InitTracker and the state primer that the policy needs."""
    return env.append_transform(get_env_transforms_from_module(policy))


CHAIN_OPTIMUM = 3665.83  # 1000-step optimum from s0


def _total_reward(prior, belief, policy, runs, steps, seed=0):
    env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=seed), belief)
    td = _attach(env, policy).rollout(steps, policy, break_when_any_done=False)
    return td["next", "reward"].sum((1, 2))


def _q_learning_total(runs, steps, epsilon=0.1, lr=0.1, seed=0):
    """ε-greedy Q-learning, one table per run, through the TorchRL loss and an SGD step."""
    g = torch.Generator().manual_seed(seed)
    env = TabularBAMDPEnv(chain(), runs, seed=seed)
    q = TabularQFunction(5, 2, num_tables=runs, tie_noise=1e-3, generator=g)
    loss = QLearningLoss(q, gamma=0.95)
    opt = torch.optim.SGD(q.parameters(), lr=lr)
    td, total = env.reset(), torch.zeros(runs)
    for _ in range(steps):
        with torch.no_grad():
            a = q(td["observation"]).argmax(-1)
        explore = torch.rand(runs, generator=g) < epsilon
        td["action"] = torch.where(explore, torch.randint(2, (runs,), generator=g), a)
        td = env.step(td)
        opt.zero_grad()
        loss(td)["loss_td"].backward()
        opt.step()
        total += td["next", "reward"].squeeze(-1)
        td = env.step_mdp(td)
    return total


def test_chain_psrl_and_beb_approach_the_optimum_exploit_and_q_learning_fall_short():
    prior = chain(prior="full", alpha=0.2)
    runs, steps = 60, 1000

    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=0), belief)
    r = known_rewards(prior, belief)
    results = {}
    for name, policy in [
        ("psrl", PSRLPolicy(belief, schedule="steps", every=5, rewards=r, seed=0)),
        ("beb", BEBPolicy(belief, 20.0, rewards=r, seed=0)),
        ("exploit", ExploitPolicy(belief, rewards=r, seed=0)),
    ]:
        td = _attach(env, policy).rollout(steps, policy, break_when_any_done=False)
        results[name] = td["next", "reward"].sum((1, 2)).mean().item()
    results["q_learning"] = _q_learning_total(runs, steps).mean().item()
    assert results["beb"] > 0.9 * CHAIN_OPTIMUM, results
    assert results["psrl"] > 0.8 * CHAIN_OPTIMUM, results
    assert results["exploit"] < 0.7 * CHAIN_OPTIMUM, results
    assert results["q_learning"] < 0.7 * CHAIN_OPTIMUM, results


def test_psrl_regret_on_riverswim_is_far_below_ucrl2():
    prior = riverswim()
    gain = average_reward(prior.true_mdp()).gain.item()
    steps, runs = 2000, 10
    regrets = {}
    for name in ("psrl", "ucrl2"):
        belief = DirichletBelief(tying=TransitionTying.full(6, 2), prior_counts=1 / 6)
        env = TransformedEnv(TabularBAMDPEnv(prior, runs, seed=0), belief)
        r = known_rewards(prior, belief)
        policy = (PSRLPolicy(belief, schedule="steps", every=20, rewards=r, seed=0) if name == "psrl"
                  else UCRL2Policy(belief, rewards=r, seed=0))
        td = _attach(env, policy).rollout(steps, policy, break_when_any_done=False)
        total = td["next", "reward"].sum((1, 2))
        regrets[name] = steps * gain - total.mean().item()
    assert regrets["psrl"] < 150, regrets
    assert regrets["ucrl2"] > 4 * regrets["psrl"], regrets


def test_beb_on_double_loop_lands_near_the_published_band():
    """Guez et al. (2012) report BEB near 386 per 1000 steps (approximate, used as a band)."""
    prior = double_loop()
    belief = DirichletBelief(tying=TransitionTying.full(9, 2), prior_counts=1 / 9)
    policy = BEBPolicy(belief, 1.0, rewards=known_rewards(prior, belief), seed=0)
    total = _total_reward(prior, belief, policy, runs=10, steps=1000)
    assert 360 <= total.mean().item() <= 400
    # the optimum is 400. With the rewards of (s, a) paid on every successor a sampled model may draw
    # (as the domain defines them), the diffuse Dirichlet(1/9) prior makes even the greedy agent try the
    # long loop: exploit lands in the same band (it locked onto the short loop, ~250, only while the
    # loop ends' rewards were missing on the successors the true model lacks)
    belief2 = DirichletBelief(tying=TransitionTying.full(9, 2), prior_counts=1 / 9)
    exploit = ExploitPolicy(belief2, rewards=known_rewards(prior, belief2), seed=0)
    assert _total_reward(prior, belief2, exploit, runs=10, steps=1000).mean() > 360


def test_bayes_optimal_bandit_policy_earns_the_exact_value():
    prior = bernoulli_bandit(2)
    T, runs = 10, 20000
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, runs, horizon=T, seed=3), belief)
    total = env.rollout(T, BayesOptimalBanditPolicy(belief, T, seed=0))["next", "reward"].sum((1, 2))
    ci = 1.96 * total.std().item() / runs**0.5
    assert abs(total.mean().item() - 6.021786) < ci + 1e-3
    belief2 = DirichletBelief.from_prior(prior)
    env2 = TransformedEnv(TabularBAMDPEnv(prior, runs, horizon=T, seed=3), belief2)
    ts = env2.rollout(T, ThompsonSamplingPolicy(belief2, seed=0))["next", "reward"].sum((1, 2))
    assert ts.mean().item() < 6.021786 - 2 * ci  # Thompson sampling is not Bayes-optimal


def test_ucb1_tries_every_arm_first_then_is_better_than_random():
    prior = bernoulli_bandit(3)
    belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(TabularBAMDPEnv(prior, 4000, horizon=50, seed=0), belief)
    from brl_torchrl.policies import UCB1Policy

    td = env.rollout(50, UCB1Policy(belief, seed=0))
    first = td["action"][:, :3].sort(-1).values
    assert (first == torch.arange(3)).all()  # each untried arm once, in some order
    total = td["next", "reward"].sum((1, 2)).mean().item()
    assert total > 0.5 * 50 + 5  # random play earns 25 on average
