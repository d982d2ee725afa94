"""Diagnostic benchmarks whose figures the docs quote: they must agree with the recipe's exact evaluation."""
import re
import runpy
import sys
from pathlib import Path

import pytest

from brl_recipes.cli import load_config
from brl_recipes.varibad.varibad import run

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_varibad_episode2_returns_equal_the_recipes_final_evaluation(tmp_path, monkeypatch, capsys):
    # the final evaluation runs every goal equally often; the benchmark draws random goals, and its
    # per-episode returns must still be the exact mean over the goals, not the draws' noisy mean
    cfg = load_config("varibad", ["env=gridworld3", "logger.backend=none", "progress=false", "plot=false",
                                  "env.num_envs=32", "eval.final_trials=200", "collector.total_frames=1.5e4",
                                  "eval.interval=1000", f"output_dir={tmp_path}"])
    out = run(cfg)
    final = out["history"][-1]
    ckpt = out["out_dir"] / "checkpoint.pt"
    # 150 draws of 8 goals: the counts differ from goal to goal by far more than the rounding below
    monkeypatch.setattr(sys, "argv", ["varibad_episode2.py", str(ckpt), "--trials", "150", "--seed", "3"])
    runpy.run_path(str(BENCHMARKS / "varibad_episode2.py"), run_name="__main__")
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "per-episode returns" in ln)
    returns = [float(x) for x in re.findall(r"-?\d+\.\d{3}", line.split("returns", 1)[1])]
    assert returns == pytest.approx([final["episode_1"], final["episode_2"]], abs=1.5e-3), (line, final)


def test_the_single_run_reference_agent_plans_on_chain_exactly():
    """benchmarks/psrl_reference.py is the speed bar's reference: its Chain is the library's, and both of its
    solvers give Chain's exact value V*(0) = 61.3795 at γ 0.95 on the true model."""
    import numpy as np

    from brl_envs.domains import chain

    ref = runpy.run_path(str(BENCHMARKS / "psrl_reference.py"))
    P, R = ref["chain_model"]()
    mdp = chain().true_mdp()
    dense = np.zeros_like(P)
    succ, probs = mdp.successors.numpy(), mdp.probs.numpy()
    for s in range(5):
        for a in range(2):
            for k in range(succ.shape[-1]):
                dense[s, a, succ[s, a, k]] += probs[s, a, k]
    np.testing.assert_allclose(P, dense, atol=1e-12)
    rbar = (P * R).sum(-1)
    for method in (0, 1):
        v, q = np.zeros(5), np.empty((5, 2))
        ref["_solve"](P, rbar, v, q, method, np.empty(5, dtype=np.int64), np.empty((5, 5)), np.empty(5))
        assert v[0] == pytest.approx(61.3795, abs=1e-3 if method == 0 else 1e-4)
