"""PEARL against the on-policy meta-RL agents at equal frames: the frames each needs, and the curves.

    .venv/bin/python benchmarks/pearl_summary.py PEARL_RUN_DIR --baselines RUN_DIR [RUN_DIR ...] \
        [--png docs/img/pearl/cheetah_vel_frames.png]

``PEARL_RUN_DIR`` is a run directory of ``brl run pearl`` (its ``eval.csv``: the per-episode protocol's
``episode_k`` columns); each baseline one of ``brl run varibad`` / ``brl run rl2`` on the same env (its
``eval.csv``; the agent from ``.hydra/config.yaml``). For every baseline and episode ``k`` it prints the
baseline's final return and frames, the first PEARL evaluation at or above that return, and the ratio of
the two frame counts (how many times fewer frames PEARL needed), or that PEARL never reached it.
"""
from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def read_curve(run: Path) -> tuple[list[int], dict[int, list[float]]]:
    with open(run / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    frames = [int(float(r["frames"])) for r in rows]
    episodes = sorted(int(m.group(1)) for k in rows[0] if (m := re.fullmatch(r"episode_(\d+)", k)))
    return frames, {e: [float(r[f"episode_{e}"]) for r in rows] for e in episodes}


def agent_of(run: Path) -> str:
    text = (run / ".hydra" / "config.yaml").read_text() if (run / ".hydra" / "config.yaml").exists() else ""
    m = re.search(r"^agent: (\S+)", text, re.M)
    if m:
        return {"rl2": "RL²", "varibad": "variBAD"}.get(m.group(1), m.group(1))
    return "RL²" if "rl2" in run.name else "PEARL" if "pearl" in run.name else run.name


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("pearl", type=Path)
    parser.add_argument("--baselines", type=Path, nargs="+", default=[])
    parser.add_argument("--png", type=Path)
    parser.add_argument("--title", default="")
    args = parser.parse_args()
    pf, pc = read_curve(args.pearl)
    print(f"PEARL ({args.pearl.name}): final at {pf[-1]:.3g} frames: "
          + " / ".join(f"{v[-1]:.1f}" for v in pc.values()))
    print("| baseline | episode | its final return | its frames | PEARL reaches it at | fewer frames |")
    print("|---|---|---|---|---|---|")
    curves = [("PEARL", pf, pc)]
    for run in args.baselines:
        bf, bc = read_curve(run)
        name = agent_of(run)
        curves.append((name, bf, bc))
        for e, values in bc.items():
            if e not in pc:
                continue
            target = values[-1]
            hit = next((f for f, v in zip(pf, pc[e], strict=True) if v >= target), None)
            where = f"{hit:.3g}" if hit else f"not reached by {pf[-1]:.3g}"
            ratio = f"{bf[-1] / hit:.1f}×" if hit else "—"
            print(f"| {name} | {e} | {target:.1f} | {bf[-1]:.3g} | {where} | {ratio} |")
    if args.png:
        fig, ax = plt.subplots(figsize=(7.5, 5.0))
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for i, (name, frames, c) in enumerate(curves):
            for e, values in c.items():
                ax.plot(frames, values, color=colors[i % len(colors)], linestyle="-" if e == 1 else "--",
                        marker="o" if name == "PEARL" else None, markersize=3, label=f"{name}, episode {e}")
        ax.set_xscale("log")
        ax.set_xlabel("environment frames")
        ax.set_ylabel("return (per-episode evaluation)")
        ax.set_title(args.title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        args.png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.png, dpi=110, bbox_inches="tight")
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
