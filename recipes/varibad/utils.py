"""Builders of the variBAD / RL² / oracle recipes: envs, networks, losses, evaluation, checkpoints."""
from __future__ import annotations

import functools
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
from torchrl.modules import GRUModule, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from brl_torchrl.beliefs import GoalPosterior, VAEBelief
from brl_torchrl.results import write_bytes_atomic
from brl_torchrl.scaling import BACKENDS, LAUNCHERS, policy_side_belief

from brl_recipes.schema import ConfigError, RunConfig, check_nonempty, check_output_dir, config_dict, setting, \
    validate
from brl_recipes.varibad.tasks import (ENVS, EnvInfo, check_env_config, env_info, make_env, make_prior,  # noqa: F401
                                       sample_env_tasks, set_env_tasks)
from brl_torchrl.transforms import RL2Inputs
from brl_torchrl.losses import KL_TARGETS, KL_TRIAL_REDUCTIONS, EpisodeEntropyPPOLoss, VariBADLoss
from brl_torchrl.modules import (
    DirectTensorDictModule,
    MultiHeadBernoulliRewardDecoder,
    RewardRegressionDecoder,
    StateTransitionDecoder,
    TaskDecoder,
    TrajectoryEncoder,
    grid_cell_index,
    mlp,
)

AGENTS = ("varibad", "rl2", "oracle", "belief_oracle", "average")
REWARD_DECODERS = ("multihead", "regression")
DECODER_INPUTS = ("state", "action", "next_state")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
DISTRIBUTIONS = ("tanh_normal", "normal")  # the continuous-action policies' distribution (network.distribution)
EXPLORATION = ("deterministic", "random")


# ---------------------------------------------------------------------------------------------- config
@dataclass
class EnvConfig:
    name: str = setting("gridworld", choices=ENVS)
    label: str = setting("gridworld5", check=check_nonempty)  # the env's part of run names
    size: int | None = setting(5, ge=2, le=64)  # grid side (gridworld only)
    variant: str | None = setting(None, choices=("varibad", "borel", "pearl"))  # point robot only
    reward: str = setting("sparse", choices=("sparse", "dense"))  # point robot only
    task: dict = setting({})  # task-distribution parameters (cheetah_vel: low, high; ant_goal: radius; ...)
    xml_file: str | None = setting(None)  # MuJoCo families: a model file instead of gymnasium's asset
    threads: int | None = setting(None, ge=1)  # MuJoCo families: physics threads (null: one per core)
    horizon: int = setting(15, ge=1)  # steps per inner episode
    episodes: int = setting(4, ge=1)  # inner episodes per trial (k)
    num_envs: int = setting(32, ge=1)  # parallel sub-envs: one whole trial each per collected batch


@dataclass
class CollectorConfig:
    total_frames: int = setting(20_000_000, ge=1)  # training frame budget (a whole float such as 2.0e7 is fine)
    workers: int = setting(1, ge=1)  # collection processes (backend multiprocess / distributed)
    backend: str = setting("local", choices=BACKENDS)  # local | multiprocess | distributed (torch.distributed)
    launcher: str = setting("mp", choices=LAUNCHERS)  # distributed: mp (this machine) | submitit (SLURM)
    # the share of sub-envs whose trial's first episode takes a random action w.p. noisy_epsilon at each
    # step (NoisyFirstEpisodes); those episodes are left out of PPO, the trials' later episodes are not
    noisy_first_episodes: float = setting(0.0, ge=0.0, le=1.0)
    noisy_epsilon: float = setting(0.5, ge=0.0, le=1.0)


@dataclass
class NetworkConfig:
    layers: list[int] = setting([32, 32], ge=1)  # actor and critic hidden layers
    activation: str = setting("tanh", choices=tuple(ACTIVATIONS))
    # the policy's input embeddings and normalisation (not for rl2, whose inputs rl2.* embeds, nor the average
    # policy's latent_embedding: check_config refuses them there)
    state_embedding: int = setting(0, ge=0)  # policy input: state via Linear + embedding_activation (0: raw)
    latent_embedding: int = setting(0, ge=0)  # policy input: (mean, logvar) / task likewise (0: raw)
    normalize_inputs: bool = setting(False)  # policy inputs normalised by running moments
    embedding_activation: str = setting("relu", choices=tuple(ACTIVATIONS))  # the embeddings' (reference: tanh)
    # default: PyTorch's nn.Linear initialisation; normc: the reference's (hidden layers normc × the
    # activation's gain, zero biases; logits orthogonal × 0.01, a Gaussian mean normc × 1; critic output default)
    init: str = setting("default", choices=("default", "normc"))
    # continuous actions: tanh_normal (a tanh-squashed Gaussian within the action bounds) | normal (a Gaussian
    # whose samples reach the env as drawn: the point robot clips them, MuJoCo clamps its controls and
    # charges the control cost on the action drawn; the reference's DiagGaussian)
    distribution: str = setting("tanh_normal", choices=DISTRIBUTIONS)


@dataclass
class OptimConfig:
    lr: float = setting(7e-4, gt=0.0, le=1.0)
    eps: float = setting(1e-8, gt=0.0, le=1.0)  # Adam's epsilon
    max_grad_norm: float = setting(0.5, gt=0.0)
    # PPO's lr decays linearly to 0 over the run: lr · (1 − done), done = the larger of the frames' and
    # the time limit's fraction used (the reference's policy_anneal_lr; off there for the gridworld)
    anneal_lr: bool = setting(False)


@dataclass
class LossConfig:
    ppo_epochs: int = setting(2, ge=1)
    minibatches: int = setting(8, ge=1)  # per epoch (for rl2 it must divide env.num_envs)
    clip_epsilon: float = setting(0.05, gt=0.0, le=1.0)
    entropy_coef: float = setting(0.01, ge=0.0)
    # an entropy coefficient per inner episode (episodes past the list take its last value), in place of
    # entropy_coef (null: entropy_coef for every episode)
    entropy_coef_episodes: list[float] | None = setting(None, ge=0.0, nonempty=True)
    # where entropy_coef_episodes ends: each coefficient moves linearly to its entry here over the run (the
    # fraction done as for optim.anneal_lr: frames or time limit, whichever is nearer); null: constant
    entropy_coef_episodes_end: list[float] | None = setting(None, ge=0.0, nonempty=True)
    critic_coef: float = setting(0.5, ge=0.0)
    loss_critic_type: str = setting("smooth_l1", choices=("l1", "l2", "smooth_l1"))
    clip_value: float | None = setting(None, gt=0.0)  # critic change per update clipped (null: off)
    normalize_advantage: bool = setting(True)
    gamma: float = setting(0.95, ge=0.0, le=1.0)
    gae_lambda: float = setting(0.95, ge=0.0, le=1.0)
    # the reference's time-limit handling: GAE's trace is cut at every inner-episode end, whose own step
    # has no advantage (its value target is its value), so no trial end is bootstrapped (InnerEpisodeGAE)
    gae_cut_inner: bool = setting(False)
    normalize_rewards: bool = setting(False)  # PPO sees rewards / running std of discounted returns


@dataclass
class VAEConfig:
    lr: float = setting(1e-3, gt=0.0, le=1.0)
    latent_dim: int = setting(5, ge=1)
    hidden_size: int = setting(64, ge=1)
    action_embedding: int = setting(0, ge=0)
    reward_embedding: int = setting(8, ge=0)
    state_embedding: int = setting(8, ge=0)
    reward_decoder: str = setting("multihead", choices=REWARD_DECODERS)
    decoder_inputs: list[str] = setting(["next_state"], choices=DECODER_INPUTS, nonempty=True)  # regression
    decoder_layers: list[int] = setting([32, 32], ge=1)
    decode_reward: bool = setting(True)  # the reward decoder (false: none; the reference's walker decodes states)
    decode_state: bool = setting(False)
    state_decoder_layers: list[int] | None = setting(None, ge=1, nonempty=True)  # null: decoder_layers
    decode_task: bool = setting(False)
    kl_weight: float = setting(0.01, ge=0.0)
    kl_to: str = setting("previous", choices=KL_TARGETS)
    kl_trials: str = setting("mean", choices=KL_TRIAL_REDUCTIONS)  # the KL over a batch's trials (sum: reference)
    elbo_subsample: int | None = setting(None, ge=1)  # ELBO terms per trial (null: all T+1)
    decode_subsample: int | None = setting(None, ge=1)  # decoded timesteps per ELBO term (null: all T)
    tbptt: int | None = setting(None, ge=1)  # truncated backpropagation through the encoder (null: whole trial)
    rescale_subsamples: bool = setting(True)  # subsampled sums rescaled to the full ones (false: as drawn)
    max_grad_norm: float | None = setting(None, gt=0.0)  # encoder's and decoders' gradient norms, each
    buffer_trials: int = setting(10000, ge=1)
    batch_trials: int = setting(25, ge=1)
    updates: int = setting(3, ge=0)  # VAE updates per PPO update


@dataclass
class RL2Config:
    hidden_size: int = setting(64, ge=1)
    state_embedding: int = setting(8, ge=0)
    reward_embedding: int = setting(8, ge=0)
    action_embedding: int = setting(0, ge=0)
    # the policy's input: the GRU's state h through Linear(h, feature_layer) + ReLU (0: h itself; the
    # reference's continuous RL²: 256, ReLU of two 128-unit heads), and the state beside it if state_to_policy
    feature_layer: int = setting(0, ge=0)
    state_to_policy: bool = setting(True)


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


#: network options an agent's policy never reads, with the value that says so: RL²'s policy reads the
#: GRU's features (its inputs are embedded by the rl2.* options), the average policy the state alone
_UNREAD_NETWORK_OPTIONS = {
    "rl2": {"state_embedding": 0, "latent_embedding": 0, "normalize_inputs": False,
            "embedding_activation": "relu"},
    "average": {"latent_embedding": 0},
}


def _check_policy_inputs(network: dict, agent: str) -> None:
    for key, unread in _UNREAD_NETWORK_OPTIONS.get(agent, {}).items():
        if network[key] != unread:
            where = ("its inputs are embedded by rl2.state_embedding, rl2.reward_embedding and "
                     "rl2.action_embedding, and its policy reads the GRU's features" if agent == "rl2" else
                     "its policy reads the state alone, with no belief or task to embed")
            raise ConfigError(f"network.{key}={network[key]!r}: agent={agent} does not read it "
                              f"({where}); leave it at {unread!r}")


def forget_unread_network_options(cfg) -> None:
    """Set the network options ``cfg.agent`` never reads to the values :func:`check_config` asks for, in
    place: the configs of runs saved before they were refused (2026-12-25; RL² and the average policy
    ran the same with any value there) then resume."""
    for key, unread in _UNREAD_NETWORK_OPTIONS.get(str(cfg.agent), {}).items():
        cfg.network[key] = unread


def check_config(cfg) -> dict:
    """Every config error the recipe can detect, raised (``ConfigError``, naming the field) before
    anything is built or written: the config against :class:`MetaPPOConfig`, then what ties fields."""
    out = validate(config_dict(cfg), MetaPPOConfig)
    if out["agent"] == "rl2" and out["env"]["num_envs"] % out["loss"]["minibatches"]:
        raise ConfigError(f"loss.minibatches={out['loss']['minibatches']}: for agent=rl2 it must divide "
                          f"env.num_envs={out['env']['num_envs']} (whole trials per minibatch)")
    check_env_config(out["env"], out["agent"], out["vae"])
    v = out["vae"]
    if out["agent"] == "varibad" and not (v["decode_reward"] or v["decode_state"] or v["decode_task"]):
        raise ConfigError("vae.decode_reward=false: variBAD needs a decoder; with no reward decoder set "
                          "vae.decode_state=true (or vae.decode_task=true)")
    if v["state_decoder_layers"] is not None and not v["decode_state"]:
        raise ConfigError(f"vae.state_decoder_layers={v['state_decoder_layers']}: the state decoder's layers, but"
                          " vae.decode_state=false (no state decoder); set vae.decode_state=true or leave it null")
    _check_policy_inputs(out["network"], out["agent"])
    start, end = out["loss"]["entropy_coef_episodes"], out["loss"]["entropy_coef_episodes_end"]
    if end is not None and (start is None or len(start) != len(end)):
        raise ConfigError(f"loss.entropy_coef_episodes_end={end}: the end of a schedule that starts at "
                          f"loss.entropy_coef_episodes={start}; it needs one coefficient per entry there")
    if out["env"]["name"] == "gridworld" and out["network"]["distribution"] != "tanh_normal":
        raise ConfigError(f"network.distribution={out['network']['distribution']!r}: the distribution of "
                          f"continuous actions; the gridworld's actions are discrete (a categorical policy)")
    col = out["collector"]
    if col["backend"] == "local" and col["workers"] != 1:
        raise ConfigError(f"collector.workers={col['workers']}: backend=local collects in this process; set "
                          f"collector.backend=multiprocess (or distributed) for several workers")
    if col["noisy_first_episodes"] > 0 and out["agent"] == "rl2":
        raise ConfigError(f"collector.noisy_first_episodes={col['noisy_first_episodes']}: noisy first episodes "
                          f"need a non-recurrent agent (varibad, oracle, belief_oracle, average): RL²'s "
                          f"minibatches are whole trials, which they would leave part-masked; set it to 0")
    v = out["vae"]
    if out["agent"] == "varibad" and v["updates"] > 0 and v["batch_trials"] > v["buffer_trials"]:
        raise ConfigError(f"vae.batch_trials={v['batch_trials']}: larger than vae.buffer_trials="
                          f"{v['buffer_trials']}, the most trials the VAE's buffer holds (it would never train)")
    e = out["env"]
    if out["agent"] != "rl2" and e["horizon"] is not None and e["episodes"] is not None:
        frames = e["num_envs"] * e["horizon"] * e["episodes"]
        m = out["loss"]["minibatches"]
        if m > frames or (col["noisy_first_episodes"] == 0 and frames % m):
            raise ConfigError(f"loss.minibatches={m}: it must divide the batch's env.num_envs x env.horizon x "
                              f"env.episodes = {frames} frames (equal minibatches of whole frames)")
    if out["env"]["num_envs"] % col["workers"]:
        raise ConfigError(f"collector.workers={col['workers']}: it must divide env.num_envs="
                          f"{out['env']['num_envs']} (each worker steps num_envs / workers sub-envs)")
    return out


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
    info: EnvInfo | None = None
    reward_scale: RewardScaler | None = None
    inputs: TensorDictModule | None = None  # the non-recurrent policies' input module (its Concat)

    def update_input_statistics(self, batch: TensorDict) -> None:
        """Update the policy-input normalisation (if any) from a collected batch."""
        if self.inputs is not None and len(self.inputs.module.norms):
            self.inputs.module.update(*(batch.get(k) for k in self.inputs.in_keys))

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

    def worker_envs(self, cfg, seeds: list[int]) -> tuple[list, nn.Module]:
        """For collection in worker processes: one picklable env builder per seed (each worker steps
        ``env.num_envs / len(seeds)`` sub-envs with its own seed) and the policy to send them. The
        workers' envs carry no learned weights: variBAD's belief runs policy-side
        (:func:`~brl_torchrl.scaling.policy_side_belief`: the encoder is part of the policy's weights and
        travels with every weight sync); RL²'s inputs, the exact goal posterior and the oracle's task
        are computed in the workers' envs from the data alone."""
        from omegaconf import OmegaConf

        plain = OmegaConf.to_container(cfg, resolve=True)
        per_worker = cfg.env.num_envs // len(seeds)
        extra = []
        if self.kind == "rl2":
            extra = [RL2Inputs(), InitTracker(), self.gru.make_tensordict_primer()]
        elif self.kind == "belief_oracle":
            extra = [GoalPosterior(self.prior)]
        fns = [functools.partial(_worker_env, plain, per_worker, cfg.env.episodes, seed, extra) for seed in seeds]
        if self.kind != "varibad":
            return fns, self.actor
        pairs = [policy_side_belief(fn, self.encoder, self.actor) for fn in fns]
        return [fn for fn, _ in pairs], pairs[0][1]

    @torch.no_grad()
    def complete_beliefs(self, batch: TensorDict) -> TensorDict:
        """A batch collected with the belief computed policy-side holds the belief at each state but not
        under ``"next"`` (GAE's next values need it): re-run the encoder over the batch's trials
        (``VAEBelief.forward``; the weights are the ones the workers collected with)."""
        if self.kind == "varibad":
            VAEBelief(self.encoder).forward(batch)
        return batch

    def state_dict(self):
        out = {name: m.state_dict() for name, m in self.modules.items()}
        out["ppo_optim"] = self.ppo_optim.state_dict()
        if self.vae_optim is not None:
            out["vae_optim"] = self.vae_optim.state_dict()
        if self.reward_scale is not None:
            out["reward_scale"] = self.reward_scale.state_dict()
        return out

    def load_state_dict(self, state):
        for name, m in self.modules.items():
            m.load_state_dict(state[name])
        self.ppo_optim.load_state_dict(state["ppo_optim"])
        if self.vae_optim is not None:
            self.vae_optim.load_state_dict(state["vae_optim"])
        if self.reward_scale is not None:
            self.reward_scale.load_state_dict(state["reward_scale"])


def _worker_env(cfg: dict, num_envs: int, episodes: int, seed: int, transforms) -> TransformedEnv:
    """A worker's env (built in the worker process from the plain config ``cfg``), with copies of the
    weight-free input ``transforms``."""
    from omegaconf import OmegaConf

    env = make_env(OmegaConf.create(cfg), num_envs, episodes, seed, "cpu")
    for t in transforms:
        env.append_transform(t.clone())
    return env


class InnerEpisodeGAE(GAE):
    """GAE with the variBAD reference's time limits: every inner episode of a trial ends on its time
    limit, and the reference's storage (``bad_masks``) zeroes the GAE trace there. The step that ends an
    inner episode gets advantage 0 and value target ``V(s)``, and nothing after it reaches the steps
    before it except through ``V`` of its state:

        gae_t = (δ_t + γλ gae_{t+1}) · (1 − end_t),  δ_t = r_t + γ V(s_{t+1}) − V(s_t)

    (``end_t``: the step ends an inner episode, ``inner_done``; the trial's last step among them, so no
    trial end is bootstrapped). Done here with TorchRL's recursion by making each such step a
    terminal one whose reward is ``V(s_t)``: its ``δ`` is 0 and its trace is cut.
    """

    def forward(self, tensordict, **kwargs):
        self._inner = tensordict.get(("next", "inner_done"))
        try:
            return super().forward(tensordict, **kwargs)
        finally:
            self._inner = None

    def _prepare_signals(self, reward, done, terminated, value):
        reward, done, terminated = super()._prepare_signals(reward, done, terminated, value)
        end = self._inner.reshape(done.shape).to(done.dtype)
        return torch.where(end, value.to(reward.dtype), reward), done | end, terminated | end


def merge_moments(mean, var, count, batch_mean, batch_var, n):
    """Running (mean, variance, count) merged with a batch's (Chan et al.'s parallel update)."""
    delta, total = batch_mean - mean, count + n
    return mean + delta * n / total, (var * count + batch_var * n + delta ** 2 * count * n / total) / total, total


class RewardScaler:
    """PPO's reward normalisation: rewards divided by the running standard deviation of the discounted
    return ``R_t = γ R_{t−1} + r_t`` (reset when a trial ends), as in the variBAD reference's MuJoCo runs;
    the VAE keeps the raw rewards. Running moments merged batch by batch (Chan et al.)."""

    def __init__(self, gamma: float, clip: float = 10.0, eps: float = 1e-8):
        self.gamma, self.clip, self.eps = float(gamma), float(clip), float(eps)
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4

    def _update(self, x: torch.Tensor) -> None:
        self.mean, self.var, self.count = merge_moments(self.mean, self.var, self.count, float(x.mean()),
                                                        float(x.var(unbiased=False)), x.numel())

    @torch.no_grad()
    def __call__(self, batch: TensorDict) -> TensorDict:
        """A shallow copy of the ``[N, T]`` batch whose ``("next", "reward")`` is scaled (moments updated)."""
        reward = batch.get(("next", "reward"))
        done = batch.get(("next", "done"))
        ret = torch.zeros_like(reward[:, 0])
        returns = torch.empty_like(reward)
        for t in range(reward.shape[1]):
            ret = ret * self.gamma + reward[:, t]
            returns[:, t] = ret
            ret = torch.where(done[:, t], torch.zeros_like(ret), ret)
        self._update(returns.double())
        out = batch.copy()
        out.set(("next", "reward"),
                (reward / (self.var + self.eps) ** 0.5).clamp(-self.clip, self.clip).to(reward.dtype))
        return out

    def state_dict(self) -> dict:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.mean, self.var, self.count = float(state["mean"]), float(state["var"]), float(state["count"])


class RunningNorm(nn.Module):
    """``x ↦ clip((x − μ) / sqrt(σ² + ε), ±10)`` with running moments ``μ, σ²`` (buffers, saved with the
    module) that change only through :meth:`update`: the recipe updates them from each collected batch
    after the PPO update on it, so that a batch is collected and trained on under the same statistics."""

    def __init__(self, size: int, eps: float = 1e-8, clip: float = 10.0):
        super().__init__()
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("var", torch.ones(size))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self.eps, self.clip = eps, clip

    def forward(self, x):
        return ((x - self.mean) / (self.var + self.eps).sqrt()).clamp(-self.clip, self.clip)

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        mean, var, count = merge_moments(self.mean.double(), self.var.double(), self.count, x.mean(0),
                                         x.var(0, unbiased=False), x.shape[0])
        self.mean.copy_(mean)
        self.var.copy_(var)
        self.count.copy_(count)


class Concat(nn.Module):
    """The policy's input: its parts concatenated, those in ``one_hot`` (index → classes) one-hot encoded,
    groups of parts optionally embedded (``groups``: ``[(part indices, size, embedding)]``, an embedding
    ``Linear`` of that size followed by ``activation``, ReLU unless given; 0: fed raw) — variBAD's state
    and latent embeddings —, and, with ``normalize`` (the sizes of the parts), each real-valued part
    normalised by its running moments (:class:`RunningNorm`, variBAD's ``norm_state/latent_for_policy``)."""

    def __init__(self, one_hot: dict[int, int] | None = None, groups=None, normalize: list[int] | None = None,
                 activation: type[nn.Module] = nn.ReLU):
        super().__init__()
        self.one_hot = dict(one_hot or {})
        self.groups = [list(idx) for idx, _, _ in groups or []]
        self.embeddings = nn.ModuleList(nn.Sequential(nn.Linear(size, emb), activation()) if emb else nn.Identity()
                                        for _, size, emb in groups or [])
        self.norms = nn.ModuleList(nn.Identity() if i in self.one_hot else RunningNorm(size)
                                   for i, size in enumerate(normalize or []))

    def _parts(self, xs, normalise: bool = True):
        parts = []
        for i, x in enumerate(xs):
            if i in self.one_hot:
                x = nn.functional.one_hot(x.reshape(x.shape[:-1]).round().long(), self.one_hot[i])
            x = x.float()
            if normalise and len(self.norms):
                x = self.norms[i](x)
            parts.append(x)
        return parts

    def forward(self, *xs):
        parts = self._parts(xs)
        if self.groups:
            parts = [emb(torch.cat([parts[i] for i in idx], -1))
                     for idx, emb in zip(self.groups, self.embeddings, strict=True)]
        return torch.cat(parts, -1)

    def update(self, *xs) -> None:
        """Update the running moments of the normalised parts from a batch of inputs."""
        for norm, x in zip(self.norms, self._parts(xs, normalise=False), strict=True):
            if isinstance(norm, RunningNorm):
                norm.update(x)


class StateIndependentScale(nn.Module):
    """``loc ↦ (loc, exp(log_std))`` with a learnt state-independent ``log_std`` (initially 0): the
    Gaussian head of the continuous-action PPO policies."""

    def __init__(self, action_dim: int, init_log_std: float = 0.0):
        super().__init__()
        self.log_std = nn.Parameter(torch.full((action_dim,), float(init_log_std)))

    def forward(self, loc):
        return loc, self.log_std.clamp(-5.0, 2.0).exp().expand_as(loc)


def normc_(weight: torch.Tensor, gain: float = 1.0) -> torch.Tensor:
    """Normal entries, each row (a unit's input weights) scaled to norm ``gain`` (OpenAI baselines' normc)."""
    with torch.no_grad():
        weight.normal_(0.0, 1.0)
        weight.mul_(gain / weight.square().sum(1, keepdim=True).sqrt())
    return weight


def reference_init_(net: nn.Sequential, activation: str, out: str | None) -> nn.Sequential:
    """The variBAD reference's policy initialisation of an :func:`mlp`: the hidden ``Linear`` layers normc
    with the activation's gain (5/3 for tanh), zero biases; the output layer orthogonal with gain 0.01
    (``out="logits"``: a near-uniform first policy), normc with gain 1 (``"mean"``), or as built (None)."""
    linears = [m for m in net if isinstance(m, nn.Linear)]
    hidden, last = (linears[:-1], linears[-1]) if linears else ([], None)
    for lin in hidden:
        normc_(lin.weight, nn.init.calculate_gain(activation))
        nn.init.zeros_(lin.bias)
    if out is not None and last is not None:
        if out == "logits":
            nn.init.orthogonal_(last.weight, gain=0.01)
        else:
            normc_(last.weight, 1.0)
        nn.init.zeros_(last.bias)
    return net


def _heads(cfg, in_dim, info: EnvInfo, in_key):
    act = ACTIVATIONS[cfg.network.activation]
    layers = list(cfg.network.layers)
    def net(out_dim, out):
        built = mlp(in_dim, layers, out_dim, act)
        return reference_init_(built, cfg.network.activation, out) if cfg.network.init == "normc" else built

    if info.discrete:
        actor_net = DirectTensorDictModule(net(info.action_dim, "logits"), in_keys=[in_key], out_keys=["logits"])
    else:
        actor_net = DirectTensorDictModule(nn.Sequential(net(info.action_dim, "mean"),
                                                   StateIndependentScale(info.action_dim)),
                                     in_keys=[in_key], out_keys=["loc", "scale"])
    critic = ValueOperator(net(1, None), in_keys=[in_key])
    return actor_net, critic


def _actor(info: EnvInfo, distribution: str, *modules):
    """A categorical policy over the logits computed by ``modules`` (discrete actions); for continuous
    actions a tanh-squashed Gaussian within the action bounds (``distribution="tanh_normal"``, as TorchRL's
    MuJoCo PPO) or a Gaussian whose samples are not bounded (``"normal"``, the variBAD reference's: the env
    clips or clamps them, and PPO's log-probabilities are those of the actions drawn)."""
    if info.discrete:
        return ProbabilisticActor(TensorDictSequential(*modules), in_keys=["logits"], out_keys=["action"],
                                  distribution_class=torch.distributions.Categorical, return_log_prob=True)
    space = info.action_spec.space
    cls, bounds = (IndependentNormal, {}) if distribution == "normal" else \
        (TanhNormal, {"low": space.low, "high": space.high})
    return ProbabilisticActor(TensorDictSequential(*modules), in_keys=["loc", "scale"], out_keys=["action"],
                              spec=info.action_spec, distribution_class=cls,
                              distribution_kwargs={**bounds, "tanh_loc": False}, return_log_prob=True)


def _policy_inputs(cfg, info: EnvInfo, latent_dim: int | None):
    """The keys the non-recurrent policies read, their ``Concat`` and its output size."""
    S, d = info.num_tasks, info.obs_dim
    state, latent = cfg.network.state_embedding, cfg.network.latent_embedding
    if cfg.agent == "varibad":
        keys, one_hot, sizes = ["observation", "belief_mean", "belief_logvar"], {}, [d, latent_dim, latent_dim]
    elif cfg.agent == "oracle":
        task = S if S is not None else info.task_dim
        keys, one_hot, sizes = ["observation", "task"], ({1: S} if S is not None else {}), [d, task]
    elif cfg.agent == "belief_oracle":
        keys, one_hot, sizes = ["observation", "goal_posterior"], {}, [d, S]
    else:  # average: the state alone, no task information and no memory
        keys, one_hot, sizes = ["observation"], {}, [d]
    groups = [([0], d, state)]
    if len(sizes) > 1:
        groups.append((list(range(1, len(sizes))), sum(sizes[1:]), latent))
    out_dim = sum(emb or size for _, size, emb in groups)
    normalize = sizes if cfg.network.normalize_inputs else None
    activation = ACTIVATIONS[cfg.network.embedding_activation]
    return keys, Concat(one_hot, groups if (state or latent) else None, normalize, activation), out_dim


def make_agent(cfg, prior, device, info: EnvInfo | None = None) -> Agent:
    """Build the agent's networks, PPO loss and optimisers; ``agent.attach(env)`` adds its transforms.
    ``info``: the env's sizes (default: read off ``cfg.env``'s specs, see ``env_info``)."""
    info = info or env_info(cfg)
    obs_dim, A, S = info.obs_dim, info.action_dim, info.num_tasks
    encoder = vae_loss = vae_optim = None
    modules = {}
    recurrent = cfg.agent == "rl2"
    gru = None
    if cfg.agent == "varibad":
        v = cfg.vae
        encoder = TrajectoryEncoder(obs_dim, A, v.latent_dim, v.hidden_size,
                                    action_embedding=v.action_embedding, reward_embedding=v.reward_embedding,
                                    state_embedding=v.state_embedding, discrete_actions=info.discrete).to(device)
        if not v.decode_reward:
            rdec = None
        elif v.reward_decoder == "multihead":
            rdec = MultiHeadBernoulliRewardDecoder(v.latent_dim, S, list(v.decoder_layers),
                                                   cell_index=grid_cell_index(cfg.env.size),
                                                   positive_reward=prior.goal_reward)
        else:
            inputs = set(v.decoder_inputs)
            rdec = RewardRegressionDecoder(v.latent_dim, obs_dim, A, list(v.decoder_layers),
                                           input_state="state" in inputs, input_action="action" in inputs,
                                           input_next_state="next_state" in inputs, discrete_actions=info.discrete)
        sdec = StateTransitionDecoder(v.latent_dim, obs_dim, A, list(v.state_decoder_layers or v.decoder_layers),
                                      discrete_actions=info.discrete) if v.decode_state else None
        tdec = None
        if v.decode_task:
            tdec = TaskDecoder(v.latent_dim, num_tasks=S, task_dim=None if S is not None else info.task_dim,
                               layers=list(v.decoder_layers))
        vae_loss = VariBADLoss(encoder, reward_decoder=rdec, state_decoder=sdec, task_decoder=tdec,
                               kl_weight=v.kl_weight, kl_to=v.kl_to, elbo_subsample=v.elbo_subsample,
                               decode_subsample=v.decode_subsample, tbptt=v.tbptt,
                               rescale_subsamples=v.rescale_subsamples, kl_trials=v.kl_trials).to(device)
        vae_optim = torch.optim.Adam(vae_loss.parameters(), lr=v.lr)
        modules["vae"] = vae_loss
    if not recurrent:
        keys, concat, in_dim = _policy_inputs(cfg, info, cfg.vae.latent_dim)
        hyper = DirectTensorDictModule(concat, in_keys=keys, out_keys=["hyper_state"])
        actor_head, critic_head = _heads(cfg, in_dim, info, "hyper_state")
        actor = _actor(info, cfg.network.distribution, hyper, actor_head).to(device)
        critic = TensorDictSequential(hyper, critic_head).to(device)
    else:
        r = cfg.rl2
        embed_in = DirectTensorDictModule(
            _RL2Embedding(obs_dim, A, r.state_embedding, r.reward_embedding, r.action_embedding),
            in_keys=["observation", "prev_action", "prev_reward", "prev_inner_done"], out_keys=["rl2_embedding"])
        gru = GRUModule(input_size=embed_in.module.out_dim, hidden_size=r.hidden_size, in_key="rl2_embedding",
                        out_key="rl2_features", default_recurrent_mode=False)
        features = RL2PolicyInput(r.hidden_size, obs_dim if r.state_to_policy else 0, r.feature_layer)
        keys = ["rl2_features", "observation"] if r.state_to_policy else ["rl2_features"]
        hyper = DirectTensorDictModule(features, in_keys=keys, out_keys=["hyper_state"])
        actor_head, critic_head = _heads(cfg, features.out_dim, info, "hyper_state")
        actor = _actor(info, cfg.network.distribution, embed_in, gru, hyper, actor_head).to(device)
        critic = TensorDictSequential(embed_in, gru, hyper, critic_head).to(device)
    p = cfg.loss
    ppo_options = dict(clip_epsilon=p.clip_epsilon, critic_coeff=p.critic_coef,
                       loss_critic_type=p.loss_critic_type, clip_value=p.clip_value,
                       normalize_advantage=p.normalize_advantage)
    if p.get("entropy_coef_episodes") is not None:
        ppo = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=list(p.entropy_coef_episodes), **ppo_options)
    else:
        ppo = ClipPPOLoss(actor, critic, entropy_coeff=p.entropy_coef, **ppo_options)
    advantage = (InnerEpisodeGAE if p.gae_cut_inner else GAE)(
        gamma=p.gamma, lmbda=p.gae_lambda, value_network=critic, average_gae=False, shifted=recurrent)
    ppo_optim = torch.optim.Adam(ppo.parameters(), lr=cfg.optim.lr, eps=cfg.optim.eps)
    modules["actor"], modules["critic"] = actor, critic
    scaler = RewardScaler(p.gamma) if p.normalize_rewards else None
    return Agent(actor=actor, critic=critic, ppo=ppo, advantage=advantage, ppo_optim=ppo_optim,
                 encoder=encoder, vae_loss=vae_loss, vae_optim=vae_optim, recurrent=recurrent, modules=modules,
                 kind=cfg.agent, prior=prior, gru=gru, info=info, reward_scale=scaler,
                 inputs=None if recurrent else hyper)


class RL2PolicyInput(nn.Module):
    """What RL²'s actor and critic read: ``[relu(W h + b), s]``, ``h`` the GRU's state. ``feature_layer``: the
    size of ``W h + b`` (0: ``h`` itself, no ReLU); ``state_dim``: the state ``s`` appended (0: none). The
    variBAD reference's RL² (Zintgraf et al. 2020, its continuous configurations) applies ReLU to two
    128-unit linear heads of ``h``, one ``Linear(128, 256)`` here, and passes no state.

    >>> RL2PolicyInput(128, 0, 256)(torch.randn(4, 128)).shape
    torch.Size([4, 256])
    """

    def __init__(self, hidden_size: int, state_dim: int = 0, feature_layer: int = 0):
        super().__init__()
        self.features = (nn.Sequential(nn.Linear(hidden_size, feature_layer), nn.ReLU()) if feature_layer
                         else nn.Identity())
        self.out_dim = (feature_layer or hidden_size) + state_dim

    def forward(self, h: torch.Tensor, *state: torch.Tensor) -> torch.Tensor:
        return torch.cat([self.features(h), *state], -1)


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


def trials_of(batch: TensorDict, first_trial_only: bool = False) -> TensorDict:
    """The VAE's keys of a ``[N, T]`` batch of whole trials. ``first_trial_only`` (a family whose robot can
    fall): each row holds its first trial, k·H steps or fewer, then the start of the next; the trials are the
    rows with the mask ``("collector", "mask")`` true on the first trial's steps (:func:`in_first_trial`),
    which the ELBO reads alone. A row's later complete trials are left out: they are the ones short enough to
    end within the row, so taking them would over-sample the trials that end early."""
    trials = batch.select(*VAE_KEYS)
    if first_trial_only:
        trials.set(("collector", "mask"), in_first_trial(batch))
    return trials


# ---------------------------------------------------------------------------------------------- rollouts
def eval_exploration(cfg) -> ExplorationType:
    """The exploration type of evaluation (``eval.exploration``)."""
    return ExplorationType.DETERMINISTIC if cfg.eval.exploration == "deterministic" else ExplorationType.RANDOM


@torch.no_grad()
def rollout_trial(env: TransformedEnv, policy, steps: int, exploration: ExplorationType,
                  goals: torch.Tensor | None = None) -> TensorDict:
    """One trial (``steps`` steps, ``[N, steps]``) in every sub-env, ``policy`` acting under
    ``exploration``, without gradients: on fresh tasks from the prior, or on ``goals`` (one task per
    sub-env: goal cells on the gridworld, task vectors on the continuous families)."""
    with set_exploration_type(exploration):
        td = env.reset()
        if goals is not None:
            set_env_tasks(env, goals)
            td["task"] = env.base_env.current_tasks()
        return env.rollout(steps, policy, auto_reset=False, tensordict=td, break_when_any_done=False)


def in_first_trial(td: TensorDict) -> torch.Tensor:
    """``[N, T]`` mask of a rollout's steps up to and including its first ``("next", "done")``: the steps of
    its first trial (a family whose robot can fall ends a trial before the rollout's ``k·H`` steps)."""
    done = td["next", "done"].reshape(td.shape).long()
    return (done.cumsum(-1) - done) == 0


def per_episode_returns(td: TensorDict, episodes: int) -> torch.Tensor:
    """Undiscounted return of each inner episode ``[N, episodes]`` of a ``[N, T]`` rollout of one trial
    per sub-env: the steps up to the trial's end (its first ``("next", "done")``). A trial of a family whose
    robot can fall ends before the rollout's ``k·H`` steps; what an env does after its trial's end belongs
    to no episode of it."""
    ep = td["episode"]
    r = td["next", "reward"].squeeze(-1).to(torch.float64)
    onehot = nn.functional.one_hot(ep, episodes).to(torch.float64)
    return (onehot * (r * in_first_trial(td)).unsqueeze(-1)).sum(1)


def mean_trial_return(batch: TensorDict) -> float:
    """Mean undiscounted return of the trials a ``[N, T]`` training batch completes. A row holds one trial
    of k·H steps, or, for a family whose robot can fall, trials that end early followed by the start of
    another: the steps after a row's last trial end (an unfinished trial) are left out."""
    r = batch["next", "reward"].reshape(batch.shape).to(torch.float64)
    done = batch["next", "done"].reshape(batch.shape).long()
    finished = done.flip(-1).cumsum(-1).flip(-1) > 0  # at or before the row's last trial end
    return float((r * finished).sum() / done.sum().clamp_min(1))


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


def torch_rng_state() -> dict:
    """torch's generators as a run draws from them: the CPU one, and every CUDA device's where CUDA is in
    use (a run on a GPU samples its actions there; putting back the CPU state alone would make a resumed
    run collect other trials than a straight one)."""
    return {"cpu": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None}


def set_torch_rng_state(state) -> None:
    """Put back a :func:`torch_rng_state` snapshot (or a bare CPU state, as checkpoints held before
    2026-12-25)."""
    if isinstance(state, torch.Tensor):
        state = {"cpu": state, "cuda": None}
    torch.set_rng_state(state["cpu"])
    if state.get("cuda") is not None:
        torch.cuda.set_rng_state_all(state["cuda"])


def env_rng_state(env: TransformedEnv) -> dict:
    return env.base_env.rng_state()


def set_env_rng_state(env: TransformedEnv, state: dict) -> None:
    env.base_env.set_rng_state(state)
