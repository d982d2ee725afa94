"""The networks and update steps of the BOReL recipe: the per-task DQNs that collect the data, the VAE
trained offline, and the DQN trained offline on hyper-states (TorchRL's ``DQNLoss`` both times)."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DiscreteCQLLoss, DQNLoss, SoftUpdate

from brl_torchrl.losses import VariBADLoss
from brl_torchrl.modules import (DirectTensorDictModule, GridCellOneHot, MultiHeadBernoulliRewardDecoder,
                                 TaskDecoder, TrajectoryEncoder, grid_cell_index)

from brl_recipes.varibad.utils import Concat

__all__ = ["TaskEnsembleMLP", "CollectionAgent", "make_collection_agent", "make_vae", "make_offline_agent",
           "OfflineAgent", "hyper_state_policy", "TaskBatchSampler", "PerTaskBuffer", "mark_terminal", "TERMINALS",
           "DECODED_BELIEF_KEY", "DecodedGoalBelief", "decoded_belief_policy", "decode_hyper_states"]


# ---------------------------------------------------------------------------------------------- collection
class TaskEnsembleMLP(nn.Module):
    """``K`` independent MLPs evaluated in one batched call: row ``b`` of the input goes through member
    ``slot[b]`` (``h ← act(h·W[slot] + b[slot])``). Each member's weights are initialised as
    ``nn.Linear`` initialises its own, and only the rows routed to a member reach its gradients, so
    training the ensemble on a mixed batch trains ``K`` separate networks (Adam's per-parameter steps
    make the shared optimiser no coupling either).

    Examples:
        >>> net = TaskEnsembleMLP(3, in_dim=2, out_dim=5, layers=[16, 16])
        >>> net(torch.zeros(4, 2), torch.tensor([0, 1, 2, 0])).shape
        torch.Size([4, 5])
    """

    def __init__(self, num_members: int, in_dim: int, out_dim: int, layers: list[int], activation=nn.ReLU):
        super().__init__()
        dims = [in_dim, *layers, out_dim]
        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        for i, o in zip(dims[:-1], dims[1:], strict=True):
            lins = [nn.Linear(i, o) for _ in range(num_members)]
            self.weights.append(nn.Parameter(torch.stack([lin.weight.detach().T for lin in lins])))
            self.biases.append(nn.Parameter(torch.stack([lin.bias.detach() for lin in lins])))
        self.activation = activation()
        self.num_members = num_members

    def forward(self, x: torch.Tensor, slot: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        slot = slot.reshape(lead).long()
        last = len(self.weights) - 1
        K, rows = self.num_members, slot.numel()
        # a batch stratified by member (rows in K equal blocks, block k all of member k, e.g. [K, B, in] or
        # the task-major sub-envs of a collection): one batched matmul per layer
        stratified = rows > 0 and rows % K == 0 and bool(
            (slot.reshape(K, -1) == torch.arange(K, device=slot.device).unsqueeze(-1)).all())
        h = x.reshape(K, rows // K, x.shape[-1]) if stratified else x
        for n, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if stratified:
                h = torch.baddbmm(b.unsqueeze(1), h, w)
            else:
                h = torch.einsum("...i,...io->...o", h, w[slot]) + b[slot]
            if n < last:
                h = self.activation(h)
        return h.reshape(*lead, h.shape[-1])


class _GoalSlotQ(nn.Module):
    """Q-values of the DQN of each row's task: the task vector (the goal cell) picks the member."""

    def __init__(self, goal_cells: torch.Tensor, num_states: int, ensemble: TaskEnsembleMLP):
        super().__init__()
        slot = torch.full((num_states,), -1, dtype=torch.long)
        slot[goal_cells.long()] = torch.arange(len(goal_cells))
        self.register_buffer("slot_of_cell", slot)
        self.ensemble = ensemble

    def forward(self, observation: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        slot = self.slot_of_cell[task[..., 0].round().long()]
        if bool((slot < 0).any()):
            raise ValueError("collection DQN: a sub-env's task is not one of the collected goals")
        return self.ensemble(observation, slot)


def q_learning_step(loss_module, optim, target: SoftUpdate, batch: TensorDict, weights: dict | None = None
                    ) -> float:
    """One gradient step on the sum of ``loss_module(batch)``'s ``loss*`` terms (each times its entry in
    ``weights``, default 1), then the target network's Polyak update; returns the loss."""
    weights = weights or {}
    out = loss_module(batch)
    loss = sum(v * weights.get(k, 1.0) for k, v in out.items() if k.startswith("loss"))
    optim.zero_grad(set_to_none=True)
    loss.backward()
    optim.step()
    target.step()
    return float(loss.detach())


class PerTaskBuffer:
    """The collecting DQNs' replay buffers, one per task, in one ``[K, capacity]`` TensorDict: ``extend``
    takes ``[K, n]`` transitions (n new ones of every task), ``sample(B)`` returns ``[K, B]`` (B uniform
    draws from each task's own transitions), so every DQN learns from its own task's data alone."""

    def __init__(self, num_tasks: int, capacity: int, generator: torch.Generator | None = None):
        self.K, self.capacity, self.count = num_tasks, capacity, 0
        self.data: TensorDict | None = None
        self.gen = generator

    def __len__(self) -> int:
        return self.count

    def extend(self, transitions: TensorDict) -> None:
        K, n = transitions.batch_size
        if self.count + n > self.capacity:
            raise ValueError(f"PerTaskBuffer: {self.count} + {n} transitions exceed the capacity {self.capacity}")
        if self.data is None:
            self.data = transitions[:, :1].expand(K, self.capacity).clone().zero_()
        self.data[:, self.count:self.count + n] = transitions
        self.count += n

    def sample(self, batch_size: int) -> TensorDict:
        dev = self.data.device
        idx = torch.randint(self.count, (self.K, batch_size), device=dev)
        return self.data[torch.arange(self.K, device=dev).unsqueeze(-1), idx]


@dataclass
class CollectionAgent:
    """One DQN per task (an ensemble evaluated in one call), its ε-greedy exploration, loss, optimiser,
    target-network updater and replay buffer of transitions."""

    actor: QValueActor
    explore: EGreedyModule
    loss: DQNLoss
    optim: torch.optim.Optimizer
    target: SoftUpdate
    buffer: PerTaskBuffer

    @property
    def policy(self) -> nn.Module:
        return TensorDictSequential(self.actor, self.explore)

    def update(self, batch_size: int) -> float:
        return q_learning_step(self.loss, self.optim, self.target, self.buffer.sample(batch_size))

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict(),
                "explore": self.explore.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])
        self.explore.load_state_dict(state["explore"])


def make_collection_agent(c, goal_cells: torch.Tensor, num_states: int, obs_dim: int, action_spec,
                          capacity: int, device) -> CollectionAgent:
    """The per-task DQNs of ``collect`` (config ``c``: layers, lr, gamma, epsilon schedule, target
    averaging ``target_tau``); ``capacity``: transitions the replay buffer keeps (all of them: the dataset is the
    whole buffer)."""
    num_actions = int(action_spec.space.n)
    action_spec = Categorical(num_actions, device=device)  # per sample (the env's is batched)
    ensemble = TaskEnsembleMLP(len(goal_cells), obs_dim, num_actions, list(c.layers))
    qnet = DirectTensorDictModule(_GoalSlotQ(goal_cells, num_states, ensemble), in_keys=["observation", "task"],
                            out_keys=["action_value"])
    actor = QValueActor(qnet, spec=action_spec).to(device)
    explore = EGreedyModule(action_spec, eps_init=c.eps_init, eps_end=c.eps_end,
                            annealing_num_steps=1).to(device)  # (the recipe sets eps per iteration)
    loss = DQNLoss(actor, loss_function="smooth_l1", delay_value=True, double_dqn=True, action_space=action_spec)
    loss.make_value_estimator(gamma=c.gamma)
    optim = torch.optim.Adam(loss.parameters(), lr=c.lr)
    target = SoftUpdate(loss, tau=c.target_tau)
    return CollectionAgent(actor, explore, loss, optim, target, PerTaskBuffer(len(goal_cells), capacity))


# ---------------------------------------------------------------------------------------------- VAE
def make_vae(v, prior, obs_dim: int, num_actions: int, size: int, device) -> VariBADLoss:
    """variBAD's encoder and multi-head Bernoulli reward decoder (one head per cell) in a
    :class:`~brl_torchrl.losses.VariBADLoss`, config ``v`` (latent, GRU size, embeddings, KL weight); with
    ``v.decode_task`` also variBAD's task decoder, a categorical ``p(goal cell | m_t)`` trained by the
    cross-entropy to the trial's goal at every step; with ``v.state_input="cell"`` the encoder embeds the
    cell's one-hot (:class:`~brl_torchrl.modules.GridCellOneHot`) instead of its ``(x, y)``."""
    cells = GridCellOneHot(size) if v.get("state_input", "coords") == "cell" else None
    encoder = TrajectoryEncoder(obs_dim, num_actions, v.latent_dim, v.hidden_size,
                                action_embedding=v.action_embedding, reward_embedding=v.reward_embedding,
                                state_embedding=v.state_embedding, discrete_actions=True, state_features=cells)
    decoder = MultiHeadBernoulliRewardDecoder(v.latent_dim, prior.num_states, list(v.decoder_layers),
                                              cell_index=grid_cell_index(size), positive_reward=prior.goal_reward)
    task_decoder = (TaskDecoder(v.latent_dim, num_tasks=prior.num_states, layers=list(v.decoder_layers))
                    if v.get("decode_task") else None)
    return VariBADLoss(encoder, reward_decoder=decoder, task_decoder=task_decoder, kl_weight=v.kl_weight,
                       kl_to=v.kl_to, elbo_subsample=v.get("elbo_subsample"),
                       decode_subsample=v.get("decode_subsample")).to(device)


# ---------------------------------------------------------------------------------------------- offline RL
HYPER_STATE = "hyper_state"


#: where :class:`DecodedGoalBelief` writes the VAE's belief read out over the cells (``online.belief=decoded``)
DECODED_BELIEF_KEY = "decoded_goal_belief"


class DecodedGoalBelief(nn.Module):
    """The VAE's belief as a goal distribution over the cells: the multi-head reward decoder's heads at the
    posterior mean, ``q(c) ∝ p(r = goal reward | m, c)`` (the gridworld has one goal). A function of ``m``
    alone, in coordinates that keep their meaning while the encoder's latent space moves. Any decoder with
    ``probabilities(m)`` over the cells serves (a categorical task decoder's are already normalised).

    Examples:
        >>> dec = MultiHeadBernoulliRewardDecoder(5, 25, cell_index=grid_cell_index(5))
        >>> q = DecodedGoalBelief(dec)(torch.zeros(3, 5))
        >>> q.shape, torch.allclose(q.sum(-1), torch.ones(3))
        (torch.Size([3, 25]), True)
    """

    def __init__(self, decoder: MultiHeadBernoulliRewardDecoder):
        super().__init__()
        self.decoder = decoder

    @torch.no_grad()
    def forward(self, mean: torch.Tensor) -> torch.Tensor:
        q = self.decoder.probabilities(mean)
        return q / q.sum(-1, keepdim=True)


def decoded_belief_policy(actor: QValueActor, decoder: MultiHeadBernoulliRewardDecoder,
                          mean_key="belief_mean") -> TensorDictSequential:
    """:func:`hyper_state_policy` on ``(s, q)``, ``q`` the :class:`DecodedGoalBelief` of the VAE's posterior mean
    (``VAEBelief``'s ``mean_key``)."""
    decode = DirectTensorDictModule(DecodedGoalBelief(decoder), in_keys=[mean_key], out_keys=[DECODED_BELIEF_KEY])
    return TensorDictSequential(decode, hyper_state_policy(actor, belief_keys=(DECODED_BELIEF_KEY,)))


def decode_hyper_states(batch: TensorDict, decoder: MultiHeadBernoulliRewardDecoder, obs_dim: int,
                        mean_key="belief_mean") -> TensorDict:
    """Replace the ``(s, μ, logvar)`` hyper-states :class:`~brl_torchrl.data.StateRelabel` wrote (root and
    ``"next"``) by ``(s, q(μ))``, ``q`` the :class:`DecodedGoalBelief`."""
    decode = DecodedGoalBelief(decoder)
    for part in (batch, batch.get("next")):
        s = part.get(HYPER_STATE)[..., :obs_dim]
        part.set(HYPER_STATE, torch.cat([s, decode(part.get(mean_key)).to(s.dtype)], -1))
    return batch


def hyper_state_policy(actor: QValueActor, observation_key="observation",
                       belief_keys=("belief_mean", "belief_logvar")) -> TensorDictSequential:
    """The acting policy of a DQN on hyper-states: ``hyper_state = (s, μ, logvar)`` (what
    :func:`~brl_torchrl.data.relabel_states` wrote into the dataset) from the keys
    :class:`~brl_torchrl.beliefs.VAEBelief` writes online, then the greedy action. Other beliefs give
    other ``belief_keys``, e.g. ``("goal_posterior",)`` for the exact
    :class:`~brl_torchrl.beliefs.GoalPosterior` (``hyper_state = (s, b)``)."""
    concat = DirectTensorDictModule(Concat(), in_keys=[observation_key, *belief_keys], out_keys=[HYPER_STATE])
    return TensorDictSequential(concat, actor)


@dataclass
class OfflineAgent:
    """The DQN trained on the hyper-state dataset: Q-network, loss (with its target network), optimiser."""

    actor: QValueActor
    loss: DQNLoss | DiscreteCQLLoss
    optim: torch.optim.Optimizer
    target: SoftUpdate
    cql_weight: float = 1.0  # α of the conservative term (cql only)

    def update(self, batch: TensorDict) -> float:
        return q_learning_step(self.loss, self.optim, self.target, batch, {"loss_cql": self.cql_weight})


def make_offline_agent(t, in_dim: int, action_spec, device) -> OfflineAgent:
    """DQN (double, Huber, Polyak-averaged target) on ``hyper_state``, config ``t``; ``t.loss="cql"``:
    TorchRL's ``DiscreteCQLLoss`` instead (the TD loss plus ``t.cql_weight`` times
    ``logsumexp_a Q(s, a) − Q(s, a_data)``, which
    keeps the Q-values of actions the data lack from being overestimated)."""
    action_spec = Categorical(int(action_spec.space.n), device=device)  # per sample
    net = MLP(in_features=in_dim, out_features=int(action_spec.space.n), num_cells=list(t.layers),
              activation_class=nn.ReLU)
    actor = QValueActor(net, in_keys=[HYPER_STATE], spec=action_spec).to(device)
    if t.get("loss", "dqn") == "cql":
        loss = DiscreteCQLLoss(actor, loss_function="smooth_l1", delay_value=True, action_space=action_spec)
    else:
        loss = DQNLoss(actor, loss_function="smooth_l1", delay_value=True, double_dqn=True,
                       action_space=action_spec)
    loss.make_value_estimator(gamma=t.gamma)
    optim = torch.optim.Adam(loss.parameters(), lr=t.lr)
    return OfflineAgent(actor, loss, optim, SoftUpdate(loss, tau=t.target_tau), float(t.get("cql_weight", 1.0)))


class TaskBatchSampler:
    """BOReL's meta-batches: ``tasks`` tasks drawn without replacement, ``per_task`` transitions of each
    (uniform over the task's trials and steps), from ``data`` ``[N, T]`` whose task ``k`` holds rows
    ``offsets[k] : offsets[k] + counts[k]``. ``("next", "terminated")`` is set by :func:`mark_terminal`."""

    def __init__(self, data: TensorDict, offsets: torch.Tensor, counts: torch.Tensor, tasks: int, per_task: int,
                 generator: torch.Generator, terminal: str = "goal", goal_reward: float = 1.0):
        if tasks > len(offsets):
            raise ValueError(f"train.tasks_per_batch={tasks}: the dataset has only {len(offsets)} tasks")
        self.data, self.offsets, self.counts = data, offsets, counts
        self.tasks, self.per_task, self.gen = tasks, per_task, generator
        self.terminal, self.goal_reward = terminal, goal_reward
        self.T = data.batch_size[1]

    def sample(self) -> TensorDict:
        k = torch.randperm(len(self.offsets), generator=self.gen)[: self.tasks].repeat_interleave(self.per_task)
        n = k.numel()
        rows = self.offsets[k] + (torch.rand(n, generator=self.gen) * self.counts[k]).long().clamp_max(
            self.counts[k] - 1)
        ts = torch.randint(self.T, (n,), generator=self.gen)
        return mark_terminal(self.data[rows, ts], self.terminal, self.goal_reward)


TERMINALS = ("goal", "trial_end")


def mark_terminal(batch: TensorDict, terminal: str, goal_reward: float = 1.0) -> TensorDict:
    """Set ``("next", "terminated")``, where the Q-target stops bootstrapping: ``"goal"`` at a transition
    that pays the goal reward (the reference's choice: reaching the goal ends the value, so Q-learning
    learns the discounted time to find the goal under the belief; the hyper-state has no clock, and
    values bootstrapped through the rest of the trial alias states of different times), ``"trial_end"``
    at the trial's last step."""
    if terminal == "goal":
        term = batch.get(("next", "reward")) >= goal_reward
    elif terminal == "trial_end":
        term = batch.get(("next", "done")).clone()
    else:
        raise ValueError(f"terminal must be one of {TERMINALS}, got {terminal!r}")
    batch.set(("next", "terminated"), term)
    return batch
