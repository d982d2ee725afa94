"""variBAD's posterior as an env transform (Zintgraf et al., ICLR 2020)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms.utils import _get_reset

from brl_torchrl.encoding import action_size, observation_size
from brl_torchrl.modules.varibad import TrajectoryEncoder
from brl_torchrl.transforms.utils import EnvCheckedTransform, add_state_specs, reset_where

__all__ = ["VAEBelief"]


class VAEBelief(EnvCheckedTransform):
    """Appends variBAD's posterior ``q(m | τ:t) = N(μ_t, diag(exp(logvar_t)))`` to the observation.

    At each step the encoder reads ``(a_t, r_{t+1}, s_{t+1})`` (``s_{t+1}`` is ``final_observation``,
    the state actually reached, when the env provides it), updates the GRU state carried in the
    tensordict under ``hidden_key`` and writes ``belief_mean`` / ``belief_logvar``. The hidden state is
    reset to ``h_0`` only when a trial starts (a reset of the sub-env), never at an inner episode end,
    and the belief after a reset is the prior ``head(h_0)``. The transform holds the very encoder
    module that the :class:`~brl_torchrl.losses.VariBADLoss` trains, so in a single-process loop updates
    are seen at once; its outputs carry no gradient (the belief is detached from the RL loss).

    Args:
        encoder: the :class:`~brl_torchrl.modules.TrajectoryEncoder` (its input sizes are checked
            against the env's specs when the transform is attached).
        observation_key, action_key, reward_key: env keys; ``next_observation_key`` defaults to
            ``"final_observation"`` when the env has it, else ``observation_key``.
        hidden_key, mean_key, logvar_key: keys written.

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import varibad_gridworld
        >>> from brl_torchrl.modules import TrajectoryEncoder
        >>> base = TabularBAMDPEnv(varibad_gridworld(), num_envs=4, episodes_per_trial=4, horizon=15,
        ...                        observation_mode="coords", seed=0)
        >>> env = TransformedEnv(base, VAEBelief(TrajectoryEncoder(obs_dim=2, action_dim=5)))
        >>> env.rollout(3)["next", "belief_mean"].shape
        torch.Size([4, 3, 5])
    """

    def __init__(
        self,
        encoder: TrajectoryEncoder,
        *,
        observation_key="observation",
        next_observation_key=None,
        action_key="action",
        reward_key="reward",
        hidden_key="vae_hidden",
        mean_key="belief_mean",
        logvar_key="belief_logvar",
    ):
        if not isinstance(encoder, TrajectoryEncoder):
            raise TypeError(f"VAEBelief: encoder must be a TrajectoryEncoder, got {type(encoder).__name__}")
        super().__init__(in_keys=[], out_keys=[hidden_key, mean_key, logvar_key])
        self.encoder = encoder
        self.observation_key = observation_key
        self._next_obs_key_arg = next_observation_key
        self.next_observation_key = next_observation_key or observation_key
        self.action_key, self.reward_key = action_key, reward_key
        self.hidden_key, self.mean_key, self.logvar_key = hidden_key, mean_key, logvar_key
        self._checked = False

    # ------------------------------------------------------------------ specs
    def _check_env(self, parent) -> None:
        obs_specs = parent.full_observation_spec
        nk = self._next_obs_key_arg
        if nk is None:
            nk = "final_observation" if "final_observation" in obs_specs.keys() else self.observation_key
        self.next_observation_key = nk
        spec = obs_specs.get(nk, None)
        if spec is None:
            raise ValueError(f"VAEBelief: the env has no {nk!r} observation")
        d = observation_size(spec, "VAEBelief", nk)
        act_spec = parent.full_action_spec.get(self.action_key, None)
        if act_spec is None:
            raise ValueError(f"VAEBelief: the env has no {self.action_key!r} action")
        a, discrete = action_size(act_spec)
        if self.reward_key not in parent.full_reward_spec.keys():
            raise ValueError(f"VAEBelief: the env has no {self.reward_key!r} reward")
        enc = self.encoder
        if (d, a, discrete) != (enc.obs_dim, enc.action_dim, enc.discrete_actions):
            raise ValueError(
                f"VAEBelief: the encoder was built for obs_dim={enc.obs_dim}, action_dim={enc.action_dim} "
                f"({'discrete' if enc.discrete_actions else 'continuous'} actions) but the env's specs give "
                f"obs_dim={d} ({nk!r}), action_dim={a} ({'discrete' if discrete else 'continuous'} "
                f"{self.action_key!r}); build the encoder from the env's specs"
            )
        self._checked = True

    def _new_specs(self, batch, device) -> Composite:
        enc = self.encoder
        return Composite(
            {
                self.hidden_key: Unbounded((*batch, enc.hidden_size), device=device),
                self.mean_key: Unbounded((*batch, enc.latent_dim), device=device),
                self.logvar_key: Unbounded((*batch, enc.latent_dim), device=device),
            },
            shape=batch,
            device=device,
        )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.parent is not None and not self._checked:
            self._check_env(self.parent)
        observation_spec.update(self._new_specs(observation_spec.shape, observation_spec.device))
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        return add_state_specs(input_spec, self._new_specs(input_spec.shape, input_spec.device))

    # ------------------------------------------------------------------ hooks
    def _write(self, td: TensorDictBase, hidden: torch.Tensor) -> None:
        mean, logvar = self.encoder.posterior(hidden)
        td.set(self.hidden_key, hidden)
        td.set(self.mean_key, mean)
        td.set(self.logvar_key, logvar)

    @torch.no_grad()
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        h0 = self.encoder.initial_hidden(batch, device=tensordict_reset.device)
        old = tensordict.get(self.hidden_key, None) if tensordict is not None else None
        reset = _get_reset("_reset", tensordict) if tensordict is not None else None
        if old is not None and reset is not None:
            h0 = reset_where(reset.reshape(batch), old, h0)
        self._write(tensordict_reset, h0)
        return tensordict_reset

    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        h = self.encoder.step(
            tensordict.get(self.hidden_key),
            tensordict.get(self.action_key),
            next_tensordict.get(self.reward_key),
            next_tensordict.get(self.next_observation_key),
        )
        self._write(next_tensordict, h)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError("VAEBelief is an env transform: it needs (a, r, s') from env.step")
