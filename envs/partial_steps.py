"""TorchRL's partial steps on the batched envs: the ``"_step"`` mask (the sub-envs to step, which
``ConditionalSkip`` and a rollout going on past some sub-envs' ends write) and what a skipped sub-env's
``next`` entries are."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase


def partial_step_mask(tensordict: TensorDictBase, n: int, device) -> torch.Tensor | None:
    """TorchRL's partial-step mask (``"_step"``: the sub-envs to step; ``ConditionalSkip`` and rollouts going on
    past some sub-envs' ends write it) as a bool ``[n]`` tensor, or ``None`` when every sub-env steps."""
    mask = tensordict.get("_step", None)
    return None if mask is None else mask.reshape(n).to(device=device, dtype=torch.bool)


def skip_rows(out: dict, tensordict: TensorDictBase, active: torch.Tensor) -> dict:
    """``out`` with the sub-envs outside ``active`` given what ``EnvBase`` writes for a skipped step: copies of
    the tensordict's current entries where it has them, zeros (the reward) where it does not."""
    for key, val in out.items():
        current = tensordict.get(key, None)
        fill = torch.zeros_like(val) if current is None else current.to(val.device, val.dtype).reshape(val.shape)
        out[key] = torch.where(active.reshape(-1, *(1,) * (val.ndim - 1)), val, fill)
    return out
