"""Clipped PPO whose entropy bonus has one coefficient per inner episode of a meta-RL trial."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss


class EpisodeEntropyPPOLoss(ClipPPOLoss):
    """TorchRL's :class:`~torchrl.objectives.ClipPPOLoss` with an entropy coefficient per inner episode:

        loss_entropy = − mean_i c[e_i] · H(π(· | s_i)),

    ``e_i`` the inner-episode index of sample ``i`` (``episode_key``, 0 for a trial's first episode) and
    ``c = entropy_coeffs``; episodes past the list take its last value. A larger first coefficient keeps
    the exploring first episode stochastic while the later episodes settle: in a Bayes-adaptive trial the
    later episodes only learn to exploit after the first episodes they are trained on, so a first episode
    that settles early fixes what they can learn. With one coefficient this is ``ClipPPOLoss`` with
    ``entropy_coeff`` that value.

    Args:
        actor_network, critic_network: as for ``ClipPPOLoss``.
        entropy_coeffs: the coefficients of episodes 0, 1, …, each ≥ 0 (at least one).
        episode_key: where the samples hold their inner-episode index (an integer per sample, the batch's
            shape).
        **kwargs: ``ClipPPOLoss``'s other options (not ``entropy_coeff``).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor, ValueOperator
        >>> net = TensorDictModule(torch.nn.Linear(3, 4), in_keys=["observation"], out_keys=["logits"])
        >>> actor = ProbabilisticActor(net, in_keys=["logits"], distribution_class=torch.distributions.Categorical,
        ...                            return_log_prob=True)
        >>> critic = ValueOperator(torch.nn.Linear(3, 1), in_keys=["observation"])
        >>> loss = EpisodeEntropyPPOLoss(actor, critic, entropy_coeffs=[0.05, 0.01])
        >>> td = TensorDict({"observation": torch.randn(6, 3), "action": torch.randint(4, (6,)),
        ...                  "action_log_prob": torch.zeros(6), "advantage": torch.randn(6, 1),
        ...                  "value_target": torch.randn(6, 1), "episode": torch.tensor([0, 0, 1, 1, 2, 3])}, [6])
        >>> sorted(k for k in loss(td).keys() if k.startswith("loss_"))
        ['loss_critic', 'loss_entropy', 'loss_objective']
    """

    def __init__(self, actor_network, critic_network=None, *, entropy_coeffs: Sequence[float],
                 episode_key: NestedKey = "episode", **kwargs):
        coeffs = [float(c) for c in entropy_coeffs]
        if not coeffs or any(not c >= 0 for c in coeffs):
            raise ValueError(f"entropy_coeffs={list(entropy_coeffs)!r}: one or more coefficients, each >= 0")
        if "entropy_coeff" in kwargs:
            raise TypeError("EpisodeEntropyPPOLoss takes entropy_coeffs (one per inner episode), "
                            "not entropy_coeff")
        super().__init__(actor_network, critic_network, entropy_coeff=coeffs[0], **kwargs)
        self.register_buffer("episode_entropy_coeffs", torch.tensor(coeffs))
        self.episode_key = episode_key
        self._episode: torch.Tensor | None = None

    def set_entropy_coeffs(self, entropy_coeffs: Sequence[float]) -> None:
        """Replace the per-episode coefficients in place (a schedule), as many as at construction, each ≥ 0."""
        coeffs = [float(c) for c in entropy_coeffs]
        n = self.episode_entropy_coeffs.numel()
        if len(coeffs) != n or any(not c >= 0 for c in coeffs):
            raise ValueError(f"entropy_coeffs={list(entropy_coeffs)!r}: {n} coefficients, each >= 0")
        self.episode_entropy_coeffs.copy_(torch.tensor(coeffs))
        self.entropy_coeff.fill_(coeffs[0])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        episode = tensordict.get(self.episode_key, None)
        if episode is None:
            raise KeyError(f"EpisodeEntropyPPOLoss: the samples have no {self.episode_key!r} entry (the inner "
                           f"episode of each sample), which the per-episode entropy coefficients need")
        self._episode = episode
        try:
            return super().forward(tensordict)
        finally:
            self._episode = None

    def _weighted_loss_entropy(self, entropy):
        if self._episode is None or not isinstance(entropy, torch.Tensor):
            return super()._weighted_loss_entropy(entropy)
        coeffs = self.episode_entropy_coeffs
        index = self._episode.to(coeffs.device).long().clamp(0, coeffs.numel() - 1)
        if index.dim() > entropy.dim() and index.shape[-1] == 1:  # an index stored as [*B, 1]
            index = index.squeeze(-1)
        weight = coeffs[index]
        while weight.dim() < entropy.dim():
            weight = weight.unsqueeze(-1)
        return -weight.to(entropy.dtype) * entropy
