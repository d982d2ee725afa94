"""The BOReL recipe's continuous-control pieces (the sparse point robot): the per-task SAC agents that
collect the data, the VAE with a reward regression decoder, and the SAC trained offline on hyper-states
(TorchRL's ``SACLoss`` both times).

The per-task agents are one :class:`~brl_recipes.borel.agents.TaskEnsembleMLP` per network (actor, the
two critics): ``K`` independent SACs evaluated in one batched matmul per layer, each row routed to the
member of its task by :class:`GoalSlot` (the task vector's index in the list of collected goals).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.nn.distributions import NormalParamExtractor
from torch import nn
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from brl_torchrl.losses import VariBADLoss
from brl_torchrl.modules import DirectTensorDictModule, RewardRegressionDecoder, TaskDecoder, TrajectoryEncoder

from brl_recipes.borel.agents import (HYPER_STATE, CollectionAgent, OfflineAgent, PerTaskBuffer, TaskEnsembleMLP,
                                      q_learning_step)
from brl_recipes.varibad.utils import Concat

__all__ = ["GoalSlot", "UniformRandomActions", "SACCollectionAgent", "make_sac_collection_agent",
           "make_regression_vae", "make_offline_sac", "semicircle_task_goals", "sac_batch", "per_sample_spec"]


def semicircle_task_goals(n: int, seed: int) -> torch.Tensor:
    """``n`` goals on the unit semicircle, angles ``U[0, π]`` from a generator of seed ``seed`` (the
    point robot's task distribution): ``[n, 2]``.

    Examples:
        >>> g = semicircle_task_goals(4, seed=0)
        >>> g.shape, bool(torch.allclose(g.norm(dim=-1), torch.ones(4))), bool((g[:, 1] >= 0).all())
        (torch.Size([4, 2]), True, True)
    """
    angle = math.pi * torch.rand(n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return torch.stack([angle.cos(), angle.sin()], -1).float()


class GoalSlot(nn.Module):
    """The index of each row's task vector in ``goals`` ``[K, d]`` (exact match up to ``tol``), so that
    a task-routed network sends the row to its task's member; a task that is not one of the goals is
    refused.

    Examples:
        >>> GoalSlot(torch.tensor([[1.0, 0.0], [0.0, 1.0]]))(torch.tensor([[0.0, 1.0], [1.0, 0.0]])).tolist()
        [1, 0]
    """

    def __init__(self, goals: torch.Tensor, tol: float = 1e-5):
        super().__init__()
        self.register_buffer("goals", torch.as_tensor(goals, dtype=torch.float32).reshape(len(goals), -1))
        self.tol = tol

    def forward(self, task: torch.Tensor) -> torch.Tensor:
        dist = (task.unsqueeze(-2).float() - self.goals).abs().amax(-1)
        best, slot = dist.min(-1)
        if bool((best > self.tol).any()):
            raise ValueError("collection SAC: a sub-env's task is not one of the collected goals")
        return slot


class _RoutedNet(nn.Module):
    """``head(ensemble(cat(inputs), slot))``: the last input is the row's member index (its task id)."""

    def __init__(self, ensemble: TaskEnsembleMLP, head: nn.Module | None = None):
        super().__init__()
        self.ensemble, self.cat = ensemble, Concat()
        self.head = head if head is not None else nn.Identity()

    def forward(self, *inputs: torch.Tensor):
        *xs, slot = inputs
        return self.head(self.ensemble(self.cat(*xs), slot))


class UniformRandomActions(TensorDictModuleBase):
    """With probability ``eps`` per row, replace ``action`` by a uniform draw within ``[low, high]``:
    the collection's uniformly random initial trials (``eps = 1``), then the SAC policy's own samples
    (``eps = 0``). ``eps`` is a buffer, set by the recipe per iteration like ``EGreedyModule``'s."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor, action_key="action"):
        super().__init__()
        self.in_keys, self.out_keys = [action_key], [action_key]
        self.action_key = action_key
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32))
        self.register_buffer("eps", torch.ones(()))

    def forward(self, tensordict):
        eps = float(self.eps)
        if eps > 0:
            a = tensordict.get(self.action_key)
            u = self.low + torch.rand_like(a) * (self.high - self.low)
            pick = torch.rand(a.shape[:-1] + (1,), device=a.device) < eps
            tensordict.set(self.action_key, torch.where(pick, u, a))
        return tensordict


def sac_batch(transitions: TensorDict, goal_reward: float = 1.0) -> TensorDict:
    """The SAC training batch of logged trial steps: the next observation is the state reached
    (``("next", "final_observation")``: at an inner episode's end ``("next", "observation")`` is already
    the next episode's start), and a step that pays ``goal_reward`` ends the Q-target (BOReL's terminal
    for the sparse point robot: "the goal is reached"); the inner episode's time limit does not."""
    nxt = transitions.get("next")
    term = nxt.get("reward") >= goal_reward
    task_id = transitions.get("task_id")
    return TensorDict({"observation": transitions.get("observation"), "action": transitions.get("action"),
                       "task_id": task_id,
                       "next": {"observation": nxt.get("final_observation"), "task_id": task_id,
                                "reward": nxt.get("reward"),
                                "done": term, "terminated": term}},
                      batch_size=transitions.batch_size, device=transitions.device)


@dataclass
class SACCollectionAgent(CollectionAgent):
    """One SAC per task (actor and twin critics as task-routed ensembles), its initial uniform
    exploration (``explore``), loss, optimiser, target-network updater and replay buffer (the whole
    dataset); ``slot`` writes each sub-env's ``task_id`` from its task before the actor."""

    goal_reward: float
    slot: TensorDictModule

    @property
    def policy(self) -> nn.Module:
        return TensorDictSequential(self.slot, self.actor, self.explore)

    def update(self, batch_size: int) -> float:
        return q_learning_step(self.loss, self.optim, self.target,
                               sac_batch(self.buffer.sample(batch_size), goal_reward=self.goal_reward))


def per_sample_spec(action_spec):
    """One sub-env's action spec (``[A]``) of a batched env's ``[N, A]`` spec."""
    return action_spec[0] if len(action_spec.shape) > 1 else action_spec


def _tanh_actor(module: nn.Module, in_keys, action_spec) -> ProbabilisticActor:
    space = action_spec.space
    return ProbabilisticActor(DirectTensorDictModule(module, in_keys, ["loc", "scale"]), in_keys=["loc", "scale"],
                              out_keys=["action"], spec=action_spec, distribution_class=TanhNormal,
                              distribution_kwargs={"low": space.low, "high": space.high})


def _sac_loss(actor, qvalue, gamma: float, alpha: float, vmap: bool = True) -> SACLoss:
    """SAC v2 (twin critics with Polyak targets, no value network), fixed entropy coefficient ``alpha``;
    ``vmap=False``: the critics evaluated one after the other (the task routing's checks are
    data-dependent, which ``torch.vmap`` refuses)."""
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, fixed_alpha=True, alpha_init=alpha, loss_function="l2",
                   delay_qvalue=True, deactivate_vmap=not vmap)
    loss.make_value_estimator(gamma=gamma)
    _ = loss.target_entropy  # (registered on first access: a fresh loss's state dict has every key)
    return loss


def make_sac_collection_agent(c, goals: torch.Tensor, obs_dim: int, action_spec, capacity: int, goal_reward: float,
                              device) -> SACCollectionAgent:
    """The per-task SACs of ``collect`` (config ``c``: layers, lr, gamma, alpha, target_tau), ``goals``
    ``[K, d]`` the tasks; ``capacity``: transitions the replay buffer keeps (all of them)."""
    spec = per_sample_spec(action_spec)
    A, K = int(spec.shape[-1]), len(goals)
    slot = DirectTensorDictModule(GoalSlot(goals), in_keys=["task"], out_keys=["task_id"]).to(device)
    actor_net = _RoutedNet(TaskEnsembleMLP(K, obs_dim, 2 * A, list(c.layers)), NormalParamExtractor())
    actor = _tanh_actor(actor_net, ["observation", "task_id"], spec)
    q_net = _RoutedNet(TaskEnsembleMLP(K, obs_dim + A, 1, list(c.layers)))
    qvalue = ValueOperator(q_net, in_keys=["observation", "action", "task_id"])
    loss = _sac_loss(actor, qvalue, c.gamma, c.alpha, vmap=False).to(device)
    explore = UniformRandomActions(spec.space.low, spec.space.high).to(device)
    optim = torch.optim.Adam(loss.parameters(), lr=c.lr)
    return SACCollectionAgent(actor.to(device), explore, loss, optim, SoftUpdate(loss, tau=c.target_tau),
                              PerTaskBuffer(K, capacity), goal_reward, slot)


def make_regression_vae(v, obs_dim: int, action_dim: int, device, task_dim: int = 2) -> VariBADLoss:
    """variBAD's encoder (continuous actions) and a reward regression decoder ``r̂(m, s′)`` trained by
    squared error, in a :class:`~brl_torchrl.losses.VariBADLoss` (config ``v``); with ``v.decode_task`` also
    variBAD's task decoder, a regression of the task vector (``task_dim``: the goal's position) on ``m_t``."""
    encoder = TrajectoryEncoder(obs_dim, action_dim, v.latent_dim, v.hidden_size,
                                action_embedding=v.action_embedding, reward_embedding=v.reward_embedding,
                                state_embedding=v.state_embedding, discrete_actions=False)
    decoder = RewardRegressionDecoder(v.latent_dim, obs_dim, action_dim, list(v.decoder_layers),
                                      input_next_state=True, discrete_actions=False)
    task_decoder = (TaskDecoder(v.latent_dim, task_dim=task_dim, layers=list(v.decoder_layers))
                    if v.get("decode_task") else None)
    return VariBADLoss(encoder, reward_decoder=decoder, task_decoder=task_decoder, kl_weight=v.kl_weight,
                       kl_to=v.kl_to, elbo_subsample=v.get("elbo_subsample"),
                       decode_subsample=v.get("decode_subsample")).to(device)


def make_offline_sac(t, in_dim: int, action_spec, device) -> OfflineAgent:
    """SAC on ``hyper_state`` (config ``t``: layers, lr, gamma, alpha, target_tau): a tanh-Gaussian actor
    and twin critics, TorchRL's ``SACLoss`` with a fixed entropy coefficient."""
    spec = per_sample_spec(action_spec)
    A = int(spec.shape[-1])
    actor = _tanh_actor(nn.Sequential(MLP(in_features=in_dim, out_features=2 * A, num_cells=list(t.layers),
                                          activation_class=nn.ReLU), NormalParamExtractor()), [HYPER_STATE], spec)
    qvalue = ValueOperator(MLP(in_features=in_dim + A, out_features=1, num_cells=list(t.layers),
                               activation_class=nn.ReLU), in_keys=[HYPER_STATE, "action"])  # (MLP concatenates)
    loss = _sac_loss(actor, qvalue, t.gamma, t.alpha).to(device)
    optim = torch.optim.Adam(loss.parameters(), lr=t.lr)
    return OfflineAgent(actor.to(device), loss, optim, SoftUpdate(loss, tau=t.target_tau))
