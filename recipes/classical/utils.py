"""Builders of the classical comparison recipe: envs, beliefs, agents, criteria."""
from __future__ import annotations

import dataclasses
import difflib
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

from brl_recipes.schema import Allowed, ConfigError, check_value, setting
from brl_torchrl.policies import (
    PSRL_SAMPLERS,
    PSRL_SCHEDULES,
    SOLVERS,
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
from brl_torchrl.posteriors import SparseDirichletPrior

PRESETS = ("classical", "poupart2006", "guez2012", "osband2013", "bbrl", "bandit")
CRITERIA = ("total", "regret", "discounted")
BELIEFS = ("prior", "full", "sparse")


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

    @property
    def support_prior(self) -> SparseDirichletPrior | None:
        """``belief: sparse``'s prior (α = ``belief_alpha``, β = ``sparse_beta``), else ``None``."""
        return sparse_prior(self.exp)


@dataclass(frozen=True)
class P:
    """One agent parameter: its type and allowed values (checked before any agent is built)."""

    type: type
    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    required: bool = False  # the agent has no default for it

    def check(self, where: str, value):
        allowed = Allowed(self.ge, self.gt, self.le, self.lt, self.choices)
        return check_value(where, value, self.type, allowed)


@dataclass(frozen=True)
class AgentBuilder:
    """``build(setting, **params)`` returns ``(policy, learn)``; ``params``: the parameters an
    experiment may give the agent (besides ``name`` and ``label``), with their types and ranges."""

    build: Callable
    params: Mapping[str, P] = field(default_factory=dict)
    sparse: bool = False  # serves ``belief: sparse`` (plans with it, or does not use the belief)


AGENTS: dict[str, AgentBuilder] = {}


def agent(name: str, params: Mapping[str, P] | None = None, sparse: bool = False):
    """Register the decorated builder as agent ``name`` with the allowed ``params`` (``sparse``: it
    serves experiments with ``belief: sparse``)."""

    def register(build):
        AGENTS[name] = AgentBuilder(build, dict(params or {}), sparse)
        return build

    return register


#: the per-step solve of the belief planners (value iteration by default; see BeliefPlanningPolicy)
SOLVER = {"solver": P(str, choices=SOLVERS)}


@agent("exploit", params=SOLVER, sparse=True)
def _exploit(s, **kw):
    return ExploitPolicy(s.belief, **kw, **s.common, support_prior=s.support_prior), None


#: the count bonuses' parameters; ``count_prior``: n(s, a) includes the prior's pseudo-counts (Kolter & Ng's
#: α₀), not for ``belief: sparse``
BONUS = {"beta": P(float, ge=0.0, required=True), "count_prior": P(bool), **SOLVER}


@agent("beb", params=BONUS, sparse=True)
def _beb(s, **kw):
    return BEBPolicy(s.belief, **kw, **s.common, support_prior=s.support_prior), None


@agent("mbie_eb", params=BONUS, sparse=True)
def _mbie_eb(s, **kw):
    return MBIEEBPolicy(s.belief, **kw, **s.common, support_prior=s.support_prior), None


#: ``horizon``: plan each sample for that many undiscounted steps (Osband et al. 2013), not γ-discounted
@agent("psrl", params={"schedule": P(str, choices=PSRL_SCHEDULES), "every": P(int, ge=1),
                       "sampler": P(str, choices=PSRL_SAMPLERS), "horizon": P(int, ge=1), **SOLVER},
       sparse=True)
def _psrl(s, **kw):
    return PSRLPolicy(s.belief, **kw, **s.common, support_prior=s.support_prior), None


@agent("ucrl2", params={"delta": P(float, gt=0.0, lt=1.0)})
def _ucrl2(s, **kw):  # undiscounted: no discount argument
    return UCRL2Policy(s.belief, **kw, rewards=s.rewards, seed=s.seed), None


@agent("adp", params={"r_plus": P(float, required=True), "n_e": P(int, ge=1)})
def _adp(s, **kw):
    return OptimisticADPPolicy(s.belief, **kw, **s.common), None


@agent("q_learning", params={"epsilon": P(float, ge=0.0, le=1.0), "temperature": P(float, gt=0.0),
                             "lr": P(float, gt=0.0, le=1.0), "gamma": P(float, ge=0.0, le=1.0), "init": P(float)},
       sparse=True)  # model-free: the belief is not used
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


@agent("bql", params={"selection": P(str, choices=("vpi", "sampling")), "mu0": P(float),
                      "lam0": P(float, gt=0.0), "alpha0": P(float, gt=1.0), "beta0": P(float, gt=0.0),
                      "gamma": P(float, ge=0.0, le=1.0)}, sparse=True)  # model-free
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


@agent("bamcp", params={"num_simulations": P(int, ge=1), "exploration": P(float, ge=0.0),
                        "max_depth": P(int, ge=1), "rollout_epsilon": P(float, ge=0.0, le=1.0),
                        "backend": P(str, choices=("auto", "numba", "torch"))}, sparse=True)
def _bamcp(s, **kw):
    return BAMCPPolicy(s.belief, **kw, **s.common, support_prior=s.support_prior), None


@agent("bfs3", params={"depth": P(int, ge=1), "branching": P(int, ge=1), "budget": P(int, ge=1)})
def _bfs3(s, **kw):
    return BFS3Policy(s.belief, **kw, **s.common), None


@agent("beetle", params={"max_degree": P(int, ge=1), "num_points": P(int, ge=1),
                         "points_horizon": P(int, ge=1), "num_iterations": P(int, ge=1)})
def _beetle(s, **kw):
    solver = BeetleSolver(s.belief.posterior, s.rewards, discount=s.exp["discount"], seed=s.seed, **kw)
    return BeetlePolicy(solver, s.belief), None  # solved offline at its first step


@agent("random", sparse=True)
def _random(s):
    return RandomPolicy(s.env.action_spec), None


@agent("bayes_optimal")
def _bayes_optimal(s):
    return BayesOptimalBanditPolicy(s.belief, s.exp["steps"], seed=s.seed), None


@agent("gittins", params={"gamma": P(float, gt=0.0, lt=1.0, required=True)})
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


def parse_agent(spec, where: str = "agent") -> tuple[str, AgentBuilder, str, dict]:
    """``spec``: an agent name or a mapping ``{name: ..., label: ..., param: value}`` → its name, its
    registry entry, its label and its checked parameters; an unknown name or parameter, or a value of
    the wrong type or range, raises ``ConfigError`` naming ``where``."""
    if not isinstance(spec, str | Mapping):
        raise ConfigError(f"{where}={spec!r}: an agent is a name or a mapping with a name")
    spec = {"name": spec} if isinstance(spec, str) else dict(spec)
    name = spec.pop("name", None)
    label = spec.pop("label", None) or name
    if name not in AGENTS:
        near = difflib.get_close_matches(str(name), list(AGENTS), n=1)
        raise ConfigError(f"{where}: unknown agent {name!r}" + (f" (did you mean {near[0]!r}?)" if near else "")
                          + f"; choose one of {', '.join(agent_names())}")
    if not isinstance(label, str):
        raise ConfigError(f"{where}.label={label!r}: must be a string")
    builder = AGENTS[name]
    params = {}
    for key, value in spec.items():
        if key not in builder.params:
            near = difflib.get_close_matches(str(key), list(builder.params), n=1)
            raise ConfigError(f"{where}: agent {name!r} has no parameter {key!r}"
                              + (f" (did you mean {near[0]!r}?)" if near else "")
                              + f"; its parameters: {', '.join(builder.params) or 'none'}")
        params[key] = builder.params[key].check(f"{where}.{key}", value)
    missing = [key for key, p in builder.params.items() if p.required and key not in params]
    if missing:
        raise ConfigError(f"{where}: agent {name!r} needs {', '.join(map(repr, missing))} (it has no default); "
                          f"e.g. {{name: {name}, {missing[0]}: ...}}")
    return name, builder, label, params


def make_agent(spec, env, belief, rewards, exp, seed) -> Agent:
    """``spec``: an agent name or a mapping ``{name: ..., param: value}`` (see ``AGENTS``)."""
    _, builder, label, params = parse_agent(spec)
    policy, learn = builder.build(Setting(env, belief, rewards, exp, seed), **params)
    return Agent(label, policy, learn)


@dataclass
class ExperimentConfig:
    """One experiment of a preset: a domain, a protocol and the agents compared on it."""

    name: str = setting()
    domain: str = setting(choices=tuple(DOMAINS))
    steps: int = setting(ge=1)
    runs: int = setting(ge=2)
    domain_kwargs: dict | None = setting(None)  # the domain factory's keyword arguments
    discount: float = setting(0.95, gt=0.0, lt=1.0)
    criterion: str = setting("total", choices=CRITERIA)
    # prior: the domain's (tied) prior; full: untied Dirichlet(belief_alpha); sparse: Friedman & Singer's
    # sparse Dirichlet-multinomial over all next states, α = belief_alpha (null: 0.2), k^-sparse_beta
    belief: str = setting("prior", choices=BELIEFS)
    belief_alpha: float | None = setting(None, gt=0.0)  # the full belief's pseudo-count (null: 1)
    sparse_beta: float | None = setting(None, ge=0.0)  # belief: sparse only (null: 2, as Guez et al.'s code)
    episode_length: int | None = setting(None, ge=1)  # must divide steps
    tasks: str = setting("auto", choices=("auto", "prior", "true"))
    learn_rewards: bool = setting(False)
    # the reward of a transition the belief allows and the domain's MDPs lack, where the domain's reward
    # depends on the successor (null: refused); BBRL's inaccurate priors need one
    unknown_reward: float | None = setting(None)
    agents: list = setting([], nonempty=True)
    published: dict | None = setting(None, check=lambda d: _check_published(d))


@dataclass
class ReferenceConfig:
    """A published value of a method that is not among the agents."""

    experiment: str = setting()
    label: str = setting()
    value: float = setting()
    source: str = setting("")


@dataclass
class PresetConfig:
    name: str = setting(choices=PRESETS)
    experiments: list = setting([], nonempty=True)  # each checked by check_experiment (ExperimentConfig)
    references: list[ReferenceConfig] | None = setting(None)


def _check_published(published) -> str | None:
    for label, pub in (published or {}).items():
        if not isinstance(pub, Mapping) or set(pub) - {"value", "source"} or "value" not in pub:
            return f"entry {label!r} must be a mapping {{value: number, source: text}}"
        if isinstance(pub["value"], bool) or not isinstance(pub["value"], int | float):
            return f"{label}.value must be a number"
    return None


def check_experiment(exp: Mapping, where: str = "experiment") -> dict:
    """One experiment checked against :class:`ExperimentConfig`, its agents against the registry and
    its domain built once; raises ``ConfigError`` naming the field (``where.key``)."""
    out = check_value(where, exp, ExperimentConfig)  # a mapping of known keys, each of its type and range
    missing = [f for f in ("name", "domain", "steps", "runs") if f not in out]
    if missing:
        raise ConfigError(f"{where}: missing {', '.join(missing)}")
    for f in dataclasses.fields(ExperimentConfig):  # the schema's defaults for the keys left out
        if f.name not in out and f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.name not in out and f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    ep = out.get("episode_length")
    if ep is not None and out["steps"] % ep:
        raise ConfigError(f"{where}.episode_length={ep}: must divide steps={out['steps']}")
    if out.get("belief_alpha") is not None and out.get("belief", "prior") not in ("full", "sparse"):
        raise ConfigError(f"{where}.belief_alpha={out['belief_alpha']!r}: only for belief: full or sparse (belief "
                          f"is {out.get('belief', 'prior')!r}: the domain's own prior, its pseudo-counts)")
    if out.get("sparse_beta") is not None and out.get("belief", "prior") != "sparse":
        raise ConfigError(f"{where}.sparse_beta={out['sparse_beta']!r}: only for belief: sparse "
                          f"(belief is {out.get('belief', 'prior')!r})")
    for i, spec in enumerate(out["agents"]):
        name, builder, _, params = parse_agent(spec, where=f"{where}.agents.{i}")
        if out.get("belief") == "sparse" and not builder.sparse:
            able = ", ".join(n for n, b in AGENTS.items() if b.sparse)
            raise ConfigError(f"{where}.agents.{i}: agent {name!r} cannot plan with belief: sparse (the sparse "
                              f"Dirichlet-multinomial); the agents that can: {able}")
        if out.get("belief") == "sparse" and params.get("sampler") == "numba":
            raise ConfigError(f"{where}.agents.{i}.sampler='numba': not with belief: sparse (its draws come from "
                              "the sparse prior's own sampler); use sampler: torch")
        if out.get("belief") == "sparse" and params.get("count_prior"):
            raise ConfigError(f"{where}.agents.{i}.count_prior=True: not with belief: sparse (the sparse "
                              "Dirichlet-multinomial has no single prior total α₀); use belief: full or prior")
    try:
        prior = DOMAINS[out["domain"]](**dict(out.get("domain_kwargs") or {}))
    except (TypeError, ValueError, ArithmeticError) as err:
        raise ConfigError(f"{where}.domain_kwargs={out.get('domain_kwargs')!r}: {err}") from None
    if prior.num_states == 1 and out.get("episode_length") is not None:
        raise ConfigError(f"{where}.episode_length={out['episode_length']}: a bandit (domain {out['domain']!r}, "
                          f"one state) runs one trial of steps={out['steps']} pulls, no episodes; leave it out")
    if bool(prior.terminal.any()):
        raise ConfigError(
            f"{where}.domain={out['domain']!r}: a domain with terminal states does not fit this recipe's protocol "
            f"(a run is one trial of `steps` steps, scored against the best value of that trial; a terminal state "
            f"ends the trial early and the collector would start a new one, with a fresh belief, inside the run). "
            f"Solve it with `brl run planning domains=[{out['domain']}]`")
    return out


def make_env(exp, runs, seed, device="cpu"):
    prior = DOMAINS[exp["domain"]](**dict(exp.get("domain_kwargs") or {}))
    ep = exp.get("episode_length")
    k, H = (exp["steps"] // ep, ep) if ep else (1, None)
    if prior.num_states == 1:  # bandits: one trial of `steps` pulls
        k, H = 1, exp["steps"]
    base = TabularBAMDPEnv(prior, runs, episodes_per_trial=k, horizon=H, tasks=exp.get("tasks", "auto"),
                           seed=seed, device=device)
    if exp.get("belief", "prior") in ("full", "sparse"):  # sparse: every next state possible
        alpha = exp.get("belief_alpha") or (1.0 if exp.get("belief", "prior") == "full" else 0.2)
        belief = DirichletBelief(tying=TransitionTying.full(prior.num_states, prior.num_actions),
                                 prior_counts=float(alpha), terminal=prior.terminal)
    else:
        belief = DirichletBelief.from_prior(prior)
    env = TransformedEnv(base, belief)
    rewards = None
    if prior.reward_noise == "none" and not exp.get("learn_rewards", False):
        rewards = known_rewards(prior, belief, exp.get("unknown_reward"))
    return env, belief, rewards, prior


def sparse_prior(exp) -> SparseDirichletPrior | None:
    """The sparse Dirichlet-multinomial of an experiment with ``belief: sparse``, else ``None``."""
    if exp.get("belief", "prior") != "sparse":
        return None
    beta = exp.get("sparse_beta")
    return SparseDirichletPrior(alpha=float(exp.get("belief_alpha") or 0.2),
                                beta=2.0 if beta is None else float(beta))


def optimum(env, exp) -> torch.Tensor:
    """Per run: the best expected value any policy can get under the protocol (``[N]``)."""
    mdp = env.base_env.task_mdp()
    crit, T = exp.get("criterion", "total"), exp["steps"]
    ep = exp.get("episode_length")
    if mdp.num_states == 1:
        # a bandit: the oracle pulls the best arm every step
        best = mdp.expected_rewards()[:, 0].max(-1).values
        if crit == "discounted":
            return best * sum(exp["discount"] ** t for t in range(T))
        return T * best
    if crit == "discounted":
        if ep:  # T / ep episodes from the start, discounted over the whole run: Σ_e γ^(e·ep) V^γ_ep(s0)
            g = exp["discount"]
            episode = finite_horizon(mdp, ep, discount=g).value_from_start(mdp)
            return sum(g ** (e * ep) for e in range(T // ep)) * episode
        return finite_horizon(mdp, T, discount=exp["discount"]).value_from_start(mdp)
    if ep:
        return (T // ep) * finite_horizon(mdp, ep).value_from_start(mdp)
    if crit == "regret":
        return T * average_reward(mdp).gain
    return finite_horizon(mdp, T).value_from_start(mdp)
