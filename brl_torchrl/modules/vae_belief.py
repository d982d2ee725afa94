"""variBAD's posterior computed policy-side: the encoder as a TensorDict module (Zintgraf et al. 2020)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import TensorDictPrimer

from .varibad import TrajectoryEncoder

__all__ = ["VAEBeliefModule"]


class VAEBeliefModule(TensorDictModuleBase):
    """The :class:`VAEBelief` computation run policy-side (e.g. in front of the actor of a distributed
    collector's policy) instead of as an env transform.

    At time ``t`` it reads the previous transition from :class:`~brl_torchrl.transforms.RL2Inputs`
    (``prev_action``, ``prev_reward``) and the state reached (``final_observation``), updates the GRU state
    ``h_t = GRU(e(a_{t-1}, r_t, s_t), h_{t-1})`` (``h_0`` where ``is_init``, from ``InitTracker``,
    marks a trial start) and writes ``belief_mean`` / ``belief_logvar`` and ``("next", hidden_key)``.
    The env needs ``RL2Inputs()``, ``InitTracker()`` and the primer :meth:`make_tensordict_primer`.
    It gives the same beliefs as the transform (tested); like it, it carries no gradient.

    Example:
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
        super().__init__()
        if not isinstance(encoder, TrajectoryEncoder):
            raise TypeError(f"VAEBeliefModule: encoder must be a TrajectoryEncoder, got {type(encoder).__name__}")
        self.encoder = encoder
        self.in_keys = [prev_action_key, prev_reward_key, observation_key, hidden_key, init_key]
        self.out_keys = [mean_key, logvar_key, ("next", hidden_key)]
        self.hidden_key, self.mean_key, self.logvar_key = hidden_key, mean_key, logvar_key

    def make_tensordict_primer(self):
        """The env transform that declares and zero-initialises the carried GRU state."""
        return TensorDictPrimer({self.hidden_key: Unbounded(shape=(self.encoder.hidden_size,))},
                                expand_specs=True)

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        prev_a, prev_r, obs, hidden_key, init_key = self.in_keys
        hidden = tensordict.get(hidden_key)
        init = tensordict.get(init_key)
        h = self.encoder.step(hidden, tensordict.get(prev_a), tensordict.get(prev_r), tensordict.get(obs))
        h0 = self.encoder.initial_hidden(hidden.shape[:-1], device=hidden.device)
        h = torch.where(init.reshape(*init.shape[: hidden.ndim - 1], 1), h0, h)
        mean, logvar = self.encoder.posterior(h)
        tensordict.set(self.mean_key, mean)
        tensordict.set(self.logvar_key, logvar)
        tensordict.set(("next", self.hidden_key), h)
        return tensordict
