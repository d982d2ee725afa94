"""variBAD's posterior as an env transform (Zintgraf et al., ICLR 2020)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms.utils import _get_reset

from brl_torchrl.encoding import check_encoder_specs, default_next_observation_key
from brl_torchrl.modules.varibad import TrajectoryEncoder
from brl_torchrl.transforms.utils import (CarriedStateTransform, MainProcessOnly, in_torchrl_worker, next_key,
                                          refuse_reward_rewritten_before, reset_where, stack_time,
                                          stepped_rows_only, trial_starts)

__all__ = ["VAEBelief", "in_torchrl_worker"]

class VAEBelief(MainProcessOnly, CarriedStateTransform):
    """Appends variBAD's posterior ``q(m | τ:t) = N(μ_t, diag(exp(logvar_t)))`` to the observation.

    At each step the encoder reads ``(a_t, r_{t+1}, s_{t+1})`` (``s_{t+1}`` is ``final_observation``,
    the state actually reached, when the env provides it), updates the GRU state carried in the
    tensordict under ``hidden_key`` and writes ``belief_mean`` / ``belief_logvar``. The hidden state is
    reset to ``h_0`` only when a trial starts (a reset of the sub-env), never at an inner episode end,
    and the belief after a reset is the prior ``head(h_0)``. On a plain env wrap it in
    :class:`~brl_torchrl.transforms.TrialEnv` to keep the belief across the env's episodes. The
    transform holds the very encoder module that the :class:`~brl_torchrl.losses.VariBADLoss` trains,
    so in a single-process loop updates are seen at once; its outputs carry no gradient (the belief is
    detached from the RL loss). It refuses to run in a worker process (the workers of a
    ``ParallelEnv`` or of a multi-process collector), where it would run a stale copy of the encoder:
    put it on the outer env in the main process, or use the policy-side
    :class:`~brl_torchrl.modules.VAEBeliefModule`.

    On stored data (``forward``, e.g. as a replay-buffer transform) it re-runs the encoder along
    trajectories ``[*B, T]`` (time last) from ``action``, ``("next", reward)`` and
    ``("next", final_observation | observation)``, restarting from ``h_0`` where a trial starts
    (:func:`~brl_torchrl.transforms.trial_starts`), and writes the keys at the root (before the
    step) and under ``"next"`` (after it).

    Args:
        encoder: the :class:`~brl_torchrl.modules.TrajectoryEncoder` (its input sizes are checked
            against the env's specs when the transform is attached).
        observation_key, action_key, reward_key: env keys; ``next_observation_key`` defaults to
            ``"final_observation"`` when the env has it, else ``observation_key``.
        hidden_key, mean_key, logvar_key: keys written.

    Examples:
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

    _stale_output = "belief"
    _run_instead = ", or compute the belief policy-side with brl_torchrl.modules.VAEBeliefModule"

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
        self._check_process()
        nk = self._next_obs_key_arg or default_next_observation_key(parent, self.observation_key)
        self.next_observation_key = nk
        check_encoder_specs(parent, self.encoder, what="VAEBelief", size_key=nk, action_key=self.action_key,
                            reward_key=self.reward_key)
        refuse_reward_rewritten_before("VAEBelief", parent, self.reward_key)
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

    # ------------------------------------------------------------------ hooks
    def _write(self, td: TensorDictBase, hidden: torch.Tensor) -> None:
        mean, logvar = self.encoder.posterior(hidden)
        td.set(self.hidden_key, hidden)
        td.set(self.mean_key, mean)
        td.set(self.logvar_key, logvar)

    @torch.no_grad()
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._check_process()
        batch = tensordict_reset.batch_size
        h0 = self.encoder.initial_hidden(batch, device=tensordict_reset.device)
        old = tensordict.get(self.hidden_key, None) if tensordict is not None else None
        reset = _get_reset("_reset", tensordict) if tensordict is not None else None
        if old is not None and reset is not None:
            h0 = reset_where(reset.reshape(batch), old, h0)
        self._write(tensordict_reset, h0)
        return tensordict_reset

    @stepped_rows_only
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

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Re-run the encoder over stored trajectories ``[*B, T]`` (see the class docstring)."""
        td = tensordict
        start = trial_starts(td)
        nk = self.next_observation_key if self._checked else next_key(td, self._next_obs_key_arg,
                                                                      self.observation_key)
        action, nxt = td.get(self.action_key), td.get("next")
        reward, obs2 = nxt.get(self.reward_key), nxt.get(nk)
        bd = td.batch_dims
        batch = td.batch_size
        h0 = self.encoder.initial_hidden(batch[:-1], device=reward.device)
        h, pre, post = h0, [], []
        idx = (slice(None),) * (bd - 1)
        for t in range(batch[-1]):
            h = reset_where(start[..., t], h, h0)
            pre.append(h)
            h = self.encoder.step(h, action[idx + (t,)], reward[idx + (t,)], obs2[idx + (t,)])
            post.append(h)
        for out, hs in ((td, pre), (nxt, post)):
            hidden = stack_time(hs, td)
            mean, logvar = self.encoder.posterior(hidden)
            out.set(self.hidden_key, hidden)
            out.set(self.mean_key, mean)
            out.set(self.logvar_key, logvar)
        return td
