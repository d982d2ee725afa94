"""PEARL's posterior over the task latent as an env transform (Rakelly et al., ICML 2019)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms.utils import _get_reset

from brl_torchrl.encoding import check_encoder_specs, default_next_observation_key
from brl_torchrl.modules.pearl import ContextEncoder, sample_latent
from brl_torchrl.transforms.utils import CarriedStateTransform, MainProcessOnly, reset_where, stepped_rows_only

__all__ = ["PEARLPosterior"]


class PEARLPosterior(MainProcessOnly, CarriedStateTransform):
    """Posterior sampling of PEARL's task latent ``z`` along a trial, for the policy ``π(a | s, z)``.

    The transform carries the posterior's sufficient statistics ``Σ_n 1/σ²_n`` and ``Σ_n μ_n/σ²_n`` of
    the trial's transitions so far (each transition's factor comes from the
    :class:`~brl_torchrl.modules.ContextEncoder`, so ``q(z | c)`` is their product with the prior, see
    :func:`~brl_torchrl.modules.product_of_gaussians`), updated at every step, and the sample ``z`` the
    policy reads. ``z`` is held fixed during an inner episode and drawn anew when one starts: from the prior
    ``N(0, I)`` for the first ``prior_episodes`` inner episodes of a trial, then ``z ~ q(z | c)`` of the
    context gathered so far in the trial (prior episodes included). ``prior_episodes=1`` is posterior
    sampling per episode (the per-episode protocol of variBAD's comparisons); PEARL's own evaluation plays
    its first two (MuJoCo) or five (sparse point robot) trajectories with prior samples. With
    ``sample=False`` the means are used instead of samples (``z = 0`` in the prior episodes). The
    statistics restart only at a trial's start (a sub-env reset), never at an inner episode end. The
    encoder module is the one the :class:`~brl_torchrl.losses.PEARLLoss` trains (its outputs here carry
    no gradient); keep the transform on the outer env in the main process (it refuses to run in a TorchRL
    worker process, whose copy of the encoder the trainer's updates would never reach).

    Args:
        encoder: the :class:`~brl_torchrl.modules.ContextEncoder` (its sizes are checked against the env).
        prior_episodes: inner episodes played with samples of the prior before posterior sampling starts
            (``≥ 1``).
        sample: draw ``z`` (PEARL) or take the posterior mean.
        observation_key, action_key: env keys; ``reward_key`` is the reward the context holds (e.g.
            the sparse one when the critic learns from a dense one); ``next_observation_key`` (used by an
            encoder with ``next_observation=True``) defaults to ``"final_observation"`` when present.
        inner_done_key: the env's inner-episode-end flag (``None`` or absent: one episode per trial).
        latent_key, precision_key, weighted_mean_key, episodes_key: keys written (``episodes_key``: the
            number of inner episodes ended in the trial).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from brl_envs import PointRobotEnv
        >>> from brl_torchrl.modules import ContextEncoder
        >>> enc = ContextEncoder(obs_dim=2, action_dim=2, layers=[32])
        >>> env = TransformedEnv(PointRobotEnv(num_envs=3, variant="pearl", seed=0), PEARLPosterior(enc))
        >>> td = env.rollout(40)           # 2 episodes of 20 steps: z is redrawn once, at step 20
        >>> z = td["latent"]
        >>> bool((z[:, 0] == z[:, 19]).all()), bool((z[:, 19] != z[:, 20]).all())
        (True, True)
    """

    _stale_output = "latent z"

    def __init__(self, encoder: ContextEncoder, *, prior_episodes: int = 1, sample: bool = True,
                 observation_key="observation", next_observation_key=None, action_key="action",
                 reward_key="reward", inner_done_key="inner_done", latent_key="latent",
                 precision_key="pearl_precision", weighted_mean_key="pearl_weighted_mean",
                 episodes_key="pearl_episodes"):
        if not isinstance(encoder, ContextEncoder):
            raise TypeError(f"PEARLPosterior: encoder must be a ContextEncoder, got {type(encoder).__name__}")
        if isinstance(prior_episodes, bool) or not isinstance(prior_episodes, int) or prior_episodes < 1:
            raise ValueError(f"PEARLPosterior: prior_episodes must be an integer >= 1, got {prior_episodes!r}")
        super().__init__(in_keys=[], out_keys=[latent_key, precision_key, weighted_mean_key, episodes_key])
        self.encoder, self.prior_episodes, self.sample = encoder, prior_episodes, bool(sample)
        self.observation_key, self.action_key, self.reward_key = observation_key, action_key, reward_key
        self._next_obs_key_arg = next_observation_key
        self.next_observation_key = next_observation_key or observation_key
        self.inner_done_key = inner_done_key
        self.latent_key, self.precision_key = latent_key, precision_key
        self.weighted_mean_key, self.episodes_key = weighted_mean_key, episodes_key
        self._checked = False

    # ------------------------------------------------------------------ specs
    def _check_env(self, parent) -> None:
        self._check_process()
        obs_specs = parent.full_observation_spec
        check_encoder_specs(parent, self.encoder, what="PEARLPosterior", size_key=self.observation_key,
                            action_key=self.action_key, reward_key=self.reward_key, reward_from_observations=True)
        self.next_observation_key = (self._next_obs_key_arg
                                     or default_next_observation_key(parent, self.observation_key))
        if self.inner_done_key is not None and self.inner_done_key not in obs_specs.keys():
            self.inner_done_key = None  # a plain env: one episode per trial
        self._checked = True

    def _new_specs(self, batch, device) -> Composite:
        D = self.encoder.latent_dim
        return Composite({self.latent_key: Unbounded((*batch, D), device=device),
                          self.precision_key: Unbounded((*batch, D), device=device),
                          self.weighted_mean_key: Unbounded((*batch, D), device=device),
                          self.episodes_key: Unbounded((*batch,), dtype=torch.long, device=device)},
                         shape=batch, device=device)

    # ------------------------------------------------------------------ hooks
    def _draw(self, mean: torch.Tensor, var: torch.Tensor) -> torch.Tensor:
        return sample_latent(mean, var) if self.sample else mean

    @torch.no_grad()
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._check_process()
        batch, dev = tensordict_reset.batch_size, tensordict_reset.device
        D = self.encoder.latent_dim
        zeros = torch.zeros(*batch, D, device=dev)
        fresh = {self.precision_key: zeros, self.weighted_mean_key: zeros.clone(),
                 self.episodes_key: torch.zeros(batch, dtype=torch.long, device=dev),
                 self.latent_key: self._draw(zeros, torch.ones_like(zeros))}
        reset = _get_reset("_reset", tensordict) if tensordict is not None else None
        for key, value in fresh.items():
            old = tensordict.get(key, None) if tensordict is not None else None
            if old is not None and reset is not None:
                value = reset_where(reset.reshape(batch), old, value)
            tensordict_reset.set(key, value)
        return tensordict_reset

    @stepped_rows_only
    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        enc = self.encoder
        reward = next_tensordict.get(self.reward_key)
        s2 = next_tensordict.get(self.next_observation_key) if enc.next_observation else None
        x = enc.features(tensordict.get(self.observation_key), tensordict.get(self.action_key), reward, s2)
        d_precision, d_weighted = enc.statistics(x)
        precision = tensordict.get(self.precision_key) + d_precision
        weighted = tensordict.get(self.weighted_mean_key) + d_weighted
        episodes = tensordict.get(self.episodes_key)
        z = tensordict.get(self.latent_key)
        if self.inner_done_key is not None:
            ended = next_tensordict.get(self.inner_done_key).reshape(episodes.shape)
            episodes = episodes + ended.long()
            mean, var = enc.posterior(precision, weighted)
            posterior = (episodes >= self.prior_episodes).unsqueeze(-1)
            mean = torch.where(posterior, mean, torch.zeros_like(mean))
            var = torch.where(posterior, var, torch.ones_like(var))
            z = torch.where(ended.unsqueeze(-1), self._draw(mean, var), z)
        next_tensordict.set(self.precision_key, precision)
        next_tensordict.set(self.weighted_mean_key, weighted)
        next_tensordict.set(self.episodes_key, episodes)
        next_tensordict.set(self.latent_key, z)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "PEARLPosterior runs on an env (it samples z along a trial); for stored transitions compute the "
            "posterior with ContextEncoder(...)(context) and sample z yourself")
