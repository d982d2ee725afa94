"""RL²'s extra policy inputs (Duan et al. 2016; Wang et al. 2016): the previous action, reward and
inner-episode flag as an env transform."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite, OneHot, Unbounded
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.utils import _get_reset

from brl_torchrl.encoding import action_size

from .utils import add_state_specs, reset_where, stepped_rows_only, trial_starts

__all__ = ["RL2Inputs"]


class RL2Inputs(Transform):
    """RL²'s extra policy inputs: the previous action (one-hot for discrete actions), reward and
    inner-episode-end flag, all zero when a trial starts (kept across inner episode ends).

    On stored data (``forward``) it rebuilds the inputs of trajectories ``[*B, T]`` (time last):
    under ``"next"`` the step's action, reward and ``inner_done`` (``done`` without it), at the root
    the previous step's, zero where a trial starts (:func:`~brl_torchrl.transforms.trial_starts`).
    Without an env give ``num_actions`` for index actions.

    Examples:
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
                 prefix: str = "prev_", num_actions: int | None = None):
        super().__init__(in_keys=[], out_keys=[prefix + "action", prefix + "reward", prefix + "inner_done"])
        self.action_key, self.reward_key, self.inner_done_key = action_key, reward_key, inner_done_key
        self.prev_action_key, self.prev_reward_key, self.prev_done_key = self.out_keys
        self._size = None
        self._num_actions = num_actions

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

    @stepped_rows_only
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
        """Rebuild the inputs of stored trajectories ``[*B, T]`` (see the class docstring)."""
        td = tensordict
        start = trial_starts(td)
        action, nxt = td.get(self.action_key), td.get("next")
        if self._size is not None or self.parent is not None:
            n, _ = self._sizes()
            one_hot_in = self._one_hot_in
        else:
            one_hot_in = action.ndim == td.batch_dims
            n = self._num_actions if one_hot_in else action.shape[-1]
            if n is None:
                raise RuntimeError("RL2Inputs.forward: index actions without an env: give num_actions")
        if one_hot_in:
            action = torch.nn.functional.one_hot(action.long(), n)
        flag_key = self.inner_done_key if self.inner_done_key in nxt.keys() else "done"
        values = {self.prev_action_key: action.float(), self.prev_reward_key: nxt.get(self.reward_key).float(),
                  self.prev_done_key: nxt.get(flag_key).float()}
        tdim = td.batch_dims - 1
        for key, value in values.items():
            nxt.set(key, value)
            shifted = torch.cat([torch.zeros_like(value.narrow(tdim, 0, 1)),
                                 value.narrow(tdim, 0, value.shape[tdim] - 1)], tdim)
            td.set(key, reset_where(start, shifted, torch.zeros((), device=value.device)))
        return td
