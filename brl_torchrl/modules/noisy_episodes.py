"""ε-random actions in the first inner episodes of some trials, masked out of the policy loss."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey


class NoisyFirstEpisodes(TensorDictModuleBase):
    """Behaviour noise in the first inner episodes of a share of the sub-envs, for meta-RL collection.

    For sub-env ``i < round(fraction · B)`` of a batch of ``B`` and inner episode ``e < episodes``, each
    step's action is replaced, with probability ``epsilon``, by a uniform draw from ``action_spec``;
    ``mask_key`` is False on every step of those episodes and True elsewhere:

        a_t ← u_t ~ U(A) w.p. ε  if i < ⌊fB⌉ and e_t < n,      mask_t = ¬(i < ⌊fB⌉ and e_t < n).

    Placed after the policy in a collector (``TensorDictSequential(actor, noise)``). A policy loss that
    keeps only the masked-in samples leaves out the noisy episodes, whose returns follow actions the policy
    did not choose; the later episodes of the same trials stay on-policy, each action drawn from
    ``π(· | history)``, but after first episodes that the policy itself would rarely produce. In a
    Bayes-adaptive trial the later episodes otherwise only learn to search what the policy's own first
    episodes leave, so a better first episode loses return until they relearn (a co-adapted local
    optimum); this noise trains them on other first episodes too.

    Args:
        action_spec: the action spec of one sub-env (unbatched); its ``rand(shape)`` gives the random actions.
        fraction: the share of each batch's sub-envs (its first ``round(fraction · B)`` rows) whose first
            episodes are noisy, in [0, 1].
        epsilon: the probability of a random action at each step of a noisy episode, in [0, 1].
        episodes: how many first inner episodes of a trial are noisy (≥ 1).
        action_key, episode_key: the action the policy wrote and the inner-episode index of each step (0 for
            a trial's first episode), of the batch's shape.
        mask_key: where the mask is written (True: an on-policy sample for the policy loss).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Categorical
        >>> noise = NoisyFirstEpisodes(Categorical(5), fraction=0.5, epsilon=1.0)
        >>> td = TensorDict({"action": torch.zeros(4, dtype=torch.long),
        ...                  "episode": torch.tensor([0, 0, 0, 1])}, [4])
        >>> noise(td)["policy_sample"].tolist()
        [False, False, True, True]
    """

    def __init__(self, action_spec, *, fraction: float, epsilon: float, episodes: int = 1,
                 action_key: NestedKey = "action", episode_key: NestedKey = "episode",
                 mask_key: NestedKey = "policy_sample"):
        super().__init__()
        for name, value in (("fraction", fraction), ("epsilon", epsilon)):
            if not 0.0 <= float(value) <= 1.0:
                raise ValueError(f"NoisyFirstEpisodes: {name}={value!r} must lie in [0, 1]")
        if int(episodes) != episodes or episodes < 1:
            raise ValueError(f"NoisyFirstEpisodes: episodes={episodes!r} must be an integer >= 1")
        self.action_spec = action_spec
        self.fraction, self.epsilon, self.episodes = float(fraction), float(epsilon), int(episodes)
        self.action_key, self.episode_key, self.mask_key = action_key, episode_key, mask_key
        self.in_keys = [action_key, episode_key]
        self.out_keys = [action_key, mask_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims != 1:
            raise ValueError(f"NoisyFirstEpisodes acts on a batch of sub-envs [B]; got batch size "
                             f"{tuple(tensordict.batch_size)}")
        action = tensordict.get(self.action_key)
        episode = tensordict.get(self.episode_key).reshape(tensordict.batch_size)
        n = tensordict.batch_size[0]
        rows = torch.arange(n, device=episode.device) < round(self.fraction * n)
        noisy = rows & (episode < self.episodes)
        draw = torch.rand(n, device=episode.device) < self.epsilon
        replace = (noisy & draw).reshape(n, *([1] * (action.dim() - 1)))
        random = self.action_spec.rand(torch.Size([n])).to(device=action.device, dtype=action.dtype)
        tensordict.set(self.action_key, torch.where(replace, random, action))
        tensordict.set(self.mask_key, ~noisy)
        return tensordict
