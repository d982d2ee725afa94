"""Trial semantics for any TorchRL env: ``k`` episodes of the wrapped env make one trial, so belief
transforms keep their posterior across the env's own episode ends."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Unbounded
from torchrl.envs import EnvBase

__all__ = ["TrialEnv"]


def _final_key(key: str) -> str:
    return "final_" + key


class TrialEnv(EnvBase):
    """Wraps a TorchRL env (``GymEnv``, ``SerialEnv``, ``ParallelEnv``, ...) so that ``k`` of its
    episodes make one trial, with the trial semantics of :class:`~brl_envs.TabularBAMDPEnv`.

    When the wrapped env's episode ends (its ``done``) in a sub-env and fewer than ``k`` episodes of
    the trial are complete, the wrapped sub-env is reset *inside the same step* (a partial reset
    through the ``_reset`` mask), ``observation`` is the state after that reset,
    ``final_observation`` the state reached before it (likewise ``final_<key>`` for every top-level
    observation key of the wrapped env), ``inner_done`` is ``True``, the ``episode`` counter is
    incremented and ``done``/``terminated``/``truncated`` are ``False``. At the end of the ``k``-th
    episode the done flags are the wrapped env's (and ``inner_done`` is ``True`` as well), so
    collectors and ``rollout`` reset the sub-env there: the trial start, where belief transforms
    (:class:`~brl_torchrl.beliefs.DirichletBelief`, ...) reset their statistics.

    ``episodes_per_trial=None`` gives a trial that never ends by episode count: a posterior that
    persists for the whole run (the env's episodes are still reset in-step; ``done`` stays False).

    Args:
        env: the env to wrap; its done keys must be at the root (``done``, ``terminated``,
            ``truncated``).
        episodes_per_trial: ``k`` (a positive int) or ``None``.

    Examples:
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from brl_torchrl.beliefs import DirichletBelief
        >>> env = TransformedEnv(TrialEnv(GymEnv("FrozenLake-v1"), 3), DirichletBelief())
        >>> td = env.rollout(50, break_when_any_done=False)
        >>> td["next", "episode"].max() <= 2
        tensor(True)
    """

    def __init__(self, env: EnvBase, episodes_per_trial: int | None = None):
        if not isinstance(env, EnvBase):
            raise TypeError(f"TrialEnv: env must be a TorchRL EnvBase, got {type(env).__name__}")
        k = episodes_per_trial
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k <= 0):
            raise ValueError(f"TrialEnv: episodes_per_trial must be a positive integer or None, got {k!r}")
        bad = [key for key in env.done_keys if not isinstance(key, str)]
        if bad:
            raise ValueError(f"TrialEnv: nested done keys {bad} are not supported (done, terminated and "
                             f"truncated must be at the root)")
        super().__init__(device=env.device, batch_size=env.batch_size)
        self.base_env = env
        self.episodes_per_trial = k
        self._batch_locked = env.batch_locked
        batch, dev = self.batch_size, self.device
        obs = env.full_observation_spec.clone()
        self.observation_keys_final = [key for key in obs.keys() if isinstance(key, str)
                                       and _final_key(key) not in obs.keys()]
        for key in self.observation_keys_final:
            obs[_final_key(key)] = obs[key].clone()
        obs["inner_done"] = Categorical(2, shape=(*batch, 1), dtype=torch.bool, device=dev)
        obs["episode"] = (Unbounded(shape=batch, dtype=torch.int64, device=dev) if k is None
                          else Categorical(k, shape=batch, dtype=torch.int64, device=dev))
        self.full_observation_spec = obs
        self.full_action_spec = env.full_action_spec.clone()
        self.full_state_spec = env.full_state_spec.clone()
        self.full_reward_spec = env.full_reward_spec.clone()
        self.full_done_spec = env.full_done_spec.clone()
        self._episode = torch.zeros(batch, dtype=torch.int64, device=dev)

    def _set_seed(self, seed: int | None):
        self.base_env.set_seed(seed)

    def _mask(self, flag: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """``flag [*B]`` broadcast against ``value [*B, ...]``."""
        return flag.reshape(*flag.shape, *([1] * (value.ndim - flag.ndim))).to(value.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        out = self.base_env._reset(tensordict, **kwargs)
        if reset is None:
            self._episode.zero_()
        else:
            mask = reset.reshape(*self.batch_size, -1).any(-1) if reset.ndim > len(self.batch_size) \
                else reset.reshape(self.batch_size)
            self._episode = torch.where(mask.to(self._episode.device), 0, self._episode)
        for key in self.observation_keys_final:
            if key in out.keys():
                out.set(_final_key(key), out.get(key).clone())
        out.set("inner_done", torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device))
        out.set("episode", self._episode.clone())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.base_env._step(tensordict)
        batch = self.batch_size
        done = out.get("done").reshape(*batch, -1).any(-1)
        if self.episodes_per_trial is None:
            restart, trial_end = done, torch.zeros_like(done)
        else:
            last = (self._episode == self.episodes_per_trial - 1).to(done.device)
            restart, trial_end = done & ~last, done & last
        for key in self.observation_keys_final:
            if key in out.keys():
                out.set(_final_key(key), out.get(key).clone())
        if bool(restart.any()):
            reset_td = TensorDict({"_reset": restart.reshape(*batch, 1)}, batch_size=batch,
                                  device=self.device)
            fresh = self.base_env._reset(reset_td)
            for key in self.observation_keys_final:
                if key in out.keys() and key in fresh.keys():
                    value = out.get(key)
                    out.set(key, torch.where(self._mask(restart, value), fresh.get(key).to(value.device),
                                             value))
        for key in self.base_env.done_keys:
            value = out.get(key)
            out.set(key, value & self._mask(trial_end, value))
        self._episode = self._episode + restart.long().to(self._episode.device)
        out.set("inner_done", done.reshape(*batch, 1).to(torch.bool))
        out.set("episode", self._episode.clone())
        return out

    def close(self, *, raise_if_closed: bool = True):
        self.base_env.close(raise_if_closed=raise_if_closed)
        self.is_closed = True

    def __repr__(self) -> str:
        return f"TrialEnv(env={self.base_env}, episodes_per_trial={self.episodes_per_trial})"
