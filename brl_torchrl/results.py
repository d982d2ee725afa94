"""Result tables for recipes: mean ± 95% intervals, aligned text tables, atomic CSV files."""
from __future__ import annotations

import csv
import math
import os
import tempfile
from pathlib import Path
from typing import Sequence

import torch

__all__ = ["mean_ci95", "format_table", "write_csv_atomic"]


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


def write_csv_atomic(path: Path | str, header: Sequence[str], rows: Sequence[Sequence]) -> Path:
    """Write a CSV through a temporary file and a rename: a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}-", suffix=".csv")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            w.writerows(rows)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    return path
