"""What the library's stateful transforms (belief transforms, RL² inputs) do the same way: validate
the env when attached, declare the keys they carry between steps in the env's state spec (as
``StepCounter`` does), and reset them per sub-env."""
from __future__ import annotations

import functools
import sys

import torch
from torchrl.data import Composite
from torchrl.envs import TransformedEnv
from torchrl.envs.transforms import Transform

__all__ = ["EnvCheckedTransform", "MainProcessOnly", "in_torchrl_worker", "add_state_specs", "reset_where",
           "trial_starts", "segment_cumsum", "data_index", "next_key", "stack_time", "stepped_rows_only",
           "partial_step_mask", "refuse_reward_rewritten_before"]


def refuse_reward_rewritten_before(name: str, parent, reward_key) -> None:
    """Refuse a belief that models the env's ``reward_key`` when a transform before it in ``parent``'s chain
    rewrites that reward (a transform class with ``rewrites_reward = True``, such as
    :class:`~brl_torchrl.beliefs.ExplorationBonus`, which adds its bonus there and keeps the env's own under
    ``extrinsic_reward_key``): the belief would learn from the bonus-augmented reward."""
    env = parent
    while isinstance(env, TransformedEnv):
        chain = env.transform
        for t in (list(chain) if hasattr(chain, "transforms") else [chain]):
            # class and instance attributes only: a Transform's __getattr__ would ask its parent env
            if getattr(type(t), "rewrites_reward", False) and vars(t).get("reward_key") == reward_key:
                raise ValueError(
                    f"{name}: the transform before it, {type(t).__name__}, adds a bonus to the {reward_key!r} "
                    f"reward, so the belief would learn from the bonus-augmented reward instead of the env's. Put "
                    f"the belief before the {type(t).__name__} in the transform chain, or read the env's reward "
                    f"with reward_key={t.extrinsic_reward_key!r}")
        env = env.base_env


def partial_step_mask(tensordict, batch_shape, device) -> torch.Tensor | None:
    """TorchRL's partial-step mask (``"_step"``: the sub-envs to step; ``ConditionalSkip`` and rollouts going on
    past some sub-envs' ends write it) as a bool tensor of ``batch_shape`` on ``device``, or ``None`` when the
    tensordict has none. No host sync: a mask with every sub-env stepping is returned as it is."""
    mask = tensordict.get("_step", None)
    return None if mask is None else mask.reshape(batch_shape).to(device=device, dtype=torch.bool)


def stepped_rows_only(step):
    """Decorator for a stateful transform's ``_step(tensordict, next_tensordict)``: under TorchRL's partial-step
    mask (``"_step"`` in ``tensordict``: the sub-envs that step, as ``ConditionalSkip`` writes it) the transform
    runs on the stepping sub-envs only, and the others keep what the env gave them (copies of their current
    entries), the current values of the keys the transform carries, and zeros for any other key it writes:
    a skipped step changes no belief, count, bonus or RL² input. ``TransformedEnv`` itself runs every
    transform on all sub-envs of a batch-locked env, so without this a skipped sub-env's belief would be
    updated with a transition that never happened."""

    @functools.wraps(step)
    def wrapper(self, tensordict, next_tensordict):
        mask = partial_step_mask(tensordict, tensordict.batch_size, next_tensordict.device)
        if mask is None or bool(mask.all()):
            return step(self, tensordict, next_tensordict)
        stepped = step(self, tensordict[mask], next_tensordict[mask])
        env_keys = set(next_tensordict.keys(True, True))
        for key in stepped.keys(True, True):
            value = stepped.get(key)
            base = next_tensordict.get(key) if key in env_keys else tensordict.get(key, None)
            if base is None:  # neither the env's output nor a carried value: zeros, as EnvBase fills a skip
                base = value.new_zeros((*next_tensordict.batch_size, *value.shape[1:]))
            full = base.clone()
            full[mask] = value.to(full.dtype)
            next_tensordict.set(key, full)
        return next_tensordict

    return wrapper


def add_state_specs(input_spec: Composite, specs: Composite) -> Composite:
    """Add ``specs`` (keys carried in the tensordict) to ``input_spec["full_state_spec"]``."""
    state_spec = input_spec["full_state_spec"]
    if state_spec is None:
        state_spec = Composite(shape=input_spec.shape, device=input_spec.device)
    state_spec.update(specs)
    input_spec["full_state_spec"] = state_spec
    return input_spec


#: TorchRL functions that run an env in a worker process (ParallelEnv workers, multi-process collectors)
_WORKER_FUNCTIONS = frozenset({"_run_worker_pipe_shared_mem", "_run_worker_pipe_direct",
                               "_main_async_collector", "_main_async_collector_impl"})


def in_torchrl_worker() -> str | None:
    """The name of the TorchRL worker function running the current call (a ``ParallelEnv`` worker or
    a multi-process collector's worker), or ``None`` in the main process."""
    import multiprocessing

    if multiprocessing.parent_process() is None:
        return None
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_name in _WORKER_FUNCTIONS and "torchrl" in frame.f_code.co_filename:
            return frame.f_code.co_name
        frame = frame.f_back
    return None


class MainProcessOnly:
    """Mixin of a transform that holds a module the trainer updates (an encoder): it refuses to run in a
    TorchRL worker process, where its copy of the module would never see the updates (TorchRL 0.14 syncs
    the policy's weights, not an env transform's). Refused when a ``ParallelEnv`` builds its workers and,
    through ``_check_process``, at the first reset or attachment inside any worker. ``_stale_output`` names what
    would come out stale; ``_run_instead`` is appended to the message (another way to run it)."""

    _stale_output = "output"
    _run_instead = ""

    def _refuse_worker(self, where: str) -> None:
        name = type(self).__name__
        raise RuntimeError(
            f"{name} cannot run in a worker process ({where}): a worker holds its own copy of the encoder, "
            f"which the trainer's updates never reach (TorchRL 0.14 does not sync env-transform weights), so "
            f"the {self._stale_output} would silently come from a stale encoder. Put {name} on the OUTER env in "
            f"the main process (TransformedEnv(ParallelEnv(...), {name}(encoder))){self._run_instead}.")

    def _check_process(self) -> None:
        import os

        pid = os.getpid()
        if getattr(self, "_checked_pid", None) == pid:
            return
        where = in_torchrl_worker()
        if where is not None:
            self._refuse_worker(where)
        self._checked_pid = pid

    def _check_batched_worker_compat(self) -> None:
        """TorchRL's construction-time check of the transforms of a batched env's workers: refuse a
        ``ParallelEnv`` (its workers would hold stale encoder copies); a ``SerialEnv`` shares the
        encoder and is fine."""
        from torchrl.envs import ParallelEnv

        frame = sys._getframe(1)
        while frame is not None:
            if isinstance(frame.f_locals.get("self", None), ParallelEnv):
                self._refuse_worker("a ParallelEnv worker env")
            frame = frame.f_back


class EnvCheckedTransform(Transform):
    """A transform whose ``_check_env(parent)`` runs as soon as it is attached to an env, so a wrong
    env fails at ``TransformedEnv`` construction rather than at the first step."""

    def set_container(self, container) -> None:
        super().set_container(container)
        parent = self.parent
        if parent is not None:
            self._check_env(parent)

    def _check_env(self, parent) -> None:  # pragma: no cover - overridden
        pass


class CarriedStateTransform(EnvCheckedTransform):
    """A transform that carries its statistics in the tensordict: ``_new_specs(batch, device)`` (a
    ``Composite``) is declared both as observations (written under ``"next"``, copied to the root by
    ``step_mdp``) and as state (read back at the next step); the env check runs before the first spec
    transform if the transform was not attached through ``set_container``."""

    _checked = False

    def _new_specs(self, batch, device) -> Composite:  # pragma: no cover - overridden
        raise NotImplementedError

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.parent is not None and not self._checked:
            self._check_env(self.parent)
        observation_spec.update(self._new_specs(observation_spec.shape, observation_spec.device))
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        return add_state_specs(input_spec, self._new_specs(input_spec.shape, input_spec.device))


def reset_where(reset: torch.Tensor, old: torch.Tensor, fresh: torch.Tensor) -> torch.Tensor:
    """``fresh`` for the sub-envs flagged in ``reset`` (the ``[*B]`` mask of ``_get_reset``), ``old``
    for the others: a per-sub-env reset of a carried statistic (TorchRL keeps the values of sub-envs
    that were not reset)."""
    keep = (~reset).reshape(*reset.shape, *([1] * (old.ndim - reset.ndim))).to(old.device)
    return torch.where(keep, old, fresh.to(old.device))


# ------------------------------------------------------------------ stored trajectories
def trial_starts(tensordict, *, is_init_key="is_init", done_key="done") -> torch.Tensor:
    """Where a trial starts in a tensordict of stored trajectories ``[*B, T]`` (time is the last batch
    dim): ``[*B, T]`` bool, True at ``t = 0``, wherever ``is_init`` is True (``InitTracker``) and after
    every step whose ``("next", "done")`` is True (the step a collector or ``rollout`` resets after).
    This is where an env transform resets its statistics online; stored-data ``forward`` of the belief
    transforms restarts there, so each stored slice is read as starting a trial at ``t = 0``.

    Also True where consecutive entries come from different stored trajectories: where the collector's
    ``("collector", "traj_ids")`` changes, or, in a flat (1-D) sample, where a replay buffer's ``index``
    does not advance by one. TorchRL's ``SliceSampler`` returns its slices as one flat batch and a buffer's
    transform runs before the sampler marks the slices' ends, so this is how each slice starts its own
    trial."""
    if tensordict.batch_dims < 1:
        raise ValueError("stored-data beliefs need a tensordict of trajectories [*B, T] (time is the last "
                         f"batch dim); got batch size {tuple(tensordict.batch_size)}")
    batch = tensordict.batch_size
    start = torch.zeros(batch, dtype=torch.bool, device=tensordict.device)
    init = tensordict.get(is_init_key, None)
    if init is not None:
        start = start | init.reshape(*batch, -1).any(-1).to(start.device)
    done = tensordict.get(("next", done_key), None)
    if done is not None:
        start[..., 1:] |= done.reshape(*batch, -1).any(-1)[..., :-1].to(start.device)
    traj = tensordict.get(("collector", "traj_ids"), None)
    if traj is not None and traj.shape == batch:
        start[..., 1:] |= (traj[..., 1:] != traj[..., :-1]).to(start.device)
    index = tensordict.get("index", None)
    # a flat sample's storage positions (a batch of stored trials has an index per trial)
    if (isinstance(index, torch.Tensor) and tensordict.batch_dims == 1 and index.shape == batch
            and not index.is_floating_point()):
        start[..., 1:] |= (index[..., 1:] != index[..., :-1] + 1).to(start.device)
    start[..., 0] = True
    return start


def segment_cumsum(delta: torch.Tensor, start: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-trial running sums of ``delta [*B, T, ...]`` restarting from zero where ``start [*B, T]``:
    ``(before, after)`` -- the sum before step ``t``'s increment and after it. Exact for
    integer-valued float counts (below ``2**24``)."""
    tdim = start.ndim - 1
    after = delta.cumsum(tdim)
    before = after - delta
    T = start.shape[-1]
    steps = torch.arange(T, device=start.device).expand_as(start)
    first = torch.where(start, steps, torch.zeros_like(steps)).cummax(-1).values
    idx = first.reshape(*first.shape, *([1] * (delta.ndim - start.ndim)))
    offset = torch.take_along_dim(before, idx.to(before.device), dim=tdim)
    return before - offset, after - offset


def data_index(value: torch.Tensor, spec, batch_ndim: int) -> torch.Tensor:
    """Indices of stored discrete values: read with the env's ``spec`` when known, otherwise a value
    with one more dim than the batch is one-hot and one with the batch's dims is an index."""
    from brl_torchrl.encoding import one_hot_argmax, to_index

    if spec is not None:
        return to_index(value, spec)
    return one_hot_argmax(value) if value.ndim > batch_ndim else value.long()


def next_key(tensordict, key_arg, observation_key):
    """The key of the state reached in stored data: ``key_arg`` when given, else ``final_observation``
    when the data has it, else ``observation_key``."""
    if key_arg is not None:
        return key_arg
    nxt = tensordict.get("next")
    return "final_observation" if "final_observation" in nxt.keys() else observation_key


def stack_time(values, tensordict) -> torch.Tensor:
    """Stack per-step ``[*B, ...]`` values along the tensordict's time dim."""
    return torch.stack(values, tensordict.batch_dims - 1)
