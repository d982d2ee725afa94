"""Builders of the variBAD / RL² / oracle recipes: envs, networks, losses, evaluation, checkpoints."""
from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import GRUModule, ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from brl_envs import TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import GoalPosterior, VAEBelief
from brl_torchrl.results import write_bytes_atomic

from brl_recipes.schema import ConfigError, RunConfig, check_output_dir, config_dict, setting, validate
from brl_torchrl.transforms import RL2Inputs
from brl_torchrl.losses import KL_TARGETS, VariBADLoss
from brl_torchrl.modules import (
    MultiHeadBernoulliRewardDecoder,
    RewardRegressionDecoder,
    StateTransitionDecoder,
    TaskDecoder,
    TrajectoryEncoder,
    grid_cell_index,
    mlp,
)

AGENTS = ("varibad", "rl2", "oracle", "belief_oracle")
ENVS = ("gridworld",)
REWARD_DECODERS = ("multihead", "regression")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
EXPLORATION = ("deterministic", "random")


# ---------------------------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    name: str = setting("gridworld", choices=ENVS)
    size: int = setting(5, ge=2, le=64)  # grid side
    horizon: int = setting(15, ge=1)  # steps per inner episode
    episodes: int = setting(4, ge=1)  # inner episodes per trial (k)
    num_envs: int = setting(32, ge=1)  # parallel sub-envs: one whole trial each per collected batch


@dataclass
class CollectorConfig:
    total_frames: int = setting(20_000_000, ge=1)  # training frame budget (a whole float such as 2.0e7 is fine)


@dataclass
class NetworkConfig:
    layers: list[int] = setting([32, 32], ge=1)  # actor and critic hidden layers
    activation: str = setting("tanh", choices=tuple(ACTIVATIONS))


@dataclass
class OptimConfig:
    lr: float = setting(7e-4, gt=0.0, le=1.0)
    eps: float = setting(1e-8, gt=0.0, le=1.0)  # Adam's epsilon
    max_grad_norm: float = setting(0.5, gt=0.0)


@dataclass
class LossConfig:
    ppo_epochs: int = setting(2, ge=1)
    minibatches: int = setting(8, ge=1)  # per epoch (for rl2 it must divide env.num_envs)
    clip_epsilon: float = setting(0.05, gt=0.0, le=1.0)
    entropy_coef: float = setting(0.01, ge=0.0)
    critic_coef: float = setting(0.5, ge=0.0)
    loss_critic_type: str = setting("smooth_l1", choices=("l1", "l2", "smooth_l1"))
    normalize_advantage: bool = setting(True)
    gamma: float = setting(0.95, ge=0.0, le=1.0)
    gae_lambda: float = setting(0.95, ge=0.0, le=1.0)


@dataclass
class VAEConfig:
    lr: float = setting(1e-3, gt=0.0, le=1.0)
    latent_dim: int = setting(5, ge=1)
    hidden_size: int = setting(64, ge=1)
    action_embedding: int = setting(0, ge=0)
    reward_embedding: int = setting(8, ge=0)
    state_embedding: int = setting(8, ge=0)
    reward_decoder: str = setting("multihead", choices=REWARD_DECODERS)
    decoder_layers: list[int] = setting([32, 32], ge=1)
    decode_state: bool = setting(False)
    decode_task: bool = setting(False)
    kl_weight: float = setting(0.01, ge=0.0)
    kl_to: str = setting("previous", choices=KL_TARGETS)
    elbo_subsample: int | None = setting(None, ge=1)  # ELBO terms per trial (null: all T+1)
    decode_subsample: int | None = setting(None, ge=1)  # decoded timesteps per ELBO term (null: all T)
    buffer_trials: int = setting(10000, ge=1)
    batch_trials: int = setting(25, ge=1)
    updates: int = setting(3, ge=0)  # VAE updates per PPO update


@dataclass
class RL2Config:
    hidden_size: int = setting(64, ge=1)
    state_embedding: int = setting(8, ge=0)
    reward_embedding: int = setting(8, ge=0)
    action_embedding: int = setting(0, ge=0)


@dataclass
class EvalConfig:
    interval: int = setting(50, ge=1)  # iterations between evaluations
    trials: int = setting(256, ge=1)  # tasks per periodic evaluation
    final_trials: int = setting(2000, ge=1)  # tasks of the final evaluation (the reported figures)
    extra_episodes: int = setting(2, ge=0)  # episodes beyond the trained k
    exploration: str = setting("deterministic", choices=EXPLORATION)


@dataclass
class CheckpointConfig:
    interval: int = setting(500, ge=1)  # iterations between checkpoints (and one at the end)


def _checkpoint_file(path: str) -> str | None:
    return None if Path(path).is_file() else "no such checkpoint file"


@dataclass
class MetaPPOConfig(RunConfig):
    """``brl run varibad`` / ``brl run rl2``: the meta-RL PPO recipes' config."""

    agent: str = setting("varibad", choices=AGENTS)
    threads: int = setting(1, ge=1, le=1024)  # torch intra-op threads
    env: EnvConfig = setting(EnvConfig)
    collector: CollectorConfig = setting(CollectorConfig)
    time_limit_minutes: float | None = setting(None, gt=0.0)  # stop training (and evaluate) after this
    network: NetworkConfig = setting(NetworkConfig)
    optim: OptimConfig = setting(OptimConfig)
    loss: LossConfig = setting(LossConfig)
    vae: VAEConfig = setting(VAEConfig)
    rl2: RL2Config = setting(RL2Config)
    eval: EvalConfig = setting(EvalConfig)
    checkpoint: CheckpointConfig = setting(CheckpointConfig)
    resume: str | None = setting(None, check=_checkpoint_file)  # a checkpoint to continue from
    progress: bool = setting(True)
    plot: bool = setting(True)
    output_dir: str = setting("runs/varibad", check=check_output_dir)


def check_config(cfg) -> dict:
    """Every config error the recipe can detect, raised (``ConfigError``, naming the field) before
    anything is built or written: the config against :class:`MetaPPOConfig`, then what ties fields."""
    out = validate(config_dict(cfg), MetaPPOConfig)
    if out["agent"] == "rl2" and out["env"]["num_envs"] % out["loss"]["minibatches"]:
        raise ConfigError(f"loss.minibatches={out['loss']['minibatches']}: for agent=rl2 it must divide "
                          f"env.num_envs={out['env']['num_envs']} (whole trials per minibatch)")
    return out


# ---------------------------------------------------------------------------------------------- envs
def make_prior(cfg):
    return varibad_gridworld(size=cfg.env.size)


def make_env(cfg, num_envs: int, episodes: int, seed: int, device, agent: Agent | None = None) -> TransformedEnv:
    """The batched gridworld: ``num_envs`` sub-envs, trials of ``episodes`` episodes, tasks from the prior;
    with ``agent``, its belief / input transforms appended (``Agent.attach``). The one builder of the
    training, evaluation and picture envs."""
    prior = make_prior(cfg)
    base = TabularBAMDPEnv(prior, num_envs=num_envs, episodes_per_trial=episodes, horizon=cfg.env.horizon,
                           tasks="prior", observation_mode="coords", expose_task=True, device=device, seed=seed)
    env = TransformedEnv(base)
    return env if agent is None else agent.attach(env)


@dataclass
class Agent:
    """Everything a run trains: the modules, their losses and optimisers."""

    actor: nn.Module
    critic: nn.Module
    ppo: ClipPPOLoss
    advantage: GAE
    ppo_optim: torch.optim.Optimizer
    encoder: TrajectoryEncoder | None = None
    vae_loss: VariBADLoss | None = None
    vae_optim: torch.optim.Optimizer | None = None
    recurrent: bool = False
    modules: dict = field(default_factory=dict)
    kind: str = "varibad"
    prior: object = None
    gru: GRUModule | None = None

    @property
    def policy(self) -> nn.Module:
        """The acting policy (the PPO actor; its inputs come from the attached transforms)."""
        return self.actor

    def attach(self, env: TransformedEnv) -> TransformedEnv:
        """Append the agent's input transforms (sharing its modules) to ``env``."""
        if self.kind == "varibad":
            env.append_transform(VAEBelief(self.encoder))
        elif self.kind == "belief_oracle":
            env.append_transform(GoalPosterior(self.prior))
        elif self.kind == "rl2":
            env.append_transform(Compose(RL2Inputs(), InitTracker(), self.gru.make_tensordict_primer()))
        return env

    def state_dict(self):
        out = {name: m.state_dict() for name, m in self.modules.items()}
        out["ppo_optim"] = self.ppo_optim.state_dict()
        if self.vae_optim is not None:
            out["vae_optim"] = self.vae_optim.state_dict()
        return out

    def load_state_dict(self, state):
        for name, m in self.modules.items():
            m.load_state_dict(state[name])
        self.ppo_optim.load_state_dict(state["ppo_optim"])
        if self.vae_optim is not None:
            self.vae_optim.load_state_dict(state["vae_optim"])


class Concat(nn.Module):
    """Concatenate inputs, one-hot encoding the ones listed in ``one_hot`` (index → size)."""

    def __init__(self, one_hot: dict[int, int] | None = None):
        super().__init__()
        self.one_hot = dict(one_hot or {})

    def forward(self, *xs):
        parts = []
        for i, x in enumerate(xs):
            if i in self.one_hot:
                x = nn.functional.one_hot(x.reshape(x.shape[:-1]).round().long(), self.one_hot[i])
            parts.append(x.float())
        return torch.cat(parts, -1)


def _heads(cfg, in_dim, num_actions, in_key):
    act = ACTIVATIONS[cfg.network.activation]
    layers = list(cfg.network.layers)
    actor_net = TensorDictModule(mlp(in_dim, layers, num_actions, act), in_keys=[in_key], out_keys=["logits"])
    critic = ValueOperator(mlp(in_dim, layers, 1, act), in_keys=[in_key])
    return actor_net, critic


def _actor(*modules):
    """A categorical policy over the logits computed by ``modules``."""
    return ProbabilisticActor(TensorDictSequential(*modules), in_keys=["logits"], out_keys=["action"],
                              distribution_class=torch.distributions.Categorical, return_log_prob=True)


def make_agent(cfg, prior, device) -> Agent:
    """Build the agent's networks, PPO loss and optimisers; ``agent.attach(env)`` adds its transforms."""
    S, A = prior.num_states, prior.num_actions
    obs_dim = 2
    encoder = vae_loss = vae_optim = None
    modules = {}
    recurrent = cfg.agent == "rl2"
    gru = None
    if cfg.agent == "varibad":
        v = cfg.vae
        encoder = TrajectoryEncoder(obs_dim, A, v.latent_dim, v.hidden_size,
                                    action_embedding=v.action_embedding, reward_embedding=v.reward_embedding,
                                    state_embedding=v.state_embedding).to(device)
        if v.reward_decoder == "multihead":
            rdec = MultiHeadBernoulliRewardDecoder(v.latent_dim, S, list(v.decoder_layers),
                                                   cell_index=grid_cell_index(cfg.env.size),
                                                   positive_reward=prior.goal_reward)
        else:
            rdec = RewardRegressionDecoder(v.latent_dim, obs_dim, A, list(v.decoder_layers))
        sdec = StateTransitionDecoder(v.latent_dim, obs_dim, A, list(v.decoder_layers)) if v.decode_state else None
        tdec = TaskDecoder(v.latent_dim, num_tasks=S, layers=list(v.decoder_layers)) if v.decode_task else None
        vae_loss = VariBADLoss(encoder, reward_decoder=rdec, state_decoder=sdec, task_decoder=tdec,
                               kl_weight=v.kl_weight, kl_to=v.kl_to, elbo_subsample=v.elbo_subsample,
                               decode_subsample=v.decode_subsample).to(device)
        vae_optim = torch.optim.Adam(vae_loss.parameters(), lr=v.lr)
        modules["vae"] = vae_loss
        keys, one_hot, in_dim = ["observation", "belief_mean", "belief_logvar"], {}, obs_dim + 2 * v.latent_dim
    elif cfg.agent == "oracle":
        keys, one_hot, in_dim = ["observation", "task"], {1: S}, obs_dim + S
    elif cfg.agent == "belief_oracle":
        keys, one_hot, in_dim = ["observation", "goal_posterior"], {}, obs_dim + S
    if not recurrent:
        hyper = TensorDictModule(Concat(one_hot), in_keys=keys, out_keys=["hyper_state"])
        actor_head, critic_head = _heads(cfg, in_dim, A, "hyper_state")
        actor = _actor(hyper, actor_head).to(device)
        critic = TensorDictSequential(hyper, critic_head).to(device)
    else:
        r = cfg.rl2
        embed_in = TensorDictModule(
            _RL2Embedding(obs_dim, A, r.state_embedding, r.reward_embedding, r.action_embedding),
            in_keys=["observation", "prev_action", "prev_reward", "prev_inner_done"], out_keys=["rl2_embedding"])
        gru = GRUModule(input_size=embed_in.module.out_dim, hidden_size=r.hidden_size, in_key="rl2_embedding",
                        out_key="rl2_features", default_recurrent_mode=False)
        hyper = TensorDictModule(Concat(), in_keys=["rl2_features", "observation"], out_keys=["hyper_state"])
        actor_head, critic_head = _heads(cfg, r.hidden_size + obs_dim, A, "hyper_state")
        actor = _actor(embed_in, gru, hyper, actor_head).to(device)
        critic = TensorDictSequential(embed_in, gru, hyper, critic_head).to(device)
    p = cfg.loss
    ppo = ClipPPOLoss(actor, critic, clip_epsilon=p.clip_epsilon, entropy_coeff=p.entropy_coef,
                      critic_coeff=p.critic_coef, loss_critic_type=p.loss_critic_type,
                      normalize_advantage=p.normalize_advantage)
    advantage = GAE(gamma=p.gamma, lmbda=p.gae_lambda, value_network=critic, average_gae=False,
                    shifted=recurrent)
    ppo_optim = torch.optim.Adam(ppo.parameters(), lr=cfg.optim.lr, eps=cfg.optim.eps)
    modules["actor"], modules["critic"] = actor, critic
    return Agent(actor=actor, critic=critic, ppo=ppo, advantage=advantage, ppo_optim=ppo_optim,
                 encoder=encoder, vae_loss=vae_loss, vae_optim=vae_optim, recurrent=recurrent, modules=modules,
                 kind=cfg.agent, prior=prior, gru=gru)


class _RL2Embedding(nn.Module):
    """RL²'s per-step input: embeddings of the state, previous reward and action, and the episode flag."""

    def __init__(self, obs_dim, num_actions, state_embedding, reward_embedding, action_embedding):
        super().__init__()
        def embed(d, size):
            return nn.Sequential(nn.Linear(d, size), nn.ReLU()) if size else None

        self.state = embed(obs_dim, state_embedding)
        self.reward = embed(1, reward_embedding)
        self.action = embed(num_actions, action_embedding)
        self.out_dim = ((state_embedding or obs_dim) + (reward_embedding or 1)
                        + (action_embedding or num_actions) + 1)

    def forward(self, obs, prev_action, prev_reward, prev_done):
        parts = [self.state(obs) if self.state is not None else obs,
                 self.reward(prev_reward) if self.reward is not None else prev_reward,
                 self.action(prev_action) if self.action is not None else prev_action,
                 prev_done]
        return torch.cat(parts, -1)


# ---------------------------------------------------------------------------------------------- VAE data
VAE_KEYS = ["observation", "action", "task", ("next", "reward"), ("next", "final_observation")]


def make_vae_buffer(cfg, device) -> ReplayBuffer:
    """A buffer of whole trials (each item ``[T]``) for the ELBO, sampled uniformly."""
    return ReplayBuffer(storage=LazyTensorStorage(cfg.vae.buffer_trials, device=device), sampler=RandomSampler(),
                        batch_size=cfg.vae.batch_trials)


def trials_of(batch: TensorDict) -> TensorDict:
    """The VAE's keys of a ``[N, T]`` batch of whole trials."""
    return batch.select(*VAE_KEYS)


# ---------------------------------------------------------------------------------------------- rollouts
def eval_exploration(cfg) -> ExplorationType:
    """The exploration type of evaluation (``eval.exploration``)."""
    return ExplorationType.DETERMINISTIC if cfg.eval.exploration == "deterministic" else ExplorationType.RANDOM


@torch.no_grad()
def rollout_trial(env: TransformedEnv, policy, steps: int, exploration: ExplorationType,
                  goals: torch.Tensor | None = None) -> TensorDict:
    """One trial (``steps`` steps, ``[N, steps]``) in every sub-env, ``policy`` acting under
    ``exploration``, without gradients: on fresh tasks from the prior, or on ``goals`` (one per sub-env)."""
    with set_exploration_type(exploration):
        td = env.reset()
        if goals is not None:
            base = env.base_env
            base.set_tasks(base.prior.task_for_goals(goals))
            td["task"] = base.current_tasks()
        return env.rollout(steps, policy, auto_reset=False, tensordict=td, break_when_any_done=False)


def per_episode_returns(td: TensorDict, episodes: int) -> torch.Tensor:
    """Undiscounted return of each inner episode ``[N, episodes]`` of a ``[N, T]`` rollout."""
    ep = td["episode"]
    r = td["next", "reward"].squeeze(-1).to(torch.float64)
    onehot = nn.functional.one_hot(ep, episodes).to(torch.float64)
    return (onehot * r.unsqueeze(-1)).sum(1)


# ---------------------------------------------------------------------------------------------- checkpoints
CHECKPOINT_FORMAT = "brl-checkpoint"
CHECKPOINT_VERSION = 1


def save_checkpoint(path: Path, state: dict) -> None:
    """Save ``state`` as ``{"format", "version", "sha256", "payload"}`` (the payload: ``state``'s
    ``torch.save`` bytes; sha256: their digest), atomically (``write_bytes_atomic``: a temporary file,
    then a rename): a crash or failure while saving leaves the previous checkpoint as it was."""
    payload = io.BytesIO()
    torch.save(state, payload)
    payload = payload.getvalue()
    envelope = io.BytesIO()
    torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "sha256": hashlib.sha256(payload).hexdigest(), "payload": payload}, envelope)
    write_bytes_atomic(path, envelope.getvalue())


def load_checkpoint(path: Path | str) -> dict:
    """The state ``save_checkpoint`` saved at ``path``, after checking its format, version and checksum;
    a ``ValueError`` naming the file and the fault for an empty, truncated, damaged or foreign file."""
    path = Path(path)

    def bad(what: str) -> ValueError:
        return ValueError(f"checkpoint {path}: {what}")
    try:
        size = path.stat().st_size
    except OSError as err:
        raise bad(f"cannot be read ({err.strerror or err})") from None
    if size == 0:
        raise bad("the file is empty")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated, random bytes, a damaged zip, a pickle of other objects
        first = (str(err).splitlines() or [""])[0].split(". ")[0][:120]
        if "Weights only load failed" in first:
            first = "it holds objects other than tensors and plain data"
        raise bad(f"not a readable checkpoint file, damaged or truncated ({type(err).__name__}: "
                  f"{first})") from None
    if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
        raise bad(f"not a brl checkpoint (a torch file without the {CHECKPOINT_FORMAT!r} format tag)")
    version = raw.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= CHECKPOINT_VERSION:
        raise bad(f"checkpoint format version {version!r}; this code reads versions 1..{CHECKPOINT_VERSION}")
    payload, digest = raw.get("payload"), raw.get("sha256")
    if not isinstance(payload, bytes) or not isinstance(digest, str):
        raise bad("the payload or its checksum is missing")
    if hashlib.sha256(payload).hexdigest() != digest:
        raise bad("checksum mismatch: the file is damaged (sha256 of the payload differs from the stored one)")
    try:  # our own bytes (checksum verified): RNG states and numpy arrays need the full unpickler
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=False)
    except Exception as err:  # pragma: no cover - a verified payload that does not load
        raise bad(f"the payload does not load ({type(err).__name__}: {err})") from None
    if not isinstance(state, dict):  # pragma: no cover
        raise bad("the payload is not a dict")
    return state


def env_rng_state(env: TransformedEnv) -> dict:
    return env.base_env.rng_state()


def set_env_rng_state(env: TransformedEnv, state: dict) -> None:
    env.base_env.set_rng_state(state)
