"""Scaling out meta-RL data collection with TorchRL's own collectors: one process, worker processes on
one machine, or torch.distributed workers on one machine or a SLURM cluster.

A belief computed by an env transform (:class:`~brl_torchrl.beliefs.VAEBelief`) holds the encoder that
the trainer updates; in a worker process it would hold a stale copy (TorchRL 0.14 syncs policy weights,
not env-transform weights). For worker-based collection the belief is therefore computed policy-side:
:func:`policy_side_belief` puts :class:`~brl_torchrl.modules.VAEBeliefModule` -- the very encoder object
-- in front of the actor, so that the encoder's weights are part of the policy's weights and travel with
every weight sync (:func:`sync_weights`). variBAD: Zintgraf et al., ICLR 2020.
"""
from __future__ import annotations

import contextlib
import functools
import importlib.util
import os
from typing import Callable

from tensordict.nn import TensorDictSequential
from torchrl.data import Unbounded
from torchrl.envs import Compose, EnvBase, InitTracker, TensorDictPrimer, TransformedEnv

from brl_torchrl.modules.vae_belief import VAEBeliefModule
from brl_torchrl.modules.varibad import TrajectoryEncoder
from brl_torchrl.transforms.rl2 import RL2Inputs

__all__ = ["BACKENDS", "LAUNCHERS", "policy_side_belief", "make_meta_collector", "sync_weights",
           "find_vae_belief", "find_main_process_transforms"]

#: ``backend`` values of :func:`make_meta_collector`
BACKENDS = ("local", "multiprocess", "distributed")
#: ``launcher`` values of the ``"distributed"`` backend (torch.distributed collectors of TorchRL)
LAUNCHERS = ("mp", "submitit")
LOOPBACK = "127.0.0.1"


# ---------------------------------------------------------------------------------------------- belief
def _add_belief_inputs(env: EnvBase, hidden_key, hidden_size: int) -> TransformedEnv:
    """``env`` with ``RL2Inputs()``, ``InitTracker()`` and the GRU-state primer appended (the primer of
    :meth:`VAEBeliefModule.make_tensordict_primer`, built from sizes alone: a worker's env holds no weights)."""
    primer = TensorDictPrimer({hidden_key: Unbounded(shape=(hidden_size,))}, expand_specs=True)
    transforms = Compose(RL2Inputs(), InitTracker(), primer)
    if isinstance(env, TransformedEnv):
        env.append_transform(transforms)
        return env
    return TransformedEnv(env, transforms)


def _make_belief_env(create_env_fn: Callable[[], EnvBase], hidden_key, hidden_size: int) -> TransformedEnv:
    return _add_belief_inputs(create_env_fn(), hidden_key, hidden_size)


def policy_side_belief(env, encoder: TrajectoryEncoder, actor, *, hidden_key="vae_hidden", **module_kwargs):
    """Compute variBAD's belief policy-side: returns ``(env, policy)``.

    ``env`` gets the inputs :class:`~brl_torchrl.modules.VAEBeliefModule` reads -- ``RL2Inputs()``,
    ``InitTracker()`` and the module's GRU-state primer -- appended (a plain env is wrapped in a
    ``TransformedEnv``); given a callable returning an env (what worker processes need), a picklable
    callable building that env is returned instead. ``policy`` is
    ``TensorDictSequential(VAEBeliefModule(encoder), actor)``: it holds ``encoder`` itself, so the
    encoder's weights are among ``policy``'s weights and a collector's weight sync carries them; the
    actor reads ``belief_mean`` / ``belief_logvar`` as with the env transform.

    Examples:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from brl_envs import PointRobotEnv
        >>> from brl_torchrl.modules import TrajectoryEncoder
        >>> enc = TrajectoryEncoder(obs_dim=2, action_dim=2, latent_dim=3, hidden_size=16,
        ...                         discrete_actions=False)
        >>> actor = TensorDictModule(torch.nn.Linear(3, 2), in_keys=["belief_mean"], out_keys=["action"])
        >>> env, policy = policy_side_belief(PointRobotEnv(num_envs=4, seed=0), enc, actor)
        >>> env.rollout(5, policy)["belief_mean"].shape
        torch.Size([4, 5, 3])
    """
    if not isinstance(encoder, TrajectoryEncoder):
        raise TypeError(f"policy_side_belief: encoder must be a TrajectoryEncoder, got {type(encoder).__name__}")
    module = VAEBeliefModule(encoder, hidden_key=hidden_key, **module_kwargs)
    policy = TensorDictSequential(module, actor)
    if isinstance(env, EnvBase):
        env = _add_belief_inputs(env, hidden_key, encoder.hidden_size)
    elif callable(env):
        env = functools.partial(_make_belief_env, env, hidden_key, encoder.hidden_size)
    else:
        raise TypeError(f"policy_side_belief: env must be an EnvBase or a callable returning one, "
                        f"got {type(env).__name__}")
    return env, policy


def find_main_process_transforms(env: EnvBase) -> list:
    """The transforms of ``env`` (its own and those of the envs it wraps) that hold a module the trainer
    updates and so must run in the main process (:class:`~brl_torchrl.transforms.utils.MainProcessOnly`:
    :class:`~brl_torchrl.beliefs.VAEBelief`, :class:`~brl_torchrl.beliefs.PEARLPosterior`)."""
    from brl_torchrl.transforms.utils import MainProcessOnly

    found = []
    while isinstance(env, TransformedEnv):
        transform = env.transform
        parts = list(transform) if isinstance(transform, Compose) else [transform]
        found += [t for t in parts if isinstance(t, MainProcessOnly)]
        env = env.base_env
    return found


def find_vae_belief(env: EnvBase) -> list:
    """The :class:`~brl_torchrl.beliefs.VAEBelief` transforms of ``env`` (its transforms and those of
    the envs it wraps)."""
    from brl_torchrl.beliefs.vae import VAEBelief

    return [t for t in find_main_process_transforms(env) if isinstance(t, VAEBelief)]


# ---------------------------------------------------------------------------------------------- collector
def _merge_workers(tensordict):
    """``[workers, N, T]`` → ``[workers·N, T]``: every backend yields the local layout ``[envs, T]``."""
    return tensordict.flatten(0, 1) if tensordict.batch_dims >= 3 else tensordict


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"make_meta_collector: {name} must be an integer >= {minimum}, got {value!r}")
    return value


def _probe(create_env_fn) -> tuple[int, list]:
    """Build one env in this process: its number of sub-envs and its main-process-only transforms."""
    env = create_env_fn() if not isinstance(create_env_fn, EnvBase) else create_env_fn
    try:
        return env.batch_size.numel(), find_main_process_transforms(env)
    finally:
        if not isinstance(create_env_fn, EnvBase):
            env.close()


@contextlib.contextmanager
def _environ(values: dict):
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def make_meta_collector(create_env_fn, policy, *, frames_per_batch: int, total_frames: int = -1,
                        workers: int = 1, backend: str = "local", reset_at_each_iter: bool = True,
                        device="cpu", launcher: str = "mp", tcp_port: int | None = None,
                        slurm_kwargs: dict | None = None, **collector_kwargs):
    """A synchronous (on-policy) TorchRL collector of meta-RL trials over ``workers`` workers.

    ``backend``:

    * ``"local"``: :class:`torchrl.collectors.Collector` in this process (``workers=1``). The env may
      carry :class:`~brl_torchrl.beliefs.VAEBelief`: it is the trainer's own object.
    * ``"multiprocess"``: :class:`torchrl.collectors.MultiSyncCollector`, ``workers`` processes on this
      machine, each running one env from ``create_env_fn``.
    * ``"distributed"``: :class:`torchrl.collectors.distributed.DistributedCollector` (``sync=True``),
      ``workers`` torch.distributed ranks (gloo) running a ``Collector`` each, started by ``launcher``:
      ``"mp"`` (processes on this machine, connected over 127.0.0.1) or ``"submitit"`` (SLURM jobs,
      ``slurm_kwargs`` for the executor; rank 0 is this process, reached at ``tcp_port``, default 10003).

    Every worker-based backend yields ``[workers·N, T]`` batches (worker-major) like the local one, with
    ``frames_per_batch / workers`` frames from each worker; the policy is sent to the workers once, and
    its current weights (:func:`sync_weights`) before each batch on ``"distributed"``. A worker-based
    backend refuses an env carrying ``VAEBelief`` (the worker would run a stale copy of the encoder):
    compute the belief policy-side with :func:`policy_side_belief`. To check this and the batch size,
    one env is built (and closed) in this process first.

    Args:
        create_env_fn: a callable returning the env (picklable for workers: a module-level function,
            a ``functools.partial`` of one, or an ``EnvCreator``), or a list of ``workers`` of them (e.g.
            with different seeds); ``"local"`` also takes an env.
        policy: a TensorDict module (an ``nn.Module``: its weights are what is synced).
        frames_per_batch, total_frames: frames per batch over all workers (a multiple of
            ``workers × sub-envs``) and in all (``-1``: endless).
        reset_at_each_iter: start each batch with fresh trials (on-policy variBAD/RL²: a batch holds
            whole trials when ``frames_per_batch / (workers × sub-envs)`` is the trial length).
        collector_kwargs: forwarded to the TorchRL collector (to each worker's ``Collector`` for
            ``"distributed"``); ``auto_register_policy_transforms`` defaults to ``False`` (TorchRL's
            default changes in 0.15).

    Examples:
        >>> import functools, torch
        >>> from tensordict.nn import TensorDictModule
        >>> from brl_envs import PointRobotEnv
        >>> from brl_torchrl.modules import TrajectoryEncoder
        >>> enc = TrajectoryEncoder(obs_dim=2, action_dim=2, latent_dim=3, hidden_size=16,
        ...                         discrete_actions=False)
        >>> actor = TensorDictModule(torch.nn.Linear(3, 2), in_keys=["belief_mean"], out_keys=["action"])
        >>> make_env = functools.partial(PointRobotEnv, num_envs=4, horizon=5, episodes_per_trial=2, seed=0)
        >>> make_env, policy = policy_side_belief(make_env, enc, actor)
        >>> collector = make_meta_collector(make_env, policy, frames_per_batch=40, total_frames=80)
        >>> [batch["belief_mean"].shape for batch in collector]
        [torch.Size([4, 10, 3]), torch.Size([4, 10, 3])]
        >>> collector.shutdown()
    """
    if backend not in BACKENDS:
        raise ValueError(f"make_meta_collector: backend must be one of {BACKENDS}, got {backend!r}")
    _check_int("workers", workers, 1)
    _check_int("frames_per_batch", frames_per_batch, 1)
    if not (isinstance(total_frames, int) and not isinstance(total_frames, bool)
            and (total_frames == -1 or total_frames >= frames_per_batch)):
        raise ValueError(f"make_meta_collector: total_frames must be -1 (endless) or an integer >= "
                         f"frames_per_batch={frames_per_batch}, got {total_frames!r}")
    if backend == "local" and workers != 1:
        raise ValueError(f"make_meta_collector: backend='local' runs in this process: workers must be 1, got "
                         f"{workers}; use backend='multiprocess' or 'distributed' for several workers")
    if backend == "distributed" and launcher not in LAUNCHERS:
        raise ValueError(f"make_meta_collector: launcher must be one of {LAUNCHERS}, got {launcher!r}")
    if backend == "distributed" and launcher == "submitit" and importlib.util.find_spec("submitit") is None:
        raise ImportError("make_meta_collector: launcher='submitit' needs the submitit package "
                          "(pip install submitit) on the node running the trainer")
    fns = list(create_env_fn) if isinstance(create_env_fn, (list, tuple)) else [create_env_fn] * workers
    if len(fns) != workers:
        raise ValueError(f"make_meta_collector: create_env_fn is a list of {len(fns)} callables but "
                         f"workers={workers}; give one per worker or a single callable")
    if backend != "local" and any(isinstance(fn, EnvBase) for fn in fns):
        raise ValueError(f"make_meta_collector: backend={backend!r} builds the env in each worker: "
                         f"create_env_fn must be a callable returning an env, not an env")
    unique = list({id(fn): fn for fn in fns}.values()) if backend != "local" else fns[:1]
    probes = [_probe(fn) for fn in unique]
    sub_envs = probes[0][0]
    held = [t for _, found in probes for t in found]
    if held and backend != "local":
        from brl_torchrl.beliefs.vae import VAEBelief

        name = type(held[0]).__name__
        if isinstance(held[0], VAEBelief):
            instead = ("Compute the belief policy-side: env_fn, policy = "
                       "brl_torchrl.scaling.policy_side_belief(env_fn, encoder, actor)")
        else:
            instead = f"Keep {name} in this process: backend='local' with the env's sub-envs batched inside it"
        raise ValueError(
            f"make_meta_collector: the env holds a {name} transform, which backend={backend!r} would run "
            f"in worker processes with a stale copy of the encoder (TorchRL 0.14 syncs policy weights, not "
            f"env-transform weights). {instead}")
    if len({n for n, _ in probes}) > 1:
        raise ValueError(f"make_meta_collector: the workers' envs have different numbers of sub-envs "
                         f"{[n for n, _ in probes]}; give every worker the same number")
    if frames_per_batch % (workers * sub_envs):
        raise ValueError(
            f"make_meta_collector: frames_per_batch={frames_per_batch} must be a multiple of workers × sub-envs "
            f"= {workers} × {sub_envs} = {workers * sub_envs} (each worker collects whole steps of its envs)")
    if total_frames != -1 and total_frames % frames_per_batch:
        raise ValueError(f"make_meta_collector: total_frames={total_frames} must be a multiple of "
                         f"frames_per_batch={frames_per_batch}")
    collector_kwargs.setdefault("auto_register_policy_transforms", False)

    if backend == "local":
        from torchrl.collectors import Collector

        return Collector(fns[0], policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                         reset_at_each_iter=reset_at_each_iter, device=device, **collector_kwargs)
    if backend == "multiprocess":
        from torchrl.collectors import MultiSyncCollector

        collector_kwargs.setdefault("cat_results", 0)
        return MultiSyncCollector(fns, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                                  reset_at_each_iter=reset_at_each_iter, device=device, **collector_kwargs)

    from torchrl.collectors import Collector
    from torchrl.collectors.distributed import DistributedCollector

    # TorchRL's mp launcher reaches rank 0 at "localhost"; keep gloo's pairs on the loopback interface too
    # (gloo otherwise binds the address the hostname resolves to). The workers start, and every process
    # group and store is made, while the collector is built: the variables are restored afterwards.
    env = {"MASTER_ADDR": LOOPBACK, "GLOO_SOCKET_IFNAME": "lo"} if launcher == "mp" else {}
    with _environ(env):
        return DistributedCollector(
            fns, policy, frames_per_batch=frames_per_batch, total_frames=total_frames, sync=True,
            launcher=launcher, tcp_port=tcp_port, slurm_kwargs=slurm_kwargs, collector_class=Collector,
            collector_kwargs=collector_kwargs, reset_at_each_iter=reset_at_each_iter, device=device,
            update_interval=1, postproc=_merge_workers,
        )


def sync_weights(collector, policy=None) -> None:
    """Push the trainer's current policy weights -- the encoder's included, with
    :func:`policy_side_belief` -- to the collector's workers; call it after each update.

    It is TorchRL's ``collector.update_policy_weights_(policy)``; what it does depends on the collector:

    * ``Collector`` runs the trainer's own policy object: nothing to send.
    * ``MultiSyncCollector`` moves the policy's weights to shared memory when it starts its workers, so
      in-place updates (optimiser steps, ``load_state_dict``) reach the workers at once; a parameter
      replaced by a new tensor (``module.weight = nn.Parameter(...)``) reaches them only through this call.
    * ``DistributedCollector`` (``"distributed"``) sends the weights over torch.distributed here and,
      as built by :func:`make_meta_collector` (``update_interval=1``), before every batch anyway.

    ``policy`` (default: the policy the collector was built with) is a module or a weights TensorDict.

    Examples:
        >>> # for batch in collector:
        >>> #     loss(batch).backward(); optimiser.step()
        >>> #     sync_weights(collector)
    """
    if policy is None:
        collector.update_policy_weights_()
    else:
        collector.update_policy_weights_(policy)
