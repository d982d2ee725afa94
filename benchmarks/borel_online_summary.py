"""Frames to quality: online BOReL runs against on-policy variBAD, from their periodic evaluations.

    .venv/bin/python benchmarks/borel_online_summary.py RUN_DIR [RUN_DIR ...] [--onpolicy RUN_DIR ...] \
        [--thresholds 5 7 9 10.338] [--png docs/img/borel/online_curves.png]

A RUN_DIR is a run directory written by ``brl run borel stage=online`` (its ``online_eval.csv``) or, after
``--onpolicy``, by ``brl run varibad`` (its ``eval.csv``); a run still going is read from its CSV
logger's ``scalars/online/eval`` files. For each run: the last evaluation, the mean of the last five,
and the frames at which episode 2 first reaches each threshold (``never`` if it does not). The
thresholds' default ends at 10.338, on-policy variBAD's episode 2 after 1.9·10⁷ frames (mean of 3
seeds). ``--png``: episodes 1 and 2 against frames, every run, beside the exact Bayes-optimal values.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from brl_envs.domains import varibad_gridworld  # noqa: E402
from brl_recipes.varibad.references import reference_values  # noqa: E402

EPISODES = 4


def read(run_dir: Path, name: str) -> list[dict]:
    """The evaluation rows (frames, episode_1..4, belief_error where logged) of a run directory."""
    table = run_dir / name
    if table.exists():
        with open(table) as f:
            return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]
    found = sorted(run_dir.glob("scalars/online/eval/episode_1.csv"))
    if not found:
        raise SystemExit(f"{run_dir}: no {name} and no scalars/online/eval (not a run directory?)")
    cols = {e: [line.split(",") for line in (found[0].parent / f"episode_{e}.csv").read_text().split()]
            for e in range(1, EPISODES + 1)}
    err = found[0].parent / "belief_error.csv"  # online.belief=vae on the gridworld
    if err.exists():
        cols["belief_error"] = [line.split(",") for line in err.read_text().split()]
    n = min(len(c) for c in cols.values())
    return [{"frames": float(cols[1][i][0]), **{k if k == "belief_error" else f"episode_{k}": float(cols[k][i][1])
                                                for k in cols}} for i in range(n)]


def seed(run_dir: Path) -> str:
    """The run's seed, from its ``.hydra/config.yaml`` snapshot ("?" without one)."""
    snap = run_dir / ".hydra" / "config.yaml"
    lines = snap.read_text().splitlines() if snap.exists() else []
    return next((line.split(":", 1)[1].strip() for line in lines if line.startswith("seed:")), "?")


def returns(row: dict) -> str:
    return " / ".join(f"{row[f'episode_{e}']:.3f}" for e in range(1, EPISODES + 1))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--onpolicy", nargs="*", type=Path, default=[])
    p.add_argument("--thresholds", nargs="+", type=float, default=[5.0, 7.0, 9.0, 10.338])
    p.add_argument("--png", type=Path)
    a = p.parse_args()
    runs = [(d, "online BOReL", read(d, "online_eval.csv")) for d in a.runs]
    runs += [(d, "on-policy variBAD", read(d, "eval.csv")) for d in a.onpolicy]
    print(f"# episode 2 first >= {' / '.join(map(str, a.thresholds))} (frames)")
    for d, kind, rows in runs:
        last = rows[-5:]
        mean = {f"episode_{e}": sum(r[f"episode_{e}"] for r in last) / len(last) for e in range(1, EPISODES + 1)}
        hits = []
        for th in a.thresholds:
            hit = next((r["frames"] for r in rows if r["episode_2"] >= th), None)
            hits.append("never" if hit is None else f"{hit:.3g}")
        error = ""
        if "belief_error" in rows[-1]:
            error = (f"; belief error (TV) last {rows[-1]['belief_error']:.3f}, mean of the last 5 "
                     f"{sum(r['belief_error'] for r in last) / len(last):.3f}")
        print(f"{kind}, seed {seed(d)} ({d}): last ({rows[-1]['frames']:.4g} frames) {returns(rows[-1])}; "
              f"mean of the last 5 {returns(mean)}; first: {' / '.join(hits)}{error}")
    if a.png:
        refs = reference_values(varibad_gridworld(), 15, EPISODES, EPISODES)
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        for ax, e in zip(axes, (1, 2), strict=True):
            for d, kind, rows in runs:
                style = "-" if kind == "online BOReL" else "--"
                ax.plot([r["frames"] for r in rows], [r[f"episode_{e}"] for r in rows], style, lw=1,
                        label=f"{kind}, seed {seed(d)}")
            bo = refs.get("bayes_optimal")
            if bo is not None:
                ax.axhline(float(bo[e - 1]), color="k", lw=0.8, ls=":", label="Bayes-optimal (exact)")
            ax.set_title(f"episode {e}")
            ax.set_xlabel("environment frames")
        axes[0].set_ylabel("return")
        axes[1].legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        a.png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(a.png, dpi=110)
        print(f"wrote {a.png}")


if __name__ == "__main__":
    main()
