"""Loggers for recipes, built by TorchRL's :func:`~torchrl.record.loggers.get_logger`: wandb (offline by
default), CSV, TensorBoard, or none.

Every logger writes inside the run's own directory (see :func:`brl_torchrl.results.make_run_dir`), so a
run's scalars, pictures, tables and checkpoints sit together and a rerun never appends to an earlier
run's files. wandb is always given its mode explicitly (never through the process-wide ``WANDB_MODE``
that ``WandbLogger(offline=True)`` sets), and an offline run's telemetry has no exporter, so an offline run
makes no network request at all (no DNS query, no connection).
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Mapping

__all__ = ["LOGGER_BACKENDS", "WANDB_MODES", "make_logger", "check_logger_config", "metric_key", "log_metrics",
           "log_image", "finish_logger"]

LOGGER_BACKENDS = ("wandb", "csv", "tensorboard", "none")
WANDB_MODES = ("offline", "online", "disabled")


def check_logger_config(cfg: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` for an unknown ``logger.backend`` or ``logger.mode``."""
    backend = cfg.get("backend", "none")
    if backend not in LOGGER_BACKENDS:
        raise ValueError(f"logger.backend must be one of {LOGGER_BACKENDS}, got {backend!r}")
    mode = cfg.get("mode", "offline")
    if backend == "wandb" and mode not in WANDB_MODES:
        raise ValueError(f"logger.mode must be one of {WANDB_MODES}, got {mode!r}")
    if backend == "tensorboard":
        import importlib.util

        if importlib.util.find_spec("tensorboard") is None:
            raise ValueError("logger.backend=tensorboard needs the tensorboard package (pip install tensorboard)")


def make_logger(cfg: Mapping[str, Any], run_dir: str | os.PathLike, config: Mapping[str, Any] | None = None):
    """A :mod:`torchrl.record.loggers` logger writing inside ``run_dir``, or None (``backend: none``).

    ``cfg``: a recipe's ``logger`` group: ``backend`` (one of ``LOGGER_BACKENDS``), and for wandb
    ``mode`` (``offline`` by default) and ``project_name``. The experiment name is the run directory's
    name (a :func:`~torchrl.record.loggers.generate_exp_name` name). The files go to ``run_dir/scalars``
    (csv), ``run_dir/tensorboard`` (TensorBoard event files) or ``run_dir/wandb`` (wandb's run folder).
    """
    check_logger_config(cfg)
    backend = cfg.get("backend", "none")
    if backend == "none":
        return None
    from torchrl.record.loggers import get_logger

    run_dir = Path(run_dir)
    exp_name = run_dir.name
    if backend == "csv":  # CSVLogger writes to <logger_name>/<exp_name>/scalars
        return get_logger("csv", logger_name=str(run_dir.parent), experiment_name=exp_name)
    if backend == "tensorboard":  # TensorboardLogger writes to <logger_name>/<exp_name>
        return get_logger("tensorboard", logger_name=str(run_dir), experiment_name="tensorboard")
    wandb_kwargs = {
        "offline": False,  # the mode below goes to wandb.init itself, not to the process environment
        "mode": cfg.get("mode", "offline"),
        "project": cfg.get("project_name", "brl-torchrl"),
        "config": dict(config) if config is not None else None,
        "log_env_packages": False,
    }
    if cfg.get("group_name"):
        wandb_kwargs["group"] = cfg.get("group_name")
    logger = get_logger("wandb", logger_name=str(run_dir), experiment_name=exp_name, wandb_kwargs=wandb_kwargs)
    if wandb_kwargs["mode"] == "offline":
        _offline_telemetry(logger.experiment)
    return logger


def _offline_telemetry(run) -> None:
    """Keep an offline wandb run off the network.

    wandb (0.31) times every ``run.log`` with a telemetry recorder that it takes from its process-wide
    settings, not from the run's: those stay online unless the process-wide ``WANDB_MODE`` says
    otherwise, so the recorder's OpenTelemetry exporter would resolve wandb's server name
    (``settings.base_url``) and post to it, from an offline run. The run's own interface is given a
    recorder without an exporter instead, which records nothing; wandb's settings, the environment and
    every other run stay as they were. No-op where wandb has no such recorder.
    """
    interface = getattr(run, "_interface", None)
    if interface is None or not hasattr(interface, "_telemetry_recorder"):
        return
    try:
        from wandb.analytics import TelemetryRecorder
    except ImportError:
        return
    interface._telemetry_recorder = TelemetryRecorder(open_telemetry_proxy=None)


def metric_key(*parts: str) -> str:
    """A dashboard-safe metric name from its parts, e.g. ``chain/V_s0_gamma_0.95`` (wandb refuses
    keys with characters such as ``*``)."""
    return "/".join(re.sub(r"[^A-Za-z0-9_.-]+", "_", str(p)).strip("_") for p in parts)


def log_metrics(logger, metrics: Mapping[str, Any], step: int) -> None:
    """``logger.log_metrics(metrics, step)`` (every backend: the same keys on the same step axis); no-op
    without a logger."""
    if logger is not None and metrics:
        logger.log_metrics({k: float(v) for k, v in metrics.items()}, step=int(step))


def finish_logger(logger) -> None:
    """Close the logger's run (wandb: write the offline run folder; TensorBoard: flush) if it has one."""
    exp = getattr(logger, "experiment", None) if logger is not None else None
    if hasattr(exp, "finish"):
        exp.finish()
    elif hasattr(exp, "close"):
        exp.close()


def log_image(logger, name: str, path, step: int = 0) -> None:
    """Log a saved PNG to every backend that shows images: a wandb image, a TensorBoard image; the CSV
    logger records the file's path (``texts/<name>``) next to its scalars. No-op without a logger."""
    if logger is None:
        return
    exp = getattr(logger, "experiment", None)
    kind = type(logger).__name__
    if kind == "WandbLogger":
        import wandb

        logger.log_metrics({name: wandb.Image(str(path))}, step=int(step))
    elif kind == "TensorboardLogger":
        import matplotlib.image as mpimg

        img = mpimg.imread(str(path))[..., :3]
        exp.add_image(name, img, global_step=int(step), dataformats="HWC")
    elif kind == "CSVLogger":
        exp.add_text(name, os.fspath(path), global_step=int(step))
