"""Builders of the classical comparison recipe: envs, beliefs, agents, criteria."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.modules import EGreedyModule, QValueActor

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import DOMAINS
from brl_torchrl.beliefs import DirichletBelief, TransitionTying
from brl_torchrl.losses import BayesianQLearningLoss, QLearningLoss
from brl_torchrl.modules import BoltzmannActionSelector, NormalGammaQTable, TabularQFunction
from brl_torchrl.planning import average_reward, finite_horizon
from brl_torchrl.planning.beetle import BeetleSolver
from brl_torchrl.policies import (
    BAMCPPolicy,
    BayesOptimalBanditPolicy,
    BeetlePolicy,
    BFS3Policy,
    BEBPolicy,
    ExploitPolicy,
    GittinsPolicy,
    MBIEEBPolicy,
    MyopicVPIPolicy,
    OptimisticADPPolicy,
    PSRLPolicy,
    QValueSamplingPolicy,
    ThompsonSamplingPolicy,
    UCB1Policy,
    UCRL2Policy,
    known_rewards,
)

CRITERIA = ("total", "regret", "discounted")
BELIEFS = ("prior", "full")


@dataclass
class Agent:
    """A policy for the collector and, for learners, an update run after every step."""

    name: str
    policy: object
    learn: object = None
    extra: dict = field(default_factory=dict)


def _kw(spec, allowed, agent):
    extra = set(spec) - set(allowed) - {"name", "label"}
    if extra:
        raise ValueError(f"agent {agent!r}: unknown parameter(s) {sorted(extra)}; allowed: {sorted(allowed)}")
    return {k: spec[k] for k in allowed if k in spec}


def _q_learning(spec, env, seed):
    kw = _kw(spec, ("epsilon", "temperature", "lr", "gamma", "init"), "q_learning")
    runs = env.batch_size[0]
    S, A = env.base_env.num_states, env.base_env.num_actions
    gen = torch.Generator().manual_seed(seed)
    q = TabularQFunction(S, A, kw.get("init", 0.0), num_tables=runs, tie_noise=1e-3, generator=gen)
    actor = QValueActor(q, in_keys=["observation"], spec=env.action_spec_unbatched)
    if "temperature" in kw:
        explore = BoltzmannActionSelector(env.action_spec_unbatched, kw["temperature"], generator=gen)
    else:
        eps = kw.get("epsilon", 0.1)
        explore = EGreedyModule(env.action_spec_unbatched, eps_init=eps, eps_end=eps)
    policy = TensorDictSequential(actor, explore)
    loss = QLearningLoss(q, gamma=kw.get("gamma", 0.95))
    opt = torch.optim.SGD(q.parameters(), lr=kw.get("lr", 0.1))

    def learn(batch):
        opt.zero_grad()
        loss(batch.reshape(-1))["loss_td"].backward()
        opt.step()

    return policy, learn


def _bql(spec, env, seed):
    kw = _kw(spec, ("selection", "mu0", "lam0", "alpha0", "beta0", "gamma"), "bql")
    runs = env.batch_size[0]
    S, A = env.base_env.num_states, env.base_env.num_actions
    table = NormalGammaQTable(S, A, num_tables=runs, **{k: kw[k] for k in ("mu0", "lam0", "alpha0", "beta0")
                                                        if k in kw})
    selection = kw.get("selection", "vpi")
    if selection not in ("vpi", "sampling"):
        raise ValueError(f"agent 'bql': selection must be 'vpi' or 'sampling', got {selection!r}")
    cls = MyopicVPIPolicy if selection == "vpi" else QValueSamplingPolicy
    policy = cls(table, env.action_spec, seed=seed)
    loss = BayesianQLearningLoss(table, gamma=kw.get("gamma", 0.95))
    return policy, lambda batch: loss(batch)


def agent_names() -> tuple[str, ...]:
    return ("exploit", "beb", "mbie_eb", "psrl", "ucrl2", "adp", "q_learning", "bql", "bamcp", "bfs3",
            "beetle", "random", "bayes_optimal", "gittins", "thompson", "ucb1")


def make_agent(spec, env, belief, rewards, exp, seed) -> Agent:
    """``spec``: an agent name or a mapping ``{name: ..., param: value}``."""
    spec = {"name": spec} if isinstance(spec, str) else dict(spec)
    name = spec.get("name")
    label = spec.get("label") or name
    common = {"rewards": rewards, "seed": seed, "discount": exp["discount"]}
    if name == "exploit":
        _kw(spec, (), name)
        return Agent(label, ExploitPolicy(belief, **common))
    if name == "beb":
        return Agent(label, BEBPolicy(belief, **_kw(spec, ("beta",), name), **common))
    if name == "mbie_eb":
        return Agent(label, MBIEEBPolicy(belief, **_kw(spec, ("beta",), name), **common))
    if name == "psrl":
        return Agent(label, PSRLPolicy(belief, **_kw(spec, ("schedule", "every"), name), **common))
    if name == "ucrl2":
        common.pop("discount")
        return Agent(label, UCRL2Policy(belief, **_kw(spec, ("delta",), name), **common))
    if name == "adp":
        return Agent(label, OptimisticADPPolicy(belief, **_kw(spec, ("r_plus", "n_e"), name), **common))
    if name == "q_learning":
        policy, learn = _q_learning(spec, env, seed)
        return Agent(label, policy, learn)
    if name == "bql":
        policy, learn = _bql(spec, env, seed)
        return Agent(label, policy, learn)
    if name == "beetle":
        kw = _kw(spec, ("max_degree", "num_points", "points_horizon", "num_iterations"), name)
        solver = BeetleSolver(belief, rewards, discount=exp["discount"], seed=seed, **kw)
        return Agent(label, BeetlePolicy(solver))  # solved offline at its first step
    if name == "bfs3":
        kw = _kw(spec, ("depth", "branching", "budget"), name)
        return Agent(label, BFS3Policy(belief, **kw, **common))
    if name == "bamcp":
        kw = _kw(spec, ("num_simulations", "exploration", "max_depth", "rollout_epsilon", "backend"), name)
        return Agent(label, BAMCPPolicy(belief, **kw, **common))
    if name == "random":
        _kw(spec, (), name)
        from torchrl.envs.utils import RandomPolicy

        return Agent(label, RandomPolicy(env.action_spec))
    if name == "bayes_optimal":
        _kw(spec, (), name)
        return Agent(label, BayesOptimalBanditPolicy(belief, exp["steps"], seed=seed))
    if name == "gittins":
        kw = _kw(spec, ("gamma",), name)
        return Agent(label, GittinsPolicy(belief, max_pulls=exp["steps"], seed=seed, **kw))
    if name == "thompson":
        _kw(spec, (), name)
        return Agent(label, ThompsonSamplingPolicy(belief, seed=seed))
    if name == "ucb1":
        _kw(spec, (), name)
        return Agent(label, UCB1Policy(belief, seed=seed))
    raise ValueError(f"unknown agent {name!r}; choose one of {agent_names()}")


def check_experiment(exp) -> None:
    where = f"experiment {exp.get('name')!r}"
    if exp.get("domain") not in DOMAINS:
        raise ValueError(f"{where}: domain must be one of {sorted(DOMAINS)}, got {exp.get('domain')!r}")
    if exp.get("criterion", "total") not in CRITERIA:
        raise ValueError(f"{where}: criterion must be one of {CRITERIA}, got {exp.get('criterion')!r}")
    if exp.get("belief", "prior") not in BELIEFS:
        raise ValueError(f"{where}: belief must be one of {BELIEFS}, got {exp.get('belief')!r}")
    for key in ("steps", "runs"):
        v = exp.get(key)
        if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
            raise ValueError(f"{where}: {key} must be a positive integer, got {v!r}")
    ep = exp.get("episode_length")
    if ep is not None and (not isinstance(ep, int) or ep <= 0 or exp["steps"] % ep):
        raise ValueError(f"{where}: episode_length must be a positive integer dividing steps, got {ep!r}")
    if not 0 < exp.get("discount", 0.95) < 1:
        raise ValueError(f"{where}: discount must lie in (0, 1)")
    for spec in exp.get("agents", []):
        name = spec if isinstance(spec, str) else spec.get("name")
        if name not in agent_names():
            raise ValueError(f"{where}: unknown agent {name!r}; choose one of {agent_names()}")
    if not exp.get("agents"):
        raise ValueError(f"{where}: agents must be a non-empty list")


def make_env(exp, runs, seed, device="cpu"):
    prior = DOMAINS[exp["domain"]](**dict(exp.get("domain_kwargs") or {}))
    ep = exp.get("episode_length")
    k, H = (exp["steps"] // ep, ep) if ep else (1, None)
    if prior.num_states == 1:  # bandits: one trial of `steps` pulls
        k, H = 1, exp["steps"]
    base = TabularBAMDPEnv(prior, runs, episodes_per_trial=k, horizon=H, tasks=exp.get("tasks", "auto"),
                           seed=seed, device=device)
    if exp.get("belief", "prior") == "full":
        alpha = exp.get("belief_alpha") or 1.0
        belief = DirichletBelief(tying=TransitionTying.full(prior.num_states, prior.num_actions),
                                 prior_counts=float(alpha))
    else:
        belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(base, belief)
    rewards = None
    if prior.reward_noise == "none" and not exp.get("learn_rewards", False):
        rewards = known_rewards(prior, belief)
    return env, belief, rewards, prior


def optimum(env, exp) -> torch.Tensor:
    """Per run: the best expected value any policy can get under the protocol (``[N]``)."""
    mdp = env.base_env.task_mdp()
    crit, T = exp.get("criterion", "total"), exp["steps"]
    ep = exp.get("episode_length")
    if mdp.num_states == 1:
        # a bandit: the oracle knows the arm means
        return T * mdp.expected_rewards()[:, 0].max(-1).values
    if crit == "discounted":
        return finite_horizon(mdp, T, discount=exp["discount"]).value_from_start(mdp)
    if ep:
        return (T // ep) * finite_horizon(mdp, ep).value_from_start(mdp)
    if crit == "regret":
        return T * average_reward(mdp).gain
    return finite_horizon(mdp, T).value_from_start(mdp)
