"""PEARL's loss (Rakelly et al., ICML 2019): soft actor-critic on ``(s, z)`` with ``z`` from the context
encoder's posterior, the encoder trained by the critic's loss and an information bottleneck."""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import DiscreteSACLoss, LossModule, SACLoss

from brl_torchrl.modules.pearl import ContextEncoder, prior_kl, sample_latent

__all__ = ["PEARLLoss"]


class PEARLLoss(LossModule):
    """PEARL: ``z ~ q(z | c_T)`` per task from its context, then TorchRL's SAC (continuous, or discrete)
    on each task's RL batch with ``z`` appended to the state.

    ``L = L_Q(s, a, z) + β Σ_T KL(q(z | c_T) ‖ N(0, I)) + L_π(s, sg(z)) + L_α``: the critic's loss and the KL
    reach the encoder (through the reparameterised sample ``z``), the actor and the temperature see
    ``z`` detached (the reference's choice), and the Q-target is computed without gradient. Rewards are
    multiplied by ``reward_scale`` before the Bellman backup (the reference's knob for the entropy's
    weight). The KL is summed over the latent dims and the meta-batch's tasks, as in the reference.

    Input: a tensordict of batch ``[T]`` (``T`` tasks) with ``transitions`` ``[T, B]`` (the RL batch: the
    keys the SAC loss reads, ``("next", rl_reward_key)``, without the latent) and ``context`` ``[T, C]``:
    the encoder's transition vectors (a tensor ``[T, C, in_dim]``, see
    :meth:`~brl_torchrl.modules.ContextEncoder.features`) or a tensordict of transitions
    (``observation``, ``action``, ``("next", context_reward_key)``, and ``s′`` when the encoder reads it).

    Args:
        encoder: the :class:`~brl_torchrl.modules.ContextEncoder`.
        sac_loss: a ``SACLoss`` without value network (v2) or a ``DiscreteSACLoss``, whose actor and
            Q-networks read ``latent_key`` beside the state.
        kl_weight: ``β`` (PEARL: 0.1; 1 for the sparse point robot and ant-goal).
        reward_scale: PEARL: 5 (MuJoCo), 100 (the point robots).
        latent_key: where ``z`` is written for the networks.
        rl_reward_key: the reward the critic learns from (e.g. ``"dense_reward"``; PEARL's sparse point
            robot trains its critic on the dense reward), ``context_reward_key``: the context's. The
            scaled ``rl_reward_key`` is written where ``sac_loss`` reads its reward (its
            ``tensor_keys.reward``, so a SAC loss with changed keys learns from it too).

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from tensordict.nn.distributions import NormalParamExtractor
        >>> from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
        >>> from torchrl.objectives import SACLoss
        >>> from brl_torchrl.modules import ContextEncoder
        >>> net = torch.nn.Sequential(MLP(in_features=2 + 5, out_features=4, num_cells=[16]),
        ...                           NormalParamExtractor())
        >>> actor = ProbabilisticActor(TensorDictModule(lambda s, z: net(torch.cat([s, z], -1)),
        ...                            ["observation", "latent"], ["loc", "scale"]),
        ...                            in_keys=["loc", "scale"], distribution_class=TanhNormal)
        >>> q = ValueOperator(MLP(in_features=2 + 2 + 5, out_features=1, num_cells=[16]),
        ...                   in_keys=["observation", "action", "latent"])
        >>> loss = PEARLLoss(ContextEncoder(2, 2, layers=[16]), SACLoss(actor, q, fixed_alpha=True))
        >>> T, B, C = 3, 8, 4
        >>> batch = TensorDict({
        ...     "transitions": TensorDict({"observation": torch.randn(T, B, 2), "action": torch.rand(T, B, 2),
        ...         "next": {"observation": torch.randn(T, B, 2), "reward": torch.randn(T, B, 1),
        ...                  "done": torch.zeros(T, B, 1, dtype=torch.bool),
        ...                  "terminated": torch.zeros(T, B, 1, dtype=torch.bool)}}, [T, B]),
        ...     "context": torch.randn(T, C, 2 + 2 + 1)}, [T])
        >>> out = loss(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss_actor', 'loss_alpha', 'loss_kl', 'loss_qvalue']
    """

    @dataclass
    class _AcceptedKeys:
        """The keys the loss reads (``set_keys`` changes them)."""

        transitions: NestedKey = "transitions"
        context: NestedKey = "context"
        latent: NestedKey = "latent"
        rl_reward: NestedKey = "reward"
        context_reward: NestedKey = "reward"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, encoder: ContextEncoder, sac_loss: SACLoss | DiscreteSACLoss, *, kl_weight: float = 0.1,
                 reward_scale: float = 1.0, latent_key: NestedKey = "latent", rl_reward_key: NestedKey = "reward",
                 context_reward_key: NestedKey = "reward"):
        super().__init__()
        if not isinstance(encoder, ContextEncoder):
            raise TypeError(f"PEARLLoss: encoder must be a ContextEncoder, got {type(encoder).__name__}")
        if isinstance(sac_loss, SACLoss):
            if sac_loss._version != 2:
                raise ValueError("PEARLLoss: give a SACLoss without value network (SAC v2: twin Q with target "
                                 "Q-networks)")
            self._q_loss = sac_loss.qvalue_v2_loss
        elif isinstance(sac_loss, DiscreteSACLoss):
            self._q_loss = sac_loss.qvalue_loss
        else:
            raise TypeError(f"PEARLLoss: sac_loss must be a torchrl SACLoss or DiscreteSACLoss, got "
                            f"{type(sac_loss).__name__}")
        for name, value in (("kl_weight", kl_weight), ("reward_scale", reward_scale)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < math.inf:
                raise ValueError(f"PEARLLoss: {name} must be a finite number >= 0, got {value!r}")
        self.encoder, self.sac = encoder, sac_loss
        self.kl_weight, self.reward_scale = float(kl_weight), float(reward_scale)
        self.set_keys(latent=latent_key, rl_reward=rl_reward_key, context_reward=context_reward_key)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def context_features(self, context) -> torch.Tensor:
        if isinstance(context, TensorDictBase):
            return self.encoder.features_of(context, reward_key=self.tensor_keys.context_reward)
        return context

    def posterior(self, context) -> tuple[torch.Tensor, torch.Tensor]:
        """``q(z | c)`` per task: ``(mean, var)`` ``[T, D]``."""
        return self.encoder(self.context_features(context))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        batch = tensordict.get(keys.transitions)
        if batch.batch_dims != 2:
            raise ValueError(f"PEARLLoss: {keys.transitions!r} must be [tasks, transitions], got batch size "
                             f"{tuple(batch.batch_size)}")
        T, B = batch.batch_size
        mean, var = self.posterior(tensordict.get(keys.context))
        if mean.shape[:-1] != (T,):
            raise ValueError(f"PEARLLoss: the context gives {tuple(mean.shape[:-1])} posteriors for {T} tasks")
        z = sample_latent(mean, var)
        kl = prior_kl(mean, var).sum()
        z_rl = z.unsqueeze(1).expand(T, B, z.shape[-1])
        td = batch.clone(False)
        # the scaled reward goes to the key the SAC loss reads (its own set_keys), whatever the batch holds there
        td.set(("next", self.sac.tensor_keys.reward), self.reward_scale * batch.get(("next", keys.rl_reward)))
        td.set(keys.latent, z_rl)
        td.set(("next", keys.latent), z_rl.detach())
        td = td.reshape(T * B)
        loss_q, _ = self._q_loss(td)
        td_pi = td.clone(False)
        td_pi.set(keys.latent, td.get(keys.latent).detach())
        loss_actor, meta = self.sac.actor_loss(td_pi)
        loss_alpha = (torch.zeros((), device=loss_actor.device) if self.sac.fixed_alpha
                      else self.sac.alpha_loss(meta["log_prob"]).mean())
        return TensorDict({"loss_qvalue": loss_q, "loss_kl": self.kl_weight * kl, "loss_actor": loss_actor,
                           "loss_alpha": loss_alpha, "kl": kl.detach(), "alpha": self.sac._alpha,
                           "entropy": -meta["log_prob"].mean(), "z_var": var.detach().mean()}, [])
