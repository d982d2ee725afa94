"""variBAD's posterior computed policy-side: the encoder as a TensorDict module (Zintgraf et al. 2020)."""
from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import Unbounded
from torchrl.envs.transforms import TensorDictPrimer
from torchrl.modules import GRUModule

from .direct import DirectTensorDictModule
from .varibad import TrajectoryEncoder

__all__ = ["VAEBeliefModule"]


def _sibling(key: NestedKey, suffix: str) -> NestedKey:
    """A private key next to ``key`` (``"vae_hidden"`` → ``"_vae_hidden_<suffix>"``)."""
    if isinstance(key, tuple):
        return (*key[:-1], f"_{key[-1]}_{suffix}")
    return f"_{key}_{suffix}"


def _add_layer_dim(hidden: torch.Tensor) -> torch.Tensor:
    """``[*B, H]`` (the carried key) → ``[*B, num_layers=1, H]`` (what :class:`GRUModule` reads)."""
    return hidden.unsqueeze(-2)


class _EncoderMethod(nn.Module):
    """``encoder.<name>(*args)`` as a module holding the encoder as a submodule. A ``TensorDictModule``
    around a bound method pickles that method's encoder on its own: a policy sent to a worker process
    would run the embedding and the head on private copies of the encoder that no weight sync reaches.
    Held as a submodule, the encoder stays one object through pickling."""

    def __init__(self, encoder: TrajectoryEncoder, name: str):
        super().__init__()
        self.encoder, self.name = encoder, name

    def forward(self, *args):
        return getattr(self.encoder, self.name)(*args)


def _prior_at_trial_start(gru_out: torch.Tensor, is_init: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``h_t = h_0 = 0`` where a trial starts (there is no previous transition yet), else the GRU's output.

    Returns the state the head reads and the state carried to the next step (the same tensor).
    """
    h = torch.where(is_init.reshape(*gru_out.shape[:-1], 1), torch.zeros_like(gru_out), gru_out)
    return h, h


class VAEBeliefModule(TensorDictSequential):
    """The :class:`VAEBelief` computation run policy-side (e.g. in front of the actor of a distributed
    collector's policy) instead of as an env transform.

    At time ``t`` it reads the previous transition from :class:`~brl_torchrl.transforms.RL2Inputs`
    (``prev_action``, ``prev_reward``) and the state reached (``final_observation``), updates the GRU state
    ``h_t = GRU(e(a_{t-1}, r_t, s_t), h_{t-1})`` (``h_0`` where ``is_init``, from ``InitTracker``,
    marks a trial start) and writes ``belief_mean`` / ``belief_logvar`` and ``("next", hidden_key)``.
    The env needs ``RL2Inputs()``, ``InitTracker()`` and the primer :meth:`make_tensordict_primer`.
    It gives the same beliefs as the transform (tested); like it, it carries no gradient.

    It is a :class:`~tensordict.nn.TensorDictSequential` of

    1. ``embed``: the encoder's transition embedding ``e(a, r, s')`` (a ``TensorDictModule``);
    2. ``to_gru``: the carried state ``[*B, H]`` viewed as ``[*B, 1, H]``, the layout of
       :class:`~torchrl.modules.GRUModule`;
    3. ``gru``: a :class:`~torchrl.modules.GRUModule` wrapping the encoder's own ``nn.GRU`` (the very
       parameters the :class:`~brl_torchrl.losses.VariBADLoss` trains);
    4. ``prior_at_trial_start``: ``h_t = h_0`` where ``is_init`` (GRUModule would instead take a GRU step
       from ``h_0`` on the trial start's placeholder transition), written to ``("next", hidden_key)``;
    5. ``head``: the encoder's Gaussian head ``(μ, logvar) = head(h_t)``.

    Only ``mean_key``, ``logvar_key`` and ``("next", hidden_key)`` are written back; the carried key keeps
    the transform's ``[*B, hidden_size]`` shape. The module runs one step at a time (rollouts,
    collectors); under :class:`~torchrl.modules.set_recurrent_mode` it raises, since GRUModule's
    recurrent pass would run the GRU through the trial start's placeholder transition: train the encoder
    on whole trials with :class:`~brl_torchrl.losses.VariBADLoss` instead.

    Examples:
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_torchrl.transforms import RL2Inputs
        >>> from brl_envs.domains import varibad_gridworld
        >>> from brl_torchrl.modules import TrajectoryEncoder
        >>> module = VAEBeliefModule(TrajectoryEncoder(obs_dim=2, action_dim=5))
        >>> base = TabularBAMDPEnv(varibad_gridworld(), num_envs=4, episodes_per_trial=2, horizon=15,
        ...                        observation_mode="coords", seed=0)
        >>> env = TransformedEnv(base, Compose(RL2Inputs(), InitTracker(), module.make_tensordict_primer()))
        >>> module(env.reset())["belief_mean"].shape
        torch.Size([4, 5])
    """

    def __init__(self, encoder: TrajectoryEncoder, *, observation_key="final_observation",
                 prev_action_key="prev_action", prev_reward_key="prev_reward", hidden_key="vae_hidden",
                 mean_key="belief_mean", logvar_key="belief_logvar", init_key="is_init"):
        if not isinstance(encoder, TrajectoryEncoder):
            raise TypeError(f"VAEBeliefModule: encoder must be a TrajectoryEncoder, got {type(encoder).__name__}")
        if init_key != "is_init":
            raise ValueError(f"VAEBeliefModule: torchrl's GRUModule reads the trial-start flag from 'is_init' "
                             f"(InitTracker's default key); got init_key={init_key!r}")
        embedding, gru_hidden = _sibling(hidden_key, "embedding"), _sibling(hidden_key, "gru")
        gru_out, gru_hidden_out = _sibling(hidden_key, "gru_out"), _sibling(hidden_key, "gru_hidden_out")
        state = _sibling(hidden_key, "state")
        # GRUModule's hidden output stays a private root key: the carried ("next", hidden_key) is written by
        # prior_at_trial_start, and a private key under "next" would leak out of the selection below.
        gru = GRUModule(gru=encoder.gru, in_keys=[embedding, gru_hidden, init_key],
                        out_keys=[gru_out, gru_hidden_out])
        modules = OrderedDict(
            embed=DirectTensorDictModule(_EncoderMethod(encoder, "embed"),
                                   in_keys=[prev_action_key, prev_reward_key, observation_key],
                                   out_keys=[embedding]),
            to_gru=DirectTensorDictModule(_add_layer_dim, in_keys=[hidden_key], out_keys=[gru_hidden]),
            gru=gru,
            prior_at_trial_start=DirectTensorDictModule(_prior_at_trial_start, in_keys=[gru_out, init_key],
                                                  out_keys=[state, ("next", hidden_key)]),
            head=DirectTensorDictModule(_EncoderMethod(encoder, "posterior"), in_keys=[state],
                                  out_keys=[mean_key, logvar_key]),
        )
        super().__init__(modules, selected_out_keys=[mean_key, logvar_key, ("next", hidden_key)])
        self.encoder = encoder
        self.hidden_key, self.mean_key, self.logvar_key = hidden_key, mean_key, logvar_key

    @property
    def gru_module(self) -> GRUModule:
        """The :class:`~torchrl.modules.GRUModule` around ``encoder.gru``."""
        return self.module["gru"]

    def make_tensordict_primer(self):
        """The env transform that declares and zero-initialises the carried GRU state ``[*B, hidden_size]``."""
        return TensorDictPrimer({self.hidden_key: Unbounded(shape=(self.encoder.hidden_size,))},
                                expand_specs=True)

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        if self.gru_module.recurrent_mode:
            raise NotImplementedError(
                "VAEBeliefModule runs step by step; in recurrent mode GRUModule would step the GRU through the "
                "trial start's placeholder transition. Use TrajectoryEncoder / VariBADLoss on whole trials.")
        with torch.no_grad():
            return super().forward(tensordict, *args, **kwargs)
