"""Logger construction for recipes: wandb (offline by default), CSV, TensorBoard, or none.

wandb is always given its mode explicitly (never through the process-wide ``WANDB_MODE`` that
``WandbLogger(offline=True)`` sets), so an offline run never waits on the network.
"""
from __future__ import annotations

import os
import re
from typing import Any, Mapping

__all__ = ["LOGGER_BACKENDS", "WANDB_MODES", "make_logger", "check_logger_config", "metric_key", "log_image",
           "finish_logger"]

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


def make_logger(cfg: Mapping[str, Any], exp_name: str, config: Mapping[str, Any] | None = None):
    """A :mod:`torchrl.record.loggers` logger from a recipe's ``logger`` config group, or None.

    ``cfg`` keys: ``backend`` (one of ``LOGGER_BACKENDS``), ``dir`` (local folder), ``project``
    and ``mode`` (wandb only; ``offline`` by default).
    """
    check_logger_config(cfg)
    backend = cfg.get("backend", "none")
    log_dir = os.fspath(cfg.get("dir", "runs"))
    if backend == "none":
        return None
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name, log_dir=log_dir)
    if backend == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name, log_dir=log_dir)
    from torchrl.record.loggers import WandbLogger

    return WandbLogger(
        exp_name,
        offline=False,  # the mode below is passed to wandb.init directly
        save_dir=log_dir,
        project=cfg.get("project", "brl-torchrl"),
        mode=cfg.get("mode", "offline"),
        config=dict(config) if config is not None else None,
        log_env_packages=False,
    )


def metric_key(*parts: str) -> str:
    """A dashboard-safe metric name from its parts, e.g. ``chain/V_s0_gamma_0.95`` (wandb refuses
    keys with characters such as ``*``)."""
    return "/".join(re.sub(r"[^A-Za-z0-9_.-]+", "_", str(p)).strip("_") for p in parts)


def finish_logger(logger) -> None:
    """Close the logger's run (wandb: write the offline run folder) if it has one."""
    exp = getattr(logger, "experiment", None) if logger is not None else None
    if hasattr(exp, "finish"):
        exp.finish()


def log_image(logger, name: str, path, step: int | None = None) -> None:
    """Log a saved PNG to the run's dashboard (wandb image, TensorBoard image); the CSV logger and no
    logger keep only the file."""
    if logger is None:
        return
    exp = getattr(logger, "experiment", None)
    kind = type(logger).__name__
    if kind == "WandbLogger":
        import wandb

        exp.log({name: wandb.Image(str(path))}, step=step)
    elif kind == "TensorboardLogger":
        import matplotlib.image as mpimg

        img = mpimg.imread(str(path))[..., :3]
        exp.add_image(name, img, global_step=step, dataformats="HWC")
