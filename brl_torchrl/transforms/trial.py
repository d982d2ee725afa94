"""Trial semantics for any TorchRL env: ``k`` episodes of the wrapped env make one trial, so belief
transforms keep their posterior across the env's own episode ends."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Unbounded
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.envs.batched_envs import BatchedEnvBase

from .utils import partial_step_mask

__all__ = ["TrialEnv", "honours_partial_steps"]


def _final_key(key: str) -> str:
    return "final_" + key


def honours_partial_steps(env: EnvBase) -> bool:
    """Whether ``env._step`` follows TorchRL's partial-step mask (``"_step"``: the sub-envs to step), leaving the
    others where they are: TorchRL's ``SerialEnv`` / ``ParallelEnv``, an env whose class says so with
    ``honours_partial_steps = True`` (the ``brl_envs`` envs, :class:`TrialEnv`), and a ``TransformedEnv`` of
    one of these. TorchRL passes the mask to a batch-locked env's ``_step`` and trusts it to honour it; an env
    that does not (a ``GymEnv`` of a gymnasium vector env, for instance) steps every sub-env."""
    if isinstance(env, TransformedEnv):
        return honours_partial_steps(env.base_env)
    return isinstance(env, BatchedEnvBase) or getattr(env, "honours_partial_steps", False) is True


class TrialEnv(EnvBase):
    """Wraps a TorchRL env (``GymEnv``, ``SerialEnv``, ``ParallelEnv``, ...) so that ``k`` of its
    episodes make one trial, with the trial semantics of :class:`~brl_envs.TabularBAMDPEnv`.

    When the wrapped env's episode ends (its ``done``) in a sub-env and fewer than ``k`` episodes of
    the trial are complete, the wrapped sub-env is reset *inside the same step* (a partial reset
    through the ``_reset`` mask), ``observation`` is the state after that reset,
    ``final_observation`` the state reached before it (likewise ``final_<key>`` for every top-level
    observation key of the wrapped env; an env that writes ``final_<key>`` itself, such as the ``brl_envs``
    envs, keeps its own, and its ``inner_done`` / ``episode`` are replaced by the trial's), ``inner_done`` is
    ``True``, the ``episode`` counter is
    incremented and ``done``/``terminated``/``truncated`` are ``False``. At the end of the ``k``-th
    episode the done flags are the wrapped env's (and ``inner_done`` is ``True`` as well), so
    collectors and ``rollout`` reset the sub-env there: the trial start, where belief transforms
    (:class:`~brl_torchrl.beliefs.DirichletBelief`, ...) reset their statistics.

    ``episodes_per_trial=None`` gives a trial that never ends by episode count: a posterior that
    persists for the whole run (the env's episodes are still reset in-step; ``done`` stays False).

    TorchRL's partial steps (the ``"_step"`` mask of ``ConditionalSkip`` and of a rollout going on past some
    sub-envs' ends) are honoured when the wrapped env honours them (:func:`honours_partial_steps`): a skipped
    sub-env's ``next`` entries, ``final_*``, ``inner_done`` and ``episode`` included, are copies of its current
    ones and its trial does not move. A partial step that the wrapped env would not honour raises
    ``RuntimeError`` before anything steps.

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

    #: TorchRL's partial steps (``"_step"``) are honoured when the wrapped env honours them
    honours_partial_steps = True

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
        top = [key for key in obs.keys() if isinstance(key, str) and key not in ("inner_done", "episode")]
        # replaced by the reset state at a restart: every top-level observation but the wrapped env's own
        # final_<key> twins (an env with trial semantics of its own writes the state reached there)
        self.restart_keys = [key for key in top if not (key.startswith("final_") and key[6:] in top)]
        # copied to final_<key> before a restart: those the wrapped env has no final_<key> of its own for
        self.observation_keys_final = [key for key in self.restart_keys if _final_key(key) not in top]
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

    def _active(self, tensordict: TensorDictBase) -> torch.Tensor | None:
        """The partial-step mask ``[*B]`` (the sub-envs that step), or ``None`` when every sub-env steps; a
        mask that the wrapped env would not honour is refused before anything steps."""
        mask = partial_step_mask(tensordict, self.batch_size, self.device)
        if mask is None or bool(mask.all()):
            return None
        if not honours_partial_steps(self.base_env):
            raise RuntimeError(
                f"TrialEnv: a partial step (TorchRL's '_step' mask, written by ConditionalSkip or by a rollout "
                f"that goes on past some sub-envs' ends) reached the wrapped {type(self.base_env).__name__}, "
                f"which does not honour TorchRL's partial-step mask: it would step the sub-envs meant to be "
                f"skipped. Wrap an env that honours it (SerialEnv / ParallelEnv, the brl_envs envs, or an env "
                f"class with honours_partial_steps = True whose _step follows the mask), or avoid partial steps "
                f"(rollout(..., break_when_any_done=True), no ConditionalSkip).")
        return mask

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        active = self._active(tensordict)
        out = self.base_env._step(tensordict)
        batch = self.batch_size
        done = out.get("done").reshape(*batch, -1).any(-1)
        # a skipped sub-env's done is a copy of its current one: it neither restarts nor ends its trial here
        if active is not None:
            active = active.to(done.device)
        step_done = done if active is None else done & active
        if self.episodes_per_trial is None:
            restart, trial_end = step_done, torch.zeros_like(done)
        else:
            last = (self._episode == self.episodes_per_trial - 1).to(done.device)
            restart, trial_end = step_done & ~last, step_done & last
        for key in self.observation_keys_final:
            if key in out.keys():
                out.set(_final_key(key), out.get(key).clone())
        if bool(restart.any()):
            reset_td = TensorDict({"_reset": restart.reshape(*batch, 1)}, batch_size=batch,
                                  device=self.device)
            fresh = self.base_env._reset(reset_td)
            for key in self.restart_keys:
                if key in out.keys() and key in fresh.keys():
                    value = out.get(key)
                    out.set(key, torch.where(self._mask(restart, value), fresh.get(key).to(value.device),
                                             value))
        keep = trial_end if active is None else trial_end | ~active
        for key in self.base_env.done_keys:
            value = out.get(key)
            out.set(key, value & self._mask(keep, value))
        self._episode = self._episode + restart.long().to(self._episode.device)
        out.set("inner_done", step_done.reshape(*batch, 1).to(torch.bool))
        out.set("episode", self._episode.clone())
        if active is not None:  # a skipped sub-env's own keys are copies of its current ones, as EnvBase writes
            for key in ["inner_done", "episode", *(_final_key(k) for k in self.observation_keys_final)]:
                value, current = out.get(key, None), tensordict.get(key, None)
                if value is not None and current is not None:
                    current = current.to(value.device, value.dtype).reshape(value.shape)
                    out.set(key, torch.where(self._mask(active, value), value, current))
        return out

    def close(self, *, raise_if_closed: bool = True):
        self.base_env.close(raise_if_closed=raise_if_closed)
        self.is_closed = True

    def __repr__(self) -> str:
        return f"TrialEnv(env={self.base_env}, episodes_per_trial={self.episodes_per_trial})"
