"""Result tables for recipes: mean ± 95% intervals, aligned text tables, atomic result files (CSV,
figures, checkpoints: all with the default file mode) and the run directory every run writes into
(results, logger files and the ``.hydra`` config snapshot)."""
from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Iterator, Sequence

import torch

__all__ = ["mean_ci95", "format_table", "write_csv_atomic", "write_bytes_atomic", "atomic_file",
           "save_figure_atomic", "default_file_mode", "make_run_dir", "save_config_snapshot",
           "register_resolvers"]


def mean_ci95(values: torch.Tensor) -> tuple[float, float]:
    """Mean and half-width of the normal 95% interval of the mean (``1.96 σ / √n``)."""
    values = torch.as_tensor(values, dtype=torch.float64).reshape(-1)
    n = values.numel()
    if n == 0:
        raise ValueError("mean_ci95 of an empty set")
    ci = 1.96 * values.std().item() / math.sqrt(n) if n > 1 else float("nan")
    return values.mean().item(), ci


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table with a rule under the header."""
    lines = [tuple(header)] + [tuple(r) for r in rows]
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    out = ["  ".join(c.ljust(w) for c, w in zip(line, widths, strict=True)).rstrip() for line in lines]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def default_file_mode() -> int:
    """The mode ``open(path, "w")`` gives a new file: ``0o666`` less the process's umask."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


@contextmanager
def atomic_file(path: Path | str, mode: str = "wb", **open_kwargs) -> Iterator:
    """Open a temporary file next to ``path`` for writing; on a clean exit flush, fsync, give it the
    default file mode (``default_file_mode``: as a plain ``open`` would, not ``mkstemp``'s 0600) and
    rename it onto ``path``. On any error the temporary file is removed and ``path`` (an earlier good
    version included) is left as it was: a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, default_file_mode())
        os.replace(tmp, path)
    except BaseException:
        with suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes_atomic(path: Path | str, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (``atomic_file``)."""
    with atomic_file(path, "wb") as f:
        f.write(data)
    return Path(path)


def write_csv_atomic(path: Path | str, header: Sequence[str], rows: Sequence[Sequence]) -> Path:
    """Write a CSV atomically (``atomic_file``: a temporary file and a rename)."""
    with atomic_file(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return Path(path)


def save_figure_atomic(fig, path: Path | str, **savefig_kwargs) -> Path:
    """``fig.savefig`` into memory, then ``write_bytes_atomic``: a figure file is never half written."""
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", **savefig_kwargs)
    return write_bytes_atomic(path, buf.getvalue())


def _for_agent(agent, choices, default):
    """``${for_agent:${agent},{rl2: 32},16}``: the value ``choices`` gives ``agent``, else ``default``."""
    if not hasattr(choices, "get"):
        raise ValueError(f"for_agent: the choices must be a mapping {{agent: value}}, got {choices!r}")
    return choices.get(str(agent), default)


def register_resolvers() -> None:
    """Register ``${generate_exp_name:recipe,name}`` (TorchRL's unique ``generate_exp_name``) for the
    recipes' ``hydra.run.dir`` / ``hydra.sweep.subdir``, and ``${for_agent:${agent},{name: value},default}``
    (a setting of an env family that one agent takes differently: an explicit override still replaces it);
    idempotent."""
    from omegaconf import OmegaConf
    from torchrl.record.loggers import generate_exp_name

    if not OmegaConf.has_resolver("for_agent"):
        OmegaConf.register_new_resolver("for_agent", _for_agent)

    if not OmegaConf.has_resolver("generate_exp_name"):
        OmegaConf.register_new_resolver("generate_exp_name", lambda recipe, name="": generate_exp_name(
            str(recipe), str(name)), use_cache=True)


def _hydra_output_dir() -> Path | None:
    """The output directory of the running ``@hydra.main`` job, or None (``brl run``, tests)."""
    try:
        from hydra.core.hydra_config import HydraConfig
    except ImportError:  # pragma: no cover
        return None
    if not HydraConfig.initialized():
        return None
    out = HydraConfig.get().runtime.output_dir
    return Path(out) if out else None


def save_config_snapshot(run_dir: Path | str, cfg, overrides: Sequence[str] | None = None) -> Path:
    """Write ``run_dir/.hydra/config.yaml`` (the composed config) and ``overrides.yaml``, as Hydra's
    ``@hydra.main`` does for its output directory."""
    from omegaconf import OmegaConf

    snap = Path(run_dir) / ".hydra"
    snap.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(cfg, snap / "config.yaml")
    OmegaConf.save(OmegaConf.create(list(overrides or [])), snap / "overrides.yaml")
    return snap


def make_run_dir(cfg, recipe: str, overrides: Sequence[str] | None = None) -> Path:
    """The run's own directory, created now: ``<output_dir>/<exp_name>`` with ``exp_name`` from
    TorchRL's ``generate_exp_name(recipe, logger.exp_name)`` (unique: a rerun never appends to an
    earlier run's files). Under ``@hydra.main`` it is Hydra's output directory (the recipes' configs set
    ``hydra.run.dir`` / ``hydra.sweep.dir`` to it; Hydra writes ``.hydra/`` there); otherwise
    (``brl run``, direct ``run(cfg)`` calls) the config snapshot is saved into ``<run_dir>/.hydra/``."""
    hydra_dir = _hydra_output_dir()
    if hydra_dir is not None:
        hydra_dir.mkdir(parents=True, exist_ok=True)
        return hydra_dir
    from torchrl.record.loggers import generate_exp_name

    name = cfg.logger.get("exp_name") or ""
    out = Path(str(cfg.output_dir))
    while True:
        run_dir = out / generate_exp_name(recipe, str(name))
        try:
            run_dir.mkdir(parents=True, exist_ok=False)
            break
        except FileExistsError:  # pragma: no cover - a uuid collision
            continue
    save_config_snapshot(run_dir, cfg, overrides)
    return run_dir
