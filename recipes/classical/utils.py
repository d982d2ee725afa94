"""Builders of the classical comparison recipe: envs, beliefs, agents, criteria."""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import torch
from tensordict.nn import TensorDictSequential
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import RandomPolicy
from torchrl.modules import EGreedyModule, QValueActor

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import DOMAINS
from brl_torchrl.beliefs import DirichletBelief, TransitionTying
from brl_torchrl.losses import BayesianQLearningLoss, QLearningLoss
from brl_torchrl.modules import BoltzmannActionSelector, NormalGammaQTable, TabularQFunction
from brl_torchrl.planning import average_reward, finite_horizon
from brl_torchrl.planning import BeetleSolver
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


# ---------------------------------------------------------------------------------------------- agents
@dataclass(frozen=True)
class Setting:
    """What an agent builder may use: the batched env of the runs, its belief, the known rewards (or
    ``None``), the experiment and the seed."""

    env: TransformedEnv
    belief: DirichletBelief
    rewards: torch.Tensor | None
    exp: dict
    seed: int

    @property
    def common(self) -> dict:
        """The keyword arguments every belief planner takes."""
        return {"rewards": self.rewards, "seed": self.seed, "discount": self.exp["discount"]}


@dataclass(frozen=True)
class AgentBuilder:
    """``build(setting, **params)`` returns ``(policy, learn)``; ``params``: the parameter names an
    experiment may give the agent (besides ``name`` and ``label``)."""

    build: Callable
    params: tuple[str, ...] = ()


AGENTS: dict[str, AgentBuilder] = {}


def agent(name: str, params: tuple[str, ...] = ()):
    """Register the decorated builder as agent ``name`` with the allowed ``params``."""

    def register(build):
        AGENTS[name] = AgentBuilder(build, tuple(params))
        return build

    return register


@agent("exploit")
def _exploit(s):
    return ExploitPolicy(s.belief, **s.common), None


@agent("beb", params=("beta",))
def _beb(s, **kw):
    return BEBPolicy(s.belief, **kw, **s.common), None


@agent("mbie_eb", params=("beta",))
def _mbie_eb(s, **kw):
    return MBIEEBPolicy(s.belief, **kw, **s.common), None


@agent("psrl", params=("schedule", "every"))
def _psrl(s, **kw):
    return PSRLPolicy(s.belief, **kw, **s.common), None


@agent("ucrl2", params=("delta",))
def _ucrl2(s, **kw):  # undiscounted: no discount argument
    return UCRL2Policy(s.belief, **kw, rewards=s.rewards, seed=s.seed), None


@agent("adp", params=("r_plus", "n_e"))
def _adp(s, **kw):
    return OptimisticADPPolicy(s.belief, **kw, **s.common), None


@agent("q_learning", params=("epsilon", "temperature", "lr", "gamma", "init"))
def _q_learning(s, **kw):
    env = s.env
    runs = env.batch_size[0]
    S, A = env.base_env.num_states, env.base_env.num_actions
    gen = torch.Generator().manual_seed(s.seed)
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


@agent("bql", params=("selection", "mu0", "lam0", "alpha0", "beta0", "gamma"))
def _bql(s, **kw):
    runs = s.env.batch_size[0]
    S, A = s.env.base_env.num_states, s.env.base_env.num_actions
    table = NormalGammaQTable(S, A, num_tables=runs, **{k: kw[k] for k in ("mu0", "lam0", "alpha0", "beta0")
                                                        if k in kw})
    selection = kw.get("selection", "vpi")
    if selection not in ("vpi", "sampling"):
        raise ValueError(f"agent 'bql': selection must be 'vpi' or 'sampling', got {selection!r}")
    cls = MyopicVPIPolicy if selection == "vpi" else QValueSamplingPolicy
    policy = cls(table, s.env.action_spec, seed=s.seed)
    loss = BayesianQLearningLoss(table, gamma=kw.get("gamma", 0.95))
    return policy, lambda batch: loss(batch)


@agent("bamcp", params=("num_simulations", "exploration", "max_depth", "rollout_epsilon", "backend"))
def _bamcp(s, **kw):
    return BAMCPPolicy(s.belief, **kw, **s.common), None


@agent("bfs3", params=("depth", "branching", "budget"))
def _bfs3(s, **kw):
    return BFS3Policy(s.belief, **kw, **s.common), None


@agent("beetle", params=("max_degree", "num_points", "points_horizon", "num_iterations"))
def _beetle(s, **kw):
    solver = BeetleSolver(s.belief.posterior, s.rewards, discount=s.exp["discount"], seed=s.seed, **kw)
    return BeetlePolicy(solver, s.belief), None  # solved offline at its first step


@agent("random")
def _random(s):
    return RandomPolicy(s.env.action_spec), None


@agent("bayes_optimal")
def _bayes_optimal(s):
    return BayesOptimalBanditPolicy(s.belief, s.exp["steps"], seed=s.seed), None


@agent("gittins", params=("gamma",))
def _gittins(s, **kw):
    return GittinsPolicy(s.belief, max_pulls=s.exp["steps"], seed=s.seed, **kw), None


@agent("thompson")
def _thompson(s):
    return ThompsonSamplingPolicy(s.belief, seed=s.seed), None


@agent("ucb1")
def _ucb1(s):
    return UCB1Policy(s.belief, seed=s.seed), None


def agent_names() -> tuple[str, ...]:
    return tuple(AGENTS)


def parse_agent(spec) -> tuple[str, AgentBuilder, str, dict]:
    """``spec``: an agent name or a mapping ``{name: ..., label: ..., param: value}`` → its name, its
    registry entry, its label and its parameters; unknown names and parameters raise ``ValueError``."""
    if not isinstance(spec, str | Mapping):
        raise ValueError(f"an agent is a name or a mapping with a name, got {spec!r}")
    spec = {"name": spec} if isinstance(spec, str) else dict(spec)
    name = spec.pop("name", None)
    label = spec.pop("label", None) or name
    if name not in AGENTS:
        raise ValueError(f"unknown agent {name!r}; choose one of {agent_names()}")
    builder = AGENTS[name]
    unknown = set(spec) - set(builder.params)
    if unknown:
        raise ValueError(f"agent {name!r}: unknown parameter(s) {sorted(unknown)}; "
                         f"allowed: {sorted(builder.params)}")
    return name, builder, label, spec


def make_agent(spec, env, belief, rewards, exp, seed) -> Agent:
    """``spec``: an agent name or a mapping ``{name: ..., param: value}`` (see ``AGENTS``)."""
    _, builder, label, params = parse_agent(spec)
    policy, learn = builder.build(Setting(env, belief, rewards, exp, seed), **params)
    return Agent(label, policy, learn)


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
    if not exp.get("agents"):
        raise ValueError(f"{where}: agents must be a non-empty list")
    for spec in exp["agents"]:
        try:
            parse_agent(spec)
        except ValueError as err:
            raise ValueError(f"{where}: {err}") from None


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
                                 prior_counts=float(alpha), terminal=prior.terminal)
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
