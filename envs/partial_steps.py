"""TorchRL's partial steps on the batched envs: the ``"_step"`` mask (the sub-envs to step, which
``ConditionalSkip`` and a rollout going on past some sub-envs' ends write) and what a skipped sub-env's
``next`` entries are."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from brl_torchrl.transforms.utils import partial_step_mask

__all__ = ["partial_step_mask", "skip_rows"]


def skip_rows(out: dict, tensordict: TensorDictBase, active: torch.Tensor) -> dict:
    """``out`` with the sub-envs outside ``active`` given what ``EnvBase`` writes for a skipped step: copies of
    the tensordict's current entries where it has them, zeros (the reward) where it does not."""
    for key, val in out.items():
        current = tensordict.get(key, None)
        fill = torch.zeros_like(val) if current is None else current.to(val.device, val.dtype).reshape(val.shape)
        out[key] = torch.where(active.reshape(-1, *(1,) * (val.ndim - 1)), val, fill)
    return out
