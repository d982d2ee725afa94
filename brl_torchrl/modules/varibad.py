"""variBAD networks: the trajectory encoder ``q(m | τ:t)`` and the decoders of the ELBO.

Zintgraf et al., "VariBAD: A Very Good Method for Bayes-Adaptive Deep RL via Meta-Learning", ICLR 2020.
The encoder embeds each transition ``(a_t, r_{t+1}, s_{t+1})``, aggregates the embeddings with a GRU and
maps its hidden state ``h_t`` to a diagonal Gaussian posterior ``N(μ_t, diag(exp(logvar_t)))``; the
prior (``t = 0``) is the head's output at the initial hidden state ``h_0 = 0``. The decoders
reconstruct rewards ``p(r_{j+1} | s_{j+1}, m)`` (one Bernoulli head per cell, or a regression on
``(s_j, a_j, s_{j+1})``), states ``p(s_{j+1} | s_j, a_j, m)`` and the task.
"""
from __future__ import annotations

from typing import Callable, Sequence

import torch
from torch import nn
from torchrl.modules import MLP

__all__ = [
    "TrajectoryEncoder",
    "MultiHeadBernoulliRewardDecoder",
    "RewardRegressionDecoder",
    "StateTransitionDecoder",
    "TaskDecoder",
    "mlp",
    "grid_cell_index",
    "GridCellOneHot",
]


def _check_size(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def mlp(in_dim: int, layers: Sequence[int], out_dim: int | None, activation=nn.ReLU) -> nn.Sequential:
    """``Linear → activation`` for each width in ``layers``, then an optional linear output layer.

    A :class:`torchrl.modules.MLP` (an ``nn.Sequential`` with the same layers, in the same order, so the
    parameter names and the seeded default ``nn.Linear`` initialisation are those of a hand-built stack).
    Without an output layer (``out_dim=None``) the last hidden layer is activated
    (``activate_last_layer=True``); with neither hidden nor output layers the result is an empty
    ``nn.Sequential`` (the identity), which a :class:`~torchrl.modules.MLP` cannot express.

    Examples:
        >>> net = mlp(3, [8, 8], 2)
        >>> type(net).__name__, len(net), net(torch.zeros(4, 3)).shape
        ('MLP', 5, torch.Size([4, 2]))
    """
    widths = [_check_size(f"layers[{i}]", int(width), 1) for i, width in enumerate(layers)]
    if out_dim is None:
        if not widths:
            return nn.Sequential()
        return MLP(in_features=in_dim, out_features=widths[-1], num_cells=widths[:-1],
                   activation_class=activation, activate_last_layer=True)
    return MLP(in_features=in_dim, out_features=out_dim, num_cells=widths, activation_class=activation)


def _embedding(in_dim: int, size: int) -> nn.Module | None:
    return nn.Sequential(nn.Linear(in_dim, size), nn.ReLU()) if size > 0 else None


def _hooked(module: nn.Module) -> bool:
    return bool(module._forward_hooks or module._forward_pre_hooks or nn.modules.module._global_forward_hooks
                or nn.modules.module._global_forward_pre_hooks)


def _float(x: torch.Tensor) -> torch.Tensor:
    """``x.float()`` without the call when ``x`` is float32 already (``float()`` then returns ``x`` itself)."""
    return x if x.dtype is torch.float32 else x.float()


def _apply(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``module(x)``; for a ``Linear`` or a ``Sequential`` of ``Linear`` / ``ReLU`` layers without hooks (the
    embeddings, heads and ``mlp`` stacks built here) by the layers' functional ops, which give the same values
    bit for bit without the cost of a module call per layer (on a CPU that call costs as much as a small
    layer)."""
    kind = type(module)
    if kind is nn.Linear and not _hooked(module):
        return nn.functional.linear(x, module.weight, module.bias)
    if not (kind is nn.Sequential or (kind is MLP and not module._reshape_out)) or _hooked(module):
        return module(x)
    for layer in module:
        kind = type(layer)
        if kind is nn.Linear and not _hooked(layer):
            x = nn.functional.linear(x, layer.weight, layer.bias)
        elif kind is nn.ReLU and not _hooked(layer):
            x = torch.relu(x)
        else:
            x = layer(x)
    return x


class TrajectoryEncoder(nn.Module):
    """Recurrent encoder of a trial's transitions into a Gaussian belief over the task embedding ``m``.

    ``e_t = [f_a(a_t), f_r(r_{t+1}), f_s(s_{t+1})]``, ``h_{t+1} = GRU(e_t, h_t)``, ``h_0 = 0``,
    ``(μ_t, logvar_t) = head(h_t)``. An embedding size of 0 means "not fed".

    Args:
        obs_dim: size of the (vector) observation ``s``.
        action_dim: size of the action input (number of actions for discrete actions, which are
            one-hot encoded; the action vector's size for continuous ones).
        latent_dim: size of ``m`` (> 0).
        hidden_size: GRU units.
        action_embedding, reward_embedding, state_embedding: embedding sizes (0: input not fed).
        layers_after_gru: hidden layers between the GRU and the Gaussian head.
        discrete_actions: whether actions arrive as indices (one-hot encoded here).
        state_features: a module applied to ``s`` before its embedding (for instance
            :class:`GridCellOneHot`: a grid cell one-hot instead of its coordinates); its
            ``out_features`` is the embedding's input size. ``None``: ``s`` as it is.

    Examples:
        >>> import torch
        >>> enc = TrajectoryEncoder(obs_dim=2, action_dim=5, latent_dim=5)
        >>> h = enc.initial_hidden((3,))
        >>> h = enc.step(h, torch.tensor([1, 2, 0]), torch.zeros(3, 1), torch.zeros(3, 2))
        >>> [t.shape for t in enc.posterior(h)]
        [torch.Size([3, 5]), torch.Size([3, 5])]
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        latent_dim: int = 5,
        hidden_size: int = 64,
        *,
        action_embedding: int = 0,
        reward_embedding: int = 8,
        state_embedding: int = 8,
        layers_after_gru: Sequence[int] = (),
        discrete_actions: bool = True,
        state_features: nn.Module | None = None,
    ):
        super().__init__()
        self.obs_dim = _check_size("obs_dim", obs_dim, 1)
        if state_features is not None and not isinstance(getattr(state_features, "out_features", None), int):
            raise ValueError(f"TrajectoryEncoder: state_features must be a module with an integer out_features "
                             f"(its output size), got {type(state_features).__name__}")
        self.action_dim = _check_size("action_dim", action_dim, 1)
        self.latent_dim = _check_size("latent_dim", latent_dim, 1)
        self.hidden_size = _check_size("hidden_size", hidden_size, 1)
        for name, v in (("action_embedding", action_embedding), ("reward_embedding", reward_embedding),
                        ("state_embedding", state_embedding)):
            _check_size(name, v, 0)
        if action_embedding + reward_embedding + state_embedding == 0:
            raise ValueError("TrajectoryEncoder: at least one of action/reward/state_embedding must be > 0")
        self.discrete_actions = discrete_actions
        self.embed_action = _embedding(action_dim, action_embedding)
        self.embed_reward = _embedding(1, reward_embedding)
        self.state_features = state_features
        self.embed_state = _embedding(obs_dim if state_features is None else state_features.out_features,
                                      state_embedding)
        self.gru = nn.GRU(action_embedding + reward_embedding + state_embedding, hidden_size, batch_first=True)
        self.after = mlp(hidden_size, layers_after_gru, None)
        d = int(layers_after_gru[-1]) if len(layers_after_gru) else hidden_size
        self.fc_mean = nn.Linear(d, latent_dim)
        self.fc_logvar = nn.Linear(d, latent_dim)

    def initial_hidden(self, batch_shape: Sequence[int], device=None) -> torch.Tensor:
        """``h_0 = 0`` of shape ``[*batch_shape, hidden_size]``."""
        return torch.zeros(*batch_shape, self.hidden_size, device=device or self.fc_mean.weight.device)

    def _action_input(self, action: torch.Tensor, batch_ndim: int) -> torch.Tensor:
        # Index actions have the batch's dims only; one-hot / vector actions have one more.
        if self.discrete_actions and action.ndim == batch_ndim and not action.is_floating_point():
            return nn.functional.one_hot(action.long(), self.action_dim).float()
        return _float(action)

    def embed(self, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        """Transition embeddings ``e_t`` (``[*, E]``) from actions, rewards ``[*, 1]`` and next states."""
        parts = []
        if self.embed_action is not None:
            parts.append(_apply(self.embed_action, self._action_input(action, reward.ndim - 1)))
        if self.embed_reward is not None:
            parts.append(_apply(self.embed_reward, _float(reward)))
        if self.embed_state is not None:
            s = next_obs if self.state_features is None else self.state_features(next_obs)
            parts.append(_apply(self.embed_state, _float(s)))
        return torch.cat(parts, -1)

    def posterior(self, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(μ, logvar)`` of ``q(m | h)``."""
        x = _apply(self.after, hidden)
        return _apply(self.fc_mean, x), _apply(self.fc_logvar, x)

    def step(self, hidden, action, reward, next_obs) -> torch.Tensor:
        """One GRU step ``h_{t+1} = GRU(e_t, h_t)`` for a batch ``[*B]`` of sub-envs.

        On the encoder's own one-layer GRU this is ``torch.gru_cell`` on the GRU's weights: the values of
        ``nn.GRU`` on a one-step sequence without its per-call cost (which on a CPU is as large as the cell's
        own maths for a few sub-envs); any other GRU is called as a module."""
        flat = hidden.ndim == 2  # one batch dim: no reshapes (each is a dispatch, as costly as a small op)
        e = self.embed(action, reward, next_obs)
        h = hidden
        if not flat:
            e, h = e.reshape(-1, self.gru.input_size), hidden.reshape(-1, self.hidden_size)
        gru = self.gru
        if (type(gru) is nn.GRU and gru.num_layers == 1 and gru.bias and not gru.bidirectional
                and not _hooked(gru)):
            h = torch.gru_cell(e, h, gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
        else:
            _, h = gru(e.unsqueeze(1), h.unsqueeze(0).contiguous())
            h = h[0]
        return h if flat else h.reshape(*hidden.shape[:-1], self.hidden_size)

    def forward(self, action, reward, next_obs, hidden: torch.Tensor | None = None, *,
                tbptt: int | None = None) -> torch.Tensor:
        """Hidden states ``[B, T+1, H]`` (``h_0 … h_T``) of whole trajectories ``[B, T, ...]``.

        ``tbptt``: truncated backpropagation through time — the carried state is detached every ``tbptt``
        steps, so a gradient reaches at most ``tbptt`` transitions back (the values are unchanged)."""
        B, T = reward.shape[:2]
        if hidden is None:
            hidden = self.initial_hidden((B,), device=reward.device)
        if tbptt is not None and (isinstance(tbptt, bool) or not isinstance(tbptt, int) or tbptt < 1):
            raise ValueError(f"TrajectoryEncoder: tbptt must be None or an integer >= 1, got {tbptt!r}")
        e = self.embed(action, reward, next_obs)
        h = hidden.unsqueeze(0).contiguous()
        if tbptt is None or tbptt >= T:
            out, _ = self.gru(e, h)
        else:
            chunks = []
            for start in range(0, T, tbptt):
                chunk, h = self.gru(e[:, start:start + tbptt], h)
                chunks.append(chunk)
                h = h.detach()
            out = torch.cat(chunks, 1)
        return torch.cat([hidden.unsqueeze(1), out], 1)


def grid_cell_index(size: int) -> Callable[[torch.Tensor], torch.Tensor]:
    """Map ``(x, y)`` coordinates of a ``size × size`` grid to the cell index ``x·size + y``. Coordinates
    off the grid raise ``ValueError`` (``(0, size)`` would otherwise read as cell ``size``, i.e. ``(1, 0)``)."""

    def index(coords: torch.Tensor) -> torch.Tensor:
        c = coords.round().long()
        if bool(((c < 0) | (c >= size)).any()):
            raise ValueError(f"grid cell index: coordinates must lie in [0, {size - 1}] (a {size} x {size} grid), "
                             f"got values in [{int(c.min())}, {int(c.max())}]")
        return c[..., 0] * size + c[..., 1]

    return index


class GridCellOneHot(nn.Module):
    """``(x, y)`` coordinates of a ``size × size`` grid → the one-hot of cell ``x·size + y`` (float32
    ``[*, size²]``).

    An encoder input that makes a memory of visited cells a sum of one-hots rather than a function of
    the two coordinates (``TrajectoryEncoder(state_features=GridCellOneHot(size))``). Coordinates off
    the grid raise ``ValueError``.

    Examples:
        >>> import torch
        >>> GridCellOneHot(3)(torch.tensor([[0., 1.], [2., 2.]])).argmax(-1)  # cells 0·3+1 and 2·3+2
        tensor([1, 8])
    """

    def __init__(self, size: int):
        super().__init__()
        self.size = _check_size("size", size, 1)
        self.out_features = self.size * self.size
        self._index = grid_cell_index(self.size)

    def forward(self, coords: torch.Tensor) -> torch.Tensor:
        if coords.shape[-1] != 2:
            raise ValueError(f"GridCellOneHot: expected (x, y) coordinates in the last dimension, got shape "
                             f"{tuple(coords.shape)}")
        return nn.functional.one_hot(self._index(coords), self.out_features).float()

    def extra_repr(self) -> str:
        return f"size={self.size}"


class MultiHeadBernoulliRewardDecoder(nn.Module):
    """``p(r = r⁺ | s', m) = σ(f(m)[s'])``: one Bernoulli logit per cell from the latent alone.

    Args:
        latent_dim: size of ``m``.
        num_cells: number of heads (states).
        layers: hidden widths.
        cell_index: maps next observations to cell indices (default: the observation is the index).
        positive_reward: the reward value that counts as a success (targets are ``r == r⁺``).

    Examples:
        >>> dec = MultiHeadBernoulliRewardDecoder(5, num_cells=25, cell_index=grid_cell_index(5))
        >>> dec(torch.zeros(4, 5)).shape
        torch.Size([4, 25])
    """

    def __init__(self, latent_dim: int, num_cells: int, layers: Sequence[int] = (32, 32), *,
                 cell_index: Callable[[torch.Tensor], torch.Tensor] | None = None, positive_reward: float = 1.0):
        super().__init__()
        _check_size("latent_dim", latent_dim, 1)
        self.num_cells = _check_size("num_cells", num_cells, 2)
        self.net = mlp(latent_dim, layers, num_cells)
        self.cell_index = cell_index
        self.positive_reward = positive_reward

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        return self.net(latent)

    def cells(self, next_obs: torch.Tensor) -> torch.Tensor:
        if self.cell_index is not None:
            return self.cell_index(next_obs)
        return next_obs.long().reshape(next_obs.shape[:-1]) if next_obs.shape[-1:] == (1,) else next_obs.long()

    def probabilities(self, latent: torch.Tensor) -> torch.Tensor:
        """Per-cell success probabilities ``σ(f(m))`` (what the belief pictures show)."""
        return torch.sigmoid(self(latent))

    def nll(self, latent, obs, action, next_obs, reward) -> torch.Tensor:
        """``−log p(r_{j+1} | s_{j+1}, m_t)`` for latents ``[B, E, L]`` and decodes ``[B, D, ...]``.

        Returns ``[B, E, D]``.
        """
        logits = self(latent)  # [B, E, S]
        cells = self.cells(next_obs)  # [B, D]
        idx = cells.unsqueeze(1).expand(-1, logits.shape[1], -1)
        chosen = logits.gather(-1, idx)  # [B, E, D]
        target = (reward.reshape(cells.shape) == self.positive_reward).to(chosen.dtype).unsqueeze(1)
        return nn.functional.binary_cross_entropy_with_logits(chosen, target.expand_as(chosen), reduction="none")


def _pairwise_inputs(latent, parts):
    """Broadcast latents ``[B, E, L]`` against per-decode inputs ``[B, D, d]`` to ``[B, E, D, L + Σd]``."""
    B, E, L = latent.shape
    D = parts[0].shape[1] if parts else 1
    z = latent.unsqueeze(2).expand(B, E, D, L)
    if not parts:
        return z
    x = torch.cat([p.float() for p in parts], -1).unsqueeze(1).expand(B, E, D, -1)
    return torch.cat([z, x], -1)


class _TransitionDecoder(nn.Module):
    def __init__(self, latent_dim, obs_dim, action_dim, layers, out_dim, *, input_state, input_action,
                 input_next_state, discrete_actions):
        super().__init__()
        _check_size("latent_dim", latent_dim, 1)
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.input_state, self.input_action, self.input_next_state = input_state, input_action, input_next_state
        self.discrete_actions = discrete_actions
        d = latent_dim + obs_dim * (int(input_state) + int(input_next_state)) + action_dim * int(input_action)
        self.net = mlp(d, layers, out_dim)

    def _parts(self, obs, action, next_obs):
        parts = []
        if self.input_state:
            parts.append(obs)
        if self.input_action:
            if self.discrete_actions and action.ndim == obs.ndim - 1 and not action.is_floating_point():
                action = nn.functional.one_hot(action.long(), self.action_dim)
            parts.append(action)
        if self.input_next_state:
            parts.append(next_obs)
        return parts


class RewardRegressionDecoder(_TransitionDecoder):
    """``r̂_{j+1} = f(m, s_j, a_j, s_{j+1})`` trained by squared error (a Gaussian with unit variance).

    Examples:
        >>> dec = RewardRegressionDecoder(5, obs_dim=2, action_dim=5)
        >>> z, s = torch.zeros(3, 4, 5), torch.zeros(3, 7, 2)
        >>> dec.nll(z, s, torch.zeros(3, 7, dtype=torch.long), s, torch.zeros(3, 7, 1)).shape
        torch.Size([3, 4, 7])
    """

    def __init__(self, latent_dim: int, obs_dim: int, action_dim: int, layers: Sequence[int] = (32, 32), *,
                 input_state: bool = False, input_action: bool = False, input_next_state: bool = True,
                 discrete_actions: bool = True):
        super().__init__(latent_dim, obs_dim, action_dim, layers, 1, input_state=input_state,
                         input_action=input_action, input_next_state=input_next_state,
                         discrete_actions=discrete_actions)

    def nll(self, latent, obs, action, next_obs, reward) -> torch.Tensor:
        pred = self.net(_pairwise_inputs(latent, self._parts(obs, action, next_obs))).squeeze(-1)
        return (pred - reward.reshape(reward.shape[0], 1, -1).float()).pow(2)


class StateTransitionDecoder(_TransitionDecoder):
    """``ŝ_{j+1} = f(m, s_j, a_j)`` trained by squared error.

    Examples:
        >>> dec = StateTransitionDecoder(5, obs_dim=2, action_dim=5)
        >>> z, s = torch.zeros(3, 4, 5), torch.zeros(3, 7, 2)
        >>> dec.nll(z, s, torch.zeros(3, 7, dtype=torch.long), s).shape
        torch.Size([3, 4, 7])
    """

    def __init__(self, latent_dim: int, obs_dim: int, action_dim: int, layers: Sequence[int] = (32, 32), *,
                 discrete_actions: bool = True):
        super().__init__(latent_dim, obs_dim, action_dim, layers, obs_dim, input_state=True, input_action=True,
                         input_next_state=False, discrete_actions=discrete_actions)

    def nll(self, latent, obs, action, next_obs) -> torch.Tensor:
        pred = self.net(_pairwise_inputs(latent, self._parts(obs, action, next_obs)))
        return (pred - next_obs.float().unsqueeze(1)).pow(2).sum(-1)


class TaskDecoder(nn.Module):
    """``p(task | m)``: a categorical over task ids (``num_tasks``) or a regression on the task vector.

    Examples:
        >>> dec = TaskDecoder(5, num_tasks=25)
        >>> dec.nll(torch.zeros(3, 4, 5), torch.tensor([[1.0], [2.0], [24.0]])).shape
        torch.Size([3, 4])
        >>> torch.allclose(dec.probabilities(torch.zeros(3, 5)).sum(-1), torch.ones(3))
        True
    """

    def __init__(self, latent_dim: int, *, num_tasks: int | None = None, task_dim: int | None = None,
                 layers: Sequence[int] = (32, 32)):
        super().__init__()
        _check_size("latent_dim", latent_dim, 1)
        if (num_tasks is None) == (task_dim is None):
            raise ValueError("TaskDecoder: give exactly one of num_tasks (task ids) or task_dim (task vectors)")
        self.num_tasks, self.task_dim = num_tasks, task_dim
        self.net = mlp(latent_dim, layers, num_tasks if num_tasks is not None else task_dim)

    def probabilities(self, latent: torch.Tensor) -> torch.Tensor:
        """``p(task = i | m)`` for every task id ``i``, ``[..., num_tasks]`` (categorical decoders only)."""
        if self.num_tasks is None:
            raise ValueError("TaskDecoder.probabilities: a regression on task vectors has no distribution over "
                             "task ids (built with task_dim, not num_tasks)")
        return self.net(latent).softmax(-1)

    def nll(self, latent: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        """``−log p(task | m_t)`` for latents ``[B, E, L]`` and a per-trial task ``[B, d]``: ``[B, E]``."""
        out = self.net(latent)
        if self.num_tasks is not None:
            target = task.reshape(task.shape[0], -1)[:, 0].round().long()
            target = target.unsqueeze(1).expand(-1, out.shape[1])
            return nn.functional.cross_entropy(out.transpose(1, 2), target, reduction="none")
        return (out - task.float().reshape(task.shape[0], 1, -1)).pow(2).sum(-1)
