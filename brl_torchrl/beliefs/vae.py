"""variBAD's posterior as an env transform, and RL²'s previous-transition inputs.

Zintgraf et al., ICLR 2020 (variBAD); Duan et al. 2016 and Wang et al. 2016 (RL²).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset

from ..modules.varibad import TrajectoryEncoder
from ._state import EnvCheckedTransform, add_state_specs, reset_where

__all__ = ["VAEBelief", "VAEBeliefModule", "RL2Inputs", "action_size", "observation_size"]


def observation_size(spec, what: str, key) -> int:
    """Size of a vector observation spec, or a clear error for index (Categorical) observations."""
    if isinstance(spec, Categorical) and not isinstance(spec, OneHot):
        raise ValueError(
            f"{what}: the {key!r} observation is a discrete index ({type(spec).__name__}); the encoder "
            f"needs vector observations -- use one-hot or coordinate observations (e.g. "
            f"TabularBAMDPEnv(observation_mode='coords') or a OneHot transform)"
        )
    if len(spec.shape) == 0:
        raise ValueError(f"{what}: the {key!r} observation spec has no feature dimension")
    return int(spec.shape[-1])


def action_size(spec) -> tuple[int, bool]:
    """``(size, discrete)`` of an action spec: number of actions for discrete ones, else the vector size."""
    if isinstance(spec, (Categorical, OneHot)):
        return int(spec.space.n), True
    if isinstance(spec, (Bounded, Unbounded)) and len(spec.shape):
        return int(spec.shape[-1]), False
    raise ValueError(f"unsupported action spec {type(spec).__name__} with shape {tuple(spec.shape)}")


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


class VAEBeliefModule(TensorDictModuleBase):
    """The :class:`VAEBelief` computation run policy-side (e.g. in front of the actor of a distributed
    collector's policy) instead of as an env transform.

    At time ``t`` it reads the previous transition from :class:`RL2Inputs` (``prev_action``,
    ``prev_reward``) and the state reached (``final_observation``), updates the GRU state
    ``h_t = GRU(e(a_{t-1}, r_t, s_t), h_{t-1})`` (``h_0`` where ``is_init``, from ``InitTracker``,
    marks a trial start) and writes ``belief_mean`` / ``belief_logvar`` and ``("next", hidden_key)``.
    The env needs ``RL2Inputs()``, ``InitTracker()`` and the primer :meth:`make_tensordict_primer`.
    It gives the same beliefs as the transform (tested); like it, it carries no gradient.

    Example:
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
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
        from torchrl.envs.transforms import TensorDictPrimer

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


class RL2Inputs(Transform):
    """RL²'s extra policy inputs: the previous action (one-hot for discrete actions), reward and
    inner-episode-end flag, all zero when a trial starts (kept across inner episode ends).

    Example:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import TabularBAMDPEnv
        >>> from brl_envs.domains import varibad_gridworld
        >>> base = TabularBAMDPEnv(varibad_gridworld(), num_envs=4, episodes_per_trial=2, horizon=15,
        ...                        observation_mode="coords", seed=0)
        >>> td = TransformedEnv(base, RL2Inputs()).rollout(3)
        >>> td["next", "prev_action"].shape, td["next", "prev_reward"].shape
        (torch.Size([4, 3, 5]), torch.Size([4, 3, 1]))
    """

    def __init__(self, *, action_key="action", reward_key="reward", inner_done_key="inner_done",
                 prefix: str = "prev_"):
        super().__init__(in_keys=[], out_keys=[prefix + "action", prefix + "reward", prefix + "inner_done"])
        self.action_key, self.reward_key, self.inner_done_key = action_key, reward_key, inner_done_key
        self.prev_action_key, self.prev_reward_key, self.prev_done_key = self.out_keys
        self._size = None

    def _sizes(self):
        if self._size is None:
            parent = self.parent
            if parent is None:
                raise RuntimeError("RL2Inputs must be attached to an env")
            spec = parent.full_action_spec.get(self.action_key, None)
            if spec is None:
                raise ValueError(f"RL2Inputs: the env has no {self.action_key!r} action")
            self._size = action_size(spec)
            self._one_hot_in = isinstance(spec, Categorical) and not isinstance(spec, OneHot)
            self._has_inner = self.inner_done_key in parent.full_observation_spec.keys()
        return self._size

    def _new_specs(self, batch, device) -> Composite:
        n, _ = self._sizes()
        return Composite(
            {
                self.prev_action_key: Unbounded((*batch, n), device=device),
                self.prev_reward_key: Unbounded((*batch, 1), device=device),
                self.prev_done_key: Unbounded((*batch, 1), device=device),
            },
            shape=batch,
            device=device,
        )

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec.update(self._new_specs(observation_spec.shape, observation_spec.device))
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        return add_state_specs(input_spec, self._new_specs(input_spec.shape, input_spec.device))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch, dev = tensordict_reset.batch_size, tensordict_reset.device
        n, _ = self._sizes()
        reset = _get_reset("_reset", tensordict) if tensordict is not None else None
        for key, d in ((self.prev_action_key, n), (self.prev_reward_key, 1), (self.prev_done_key, 1)):
            new = torch.zeros(*batch, d, device=dev)
            old = tensordict.get(key, None) if tensordict is not None else None
            if old is not None and reset is not None:
                new = reset_where(reset.reshape(batch), old, new)
            tensordict_reset.set(key, new)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        n, _ = self._sizes()
        action = tensordict.get(self.action_key)
        if self._one_hot_in:  # index actions (read from the spec: a batch of n envs looks like one-hot)
            action = torch.nn.functional.one_hot(action.long(), n)
        next_tensordict.set(self.prev_action_key, action.float())
        next_tensordict.set(self.prev_reward_key, next_tensordict.get(self.reward_key).float())
        if self._has_inner:
            flag = next_tensordict.get(self.inner_done_key).float()
        else:
            flag = next_tensordict.get("done").float()
        next_tensordict.set(self.prev_done_key, flag)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError("RL2Inputs is an env transform")
