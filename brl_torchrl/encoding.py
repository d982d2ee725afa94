"""Discrete values as TorchRL specs encode them: one rule, driven by the spec, for every module that
reads a tabular state or action (``Categorical`` indices of any integer dtype, ``OneHot`` vectors of
any dtype -- ``GymEnv`` gives int64 one-hot observations and actions by default)."""
from __future__ import annotations

import torch
from torchrl.data import Bounded, Categorical, OneHot, Unbounded

__all__ = ["discrete_size", "to_index", "index_in_batch", "decode_observation", "from_index", "is_one_hot",
           "observation_size", "action_size", "check_encoder_specs", "default_next_observation_key"]


def discrete_size(spec, what: str, key) -> int:
    """Number of values of a discrete (Categorical / OneHot) spec, or a clear error naming ``what``."""
    if isinstance(spec, (Categorical, OneHot)):
        return int(spec.space.n)
    raise ValueError(
        f"{what}: the {key!r} spec must be discrete (Categorical or OneHot) with a known number "
        f"of values, got {type(spec).__name__} (dtype {getattr(spec, 'dtype', None)}, shape "
        f"{tuple(getattr(spec, 'shape', ()))}); continuous {what.split(':')[0]} inputs cannot be "
        f"counted -- discretise them first"
    )


def is_one_hot(spec) -> bool:
    return isinstance(spec, OneHot)


def check_indices(where: str, values: torch.Tensor, n: int, what: str) -> None:
    """Refuse indices outside ``[0, n)`` (``what``: "states", "actions", ...): a flattened ``(s, a)`` or
    ``(s, a, s')`` index built from them would land in another pair's cell."""
    bad = (values < 0) | (values >= n)
    if bool(bad.any()):
        raise ValueError(f"{where}: {what} {values[bad][:8].tolist()} outside [0, {n}) (the sizes given)")


def one_hot_argmax(value: torch.Tensor) -> torch.Tensor:
    """The index of each one-hot row ``[..., n]`` of any dtype, bool included (``argmax`` refuses bool)."""
    return (value.to(torch.uint8) if value.dtype == torch.bool else value).argmax(-1)


def to_index(value: torch.Tensor, spec) -> torch.Tensor:
    """Indices of values encoded by ``spec``: the argmax of a one-hot ``[*B, n]`` (any dtype), the
    value itself (as int64) for Categorical indices.

    Examples:
        >>> to_index(torch.tensor([[0, 0, 1], [1, 0, 0]]), OneHot(3))
        tensor([2, 0])
    """
    if isinstance(spec, OneHot):
        return one_hot_argmax(value)
    return value.long()


def index_in_batch(value: torch.Tensor, batch: torch.Size, spec=None) -> torch.Tensor:
    """Indices ``[*batch]`` of the values of a tensordict of batch size ``batch``: by the spec when
    given, else by shape -- a trailing dim beyond the batch of size > 1 is one-hot (any dtype), a
    trailing singleton or no extra dim is an index.

    Examples:
        >>> index_in_batch(torch.tensor([[0, 1, 0], [1, 0, 0]]), torch.Size([2]))
        tensor([1, 0])
        >>> index_in_batch(torch.tensor([[2], [0]]), torch.Size([2]))
        tensor([2, 0])
    """
    if spec is not None:
        return to_index(value, spec).reshape(batch)
    if value.ndim > len(batch) and value.shape[-1] > 1:
        return one_hot_argmax(value).reshape(batch)
    return value.long().reshape(batch)


def decode_observation(observation: torch.Tensor, num_states: int, spec=None) -> torch.Tensor:
    """State indices of tabular observations: through ``spec`` (a ``Categorical`` or ``OneHot``
    spec, any dtype) when given; without one, floating / bool values are one-hot and integers are
    indices -- except integer vectors that are one-hot-shaped (trailing dim ``S`` holding a single 1),
    which are ambiguous (TorchRL's ``GymEnv`` gives int64 one-hot observations) and refused."""
    S = num_states
    if spec is not None:
        return to_index(observation, spec)
    if observation.is_floating_point() or observation.dtype == torch.bool:
        if observation.shape[-1] != S:
            raise ValueError(f"one-hot observations must have {S} entries, got {observation.shape[-1]}")
        return observation.long().argmax(-1)
    if S > 1 and observation.ndim >= 1 and observation.shape[-1] == S and \
            bool(((observation == 0) | (observation == 1)).all()) and bool((observation.sum(-1) == 1).all()):
        raise ValueError(
            f"integer observations of trailing size {S} that look one-hot: indices or one state one-hot? "
            f"Pass observation_spec=env.observation_spec['observation'] (TorchRL's GymEnv gives int64 "
            f"one-hot observations) so that the table reads them by the spec")
    return observation.long()


def from_index(index: torch.Tensor, spec, batch: torch.Size, device=None) -> torch.Tensor:
    """Indices ``[n]`` written back in ``spec``'s encoding (one-hot of the spec's dtype, or indices)
    for a tensordict of batch size ``batch``."""
    if isinstance(spec, OneHot):
        out = torch.nn.functional.one_hot(index, int(spec.space.n)).to(spec.dtype).reshape(*batch, -1)
    else:
        out = index.reshape(batch)
    return out.to(device) if device is not None else out


def observation_size(spec, what: str, key) -> int:
    """Size of a vector observation spec, or a clear error for index (Categorical) observations."""
    if isinstance(spec, Categorical) and not isinstance(spec, OneHot):
        raise ValueError(
            f"{what}: the {key!r} observation is a discrete index ({type(spec).__name__}); the encoder "
            f"needs vector observations -- use one-hot or coordinate observations (e.g. "
            f"TabularBAMDPEnv(observation_mode='coords') or a OneHot transform)"
        )
    if len(spec.shape) == 0:
        raise ValueError(f"{what}: the {key!r} observation spec has no feature dimension")
    return int(spec.shape[-1])


def action_size(spec) -> tuple[int, bool]:
    """``(size, discrete)`` of an action spec: number of actions for discrete ones, else the vector size."""
    if isinstance(spec, (Categorical, OneHot)):
        return int(spec.space.n), True
    if isinstance(spec, (Bounded, Unbounded)) and len(spec.shape):
        return int(spec.shape[-1]), False
    raise ValueError(f"unsupported action spec {type(spec).__name__} with shape {tuple(spec.shape)}")


def check_encoder_specs(parent, encoder, *, what: str, size_key, action_key, reward_key,
                        reward_from_observations: bool = False) -> None:
    """Refuse an env whose specs do not match a transition encoder's sizes.

    ``encoder`` has ``obs_dim``, ``action_dim`` and ``discrete_actions``; they must equal the size of
    the env's ``size_key`` observation and of its ``action_key`` action. ``reward_key`` must be a reward
    of the env (or one of its observations, with ``reward_from_observations``). ``what`` names the
    caller in the messages.
    """
    obs_specs = parent.full_observation_spec
    spec = obs_specs.get(size_key, None)
    if spec is None:
        raise ValueError(f"{what}: the env has no {size_key!r} observation")
    d = observation_size(spec, what, size_key)
    act_spec = parent.full_action_spec.get(action_key, None)
    if act_spec is None:
        raise ValueError(f"{what}: the env has no {action_key!r} action")
    a, discrete = action_size(act_spec)
    if reward_key not in parent.full_reward_spec.keys() and not (
            reward_from_observations and reward_key in obs_specs.keys()):
        raise ValueError(f"{what}: the env has no {reward_key!r} reward")
    kind = {True: "discrete", False: "continuous"}
    if (d, a, discrete) != (encoder.obs_dim, encoder.action_dim, encoder.discrete_actions):
        raise ValueError(
            f"{what}: the encoder was built for obs_dim={encoder.obs_dim}, action_dim={encoder.action_dim} "
            f"({kind[encoder.discrete_actions]} actions) but the env's specs give obs_dim={d} ({size_key!r}), "
            f"action_dim={a} ({kind[discrete]} {action_key!r}); build the encoder from the env's specs")


#: where envs with in-step inner resets write the state reached before the reset: the ``brl_envs`` envs and
#: :class:`~brl_torchrl.transforms.TrialEnv`, then gymnasium 1.x's name (the ``brl/...`` gymnasium ids' info,
#: through TorchRL's ``GymEnv(...).auto_register_info_dict()``)
FINAL_OBSERVATION_KEYS = ("final_observation", "final_obs")


def default_next_observation_key(parent, observation_key):
    """The key of the state a transition reaches: ``final_observation`` (or gymnasium's ``final_obs``) where
    the env writes it (the state reached at an inner episode's end, before the reset), else
    ``observation_key``."""
    keys = parent.full_observation_spec.keys()
    return next((k for k in FINAL_OBSERVATION_KEYS if k in keys), observation_key)
