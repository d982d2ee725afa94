"""Config schemas of the recipes: dataclasses whose fields carry a type and what values are allowed.

Every recipe declares its config as a dataclass (``PlanningConfig``, ``ClassicalConfig``,
``MetaPPOConfig``) built from :func:`setting` fields. :func:`validate` checks a composed Hydra config
against it before anything is built or written: an unknown key is refused with the nearest valid key,
and a value of the wrong type or out of range is refused with the field, the value and what is allowed,
as a :class:`ConfigError` (a ``ValueError``; ``brl run`` prints it and exits 2, with no traceback).

The yaml files under ``recipes/*/`` stay the single place of the defaults (``brl run NAME --cfg`` /
``python recipes/NAME/NAME.py --cfg job`` show them); a schema's defaults only matter for a key a yaml
file leaves out.

Types are taken as they are: ``seed=1.5``, ``epsilon=true`` or ``lr=abc`` are refused, never rounded or
coerced (a whole float such as ``2.0e7`` is accepted for an integer field).

Examples:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Toy:
    ...     epsilon: float = setting(1e-8, gt=0.0, le=1.0)
    ...     seed: int = setting(0, ge=0)
    >>> validate({"epsilon": 1e-6, "seed": 3}, Toy)
    {'epsilon': 1e-06, 'seed': 3}
    >>> validate({"epsilo": 5}, Toy)
    Traceback (most recent call last):
    ...
    brl_recipes.schema.ConfigError: unknown key 'epsilo' (did you mean 'epsilon'?); valid keys here: epsilon, seed
"""
from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import shutil
import sys
import tempfile
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "Allowed", "setting", "validate", "check_value", "check_device",
           "check_output_dir", "config_dict", "recipe_main", "LoggerConfig", "RunConfig",
           "command_line_overrides", "override_key", "refuse_other_agents_options"]


class ConfigError(ValueError):
    """A config value (or key) a recipe cannot run with; the message names the field and what is allowed."""


@dataclass(frozen=True)
class Allowed:
    """What a field allows besides its type: bounds (for numbers, or each number of a list), a set of
    choices (for strings, or each string of a list), a non-empty list, and a check of its own
    (``check(value) -> message or None``)."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    nonempty: bool = False
    check: Callable[[Any], str | None] | None = None

    def describe(self) -> str:
        parts = []
        if self.choices is not None:
            parts.append("one of " + ", ".join(map(str, self.choices)))
        lo = (f">= {_num(self.ge)}" if self.ge is not None
              else f"> {_num(self.gt)}" if self.gt is not None else "")
        hi = (f"<= {_num(self.le)}" if self.le is not None
              else f"< {_num(self.lt)}" if self.lt is not None else "")
        if lo or hi:
            parts.append(" and ".join(p for p in (lo, hi) if p))
        return ", ".join(parts)


def _num(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def setting(default: Any = dataclasses.MISSING, *, ge: float | None = None, gt: float | None = None,
            le: float | None = None, lt: float | None = None, choices: Sequence | None = None,
            nonempty: bool = False, check: Callable[[Any], str | None] | None = None):
    """A dataclass field with its allowed values (see :class:`Allowed`); list / dict defaults are copied."""
    allowed = Allowed(ge, gt, le, lt, tuple(choices) if choices is not None else None, nonempty, check)
    meta = {"allowed": allowed}
    if isinstance(default, list | dict):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    if dataclasses.is_dataclass(default) and isinstance(default, type):
        return field(default_factory=default, metadata=meta)
    return field(default=default, metadata=meta)


def _type_name(tp) -> str:
    if typing.get_origin(tp) is list:
        (item,) = typing.get_args(tp) or (Any,)
        return "a list" + {int: " of integers", float: " of numbers", str: " of strings",
                           bool: " of true / false"}.get(item, "")
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {int: "an integer", float: "a number", str: "a string", bool: "true or false",
            dict: "a mapping"}.get(tp, "a value")


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _fail(where: str, value, what: str):
    raise ConfigError(f"{where}={value!r}: must be {what}")


def check_value(where: str, value, tp, allowed: Allowed = Allowed()):
    """``value`` checked against type ``tp`` and ``allowed``; returns it (a whole float for an ``int``
    field as an ``int``); raises :class:`ConfigError` naming ``where``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return check_value(where, value, inner, allowed)
    if tp is Any:
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            _fail(where, value, "a mapping of " + ", ".join(f.name for f in dataclasses.fields(tp)))
        return validate(value, tp, prefix=where)
    if origin is list or tp is list:
        if isinstance(value, str) or not isinstance(value, Sequence):
            hint = f" (for one item write {where}=[{value}])" if isinstance(value, str) else ""
            _fail(where, value, _type_name(tp) + hint)
        if allowed.nonempty and not value:
            each = f", each {allowed.describe()}" if allowed.describe() else ""
            _fail(where, list(value), "a non-empty list" + each)
        (item,) = typing.get_args(tp) or (Any,)
        item_allowed = dataclasses.replace(allowed, nonempty=False, check=None)
        out = [check_value(f"{where}.{i}", v, item, item_allowed) for i, v in enumerate(value)]
        return _own_check(where, out, allowed)
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            _fail(where, value, "a mapping")
        return _own_check(where, dict(value), allowed)
    if tp is bool:
        if not isinstance(value, bool):
            _fail(where, value, "true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            _fail(where, value, "a string" + (f", {allowed.describe()}" if allowed.describe() else ""))
    elif tp is int:
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            value = int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            _fail(where, value, "an integer" + (f" {allowed.describe()}" if allowed.describe() else ""))
    elif tp is float:
        if not _is_number(value) or not math.isfinite(value):
            _fail(where, value, "a finite number" + (f" {allowed.describe()}" if allowed.describe() else ""))
        value = float(value)
    else:  # pragma: no cover - a schema author's mistake
        raise TypeError(f"{where}: unsupported schema type {tp!r}")
    if allowed.choices is not None and value not in allowed.choices:
        near = difflib.get_close_matches(str(value), [str(c) for c in allowed.choices], n=1)
        _fail(where, value, f"one of {', '.join(map(str, allowed.choices))}"
              + (f" (did you mean {near[0]!r}?)" if near else ""))
    if _is_number(value):
        bad = ((allowed.ge is not None and value < allowed.ge) or (allowed.gt is not None and value <= allowed.gt)
               or (allowed.le is not None and value > allowed.le)
               or (allowed.lt is not None and value >= allowed.lt))
        if bad:
            _fail(where, value, ("an integer " if tp is int else "a number ") + allowed.describe())
    return _own_check(where, value, allowed)


def _own_check(where, value, allowed: Allowed):
    if allowed.check is not None:
        msg = allowed.check(value)
        if msg:
            raise ConfigError(f"{where}={value!r}: {msg}")
    return value


def validate(data: Mapping, schema: type, prefix: str = "") -> dict:
    """``data`` (a mapping, e.g. a resolved Hydra config without its ``hydra`` node) checked against the
    dataclass ``schema``: every key known, every value of its field's type and allowed range. Returns the
    checked values as a plain dict (keys ``data`` leaves out are not added)."""
    hints = typing.get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    out = {}
    for key, value in data.items():
        where = f"{prefix}.{key}" if prefix else str(key)
        if key not in fields:
            near = difflib.get_close_matches(str(key), list(fields), n=1, cutoff=0.6)
            hint = f" (did you mean {(prefix + '.' if prefix else '') + near[0]!r}?)" if near else ""
            raise ConfigError(f"unknown key {where!r}{hint}; valid keys here: {', '.join(fields)}")
        allowed = fields[key].metadata.get("allowed", Allowed())
        out[key] = check_value(where, value, hints[key], allowed)
    return out


def config_dict(cfg) -> dict:
    """A Hydra / OmegaConf config as a plain dict with interpolations resolved, without the ``hydra``
    node; a config that cannot be resolved is a :class:`ConfigError`."""
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if not isinstance(cfg, DictConfig):
        return {k: v for k, v in dict(cfg).items() if k != "hydra"}
    try:
        data = OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as err:
        raise ConfigError(str(err).splitlines()[0]) from None
    data.pop("hydra", None)
    return data


# ---------------------------------------------------------------------------------------------- checks
def check_device(value: str) -> str | None:
    """A torch device name this machine has (``cpu``, ``cuda``, ``cuda:1``, ``mps``)."""
    import torch

    try:
        dev = torch.device(value)
    except (RuntimeError, ValueError):
        return "not a torch device name (cpu, cuda, cuda:N, mps)"
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            return "CUDA is not available on this machine (use device=cpu)"
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            return f"this machine has {torch.cuda.device_count()} CUDA device(s)"
    elif dev.type == "mps":
        if not (hasattr(torch.backends, "mps") and torch.backends.mps.is_available()):
            return "MPS is not available on this machine (use device=cpu)"
    elif dev.type != "cpu":
        return f"device type {dev.type!r} is not supported here (cpu, cuda, cuda:N, mps)"
    return None


def check_nonempty(value: str) -> str | None:
    """A ``setting(check=...)`` for a string that must not be blank."""
    return None if value.strip() else "must not be empty"


def check_output_dir(value: str) -> str | None:
    """A folder that exists and is writable, or that can be made under its nearest existing folder (which
    is tried with a temporary folder, removed at once: nothing is left behind)."""
    path = Path(value).expanduser().absolute()
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            return "no existing folder above it"
        probe = probe.parent
    if not probe.is_dir():
        return f"{probe} is a file, not a folder"
    # try it (permissions alone do not tell: root may write anywhere the kernel lets it, /proc refuses)
    try:
        tempfile.TemporaryDirectory(dir=probe, prefix=".brl-write-check-").cleanup()
    except OSError as err:
        return f"{probe} is not writable ({err.strerror or err})"
    return None


# ---------------------------------------------------------------------------------------------- shared parts
def _logger_choices():
    from brl_torchrl.loggers import LOGGER_BACKENDS, WANDB_MODES

    return LOGGER_BACKENDS, WANDB_MODES


_BACKENDS, _MODES = _logger_choices()


@dataclass
class LoggerConfig:
    """``logger.*``: where metrics go (TorchRL's logger names)."""

    backend: str = setting("wandb", choices=_BACKENDS)
    mode: str = setting("offline", choices=_MODES)  # wandb only
    project_name: str = setting("brl-torchrl")
    exp_name: str = setting("run")  # the run directory's name: generate_exp_name(recipe, exp_name)


@dataclass
class RunConfig:
    """The keys every recipe has: seed, device, output folder and logger."""

    seed: int = setting(0, ge=0, le=2**32 - 1)
    device: str = setting("cpu", check=check_device)
    output_dir: str = setting("runs", check=check_output_dir)
    logger: LoggerConfig = setting(LoggerConfig)


# ---------------------------------------------------------------------------------------------- scripts
def command_line_overrides(overrides=None) -> list[str]:
    """The run's command-line overrides: ``overrides`` if given (``brl run``), else those of the running
    ``@hydra.main`` job, else none (a direct ``run(cfg)`` call)."""
    if overrides is not None:
        return [str(o) for o in overrides]
    try:
        from hydra.core.hydra_config import HydraConfig
    except ImportError:  # pragma: no cover
        return []
    if not HydraConfig.initialized():
        return []
    return [str(o) for o in HydraConfig.get().overrides.task]


def override_key(override: str) -> str:
    """``collector.total_frames`` of ``collector.total_frames=1e5`` (also ``+key=``, ``++key=``, ``~key``,
    and a config group's ``env=gridworld3`` → ``env``)."""
    return override.split("=", 1)[0].lstrip("+~").strip()


def refuse_other_agents_options(agent: str, overrides: list[str], readers: dict) -> None:
    """Refuse a command-line option that ``agent`` never reads: ``readers`` maps an option group (``"vae"``:
    every ``vae.*``) or a single option (``"outer.kl_coef"``) to the agents that read it. The recipes' own
    config files may set such options for every agent, as defaults; only the command line is refused."""
    for override in overrides:
        key = override_key(override)
        for option, agents in readers.items():
            group = "." not in option
            if (key.startswith(option + ".") if group else key == option) and agent not in agents:
                who = " / ".join(f"agent={a}" for a in agents)
                what, only = (f"{option}.*", "only ") if group else ("it", "")
                raise ConfigError(f"{key}: agent={agent} does not read {what} ({only}{who} does); drop it")


def recipe_main(fn: Callable):
    """For a recipe's ``@hydra.main`` function: a user's error (``ValueError``, :class:`ConfigError`) is
    one line on stderr and exit status 2, with no traceback, and the run folder Hydra made for the job is
    removed when it holds nothing but Hydra's own files; a non-zero int returned (a reference mismatch)
    becomes the exit status."""

    @functools.wraps(fn)
    def wrapper(cfg):
        try:
            status = fn(cfg)
        except ValueError as err:
            _remove_empty_hydra_run_dir()
            sys.stderr.write(f"error: {err}\n")
            sys.exit(2)
        if status:
            sys.exit(int(status))
        return status

    return wrapper


def _remove_empty_hydra_run_dir() -> None:
    try:
        from hydra.core.hydra_config import HydraConfig
    except ImportError:  # pragma: no cover
        return
    if not HydraConfig.initialized():
        return
    out = Path(HydraConfig.get().runtime.output_dir)
    if not out.is_dir():
        return
    own = all(p.name == ".hydra" or (p.suffix == ".log" and p.stat().st_size == 0) for p in out.iterdir())
    if own:
        shutil.rmtree(out, ignore_errors=True)
