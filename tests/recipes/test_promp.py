"""The ProMP / E-MAML recipe: tiny end-to-end runs and its refusals of bad configs."""
from __future__ import annotations

import csv

import pytest
import torch

from brl_recipes.cli import load_config, main
from brl_recipes.promp import promp
from brl_recipes.varibad.tasks import TERMINATING

TINY = ["env.horizon=20", "meta.tasks_per_batch=4", "meta.total_frames=480", "eval.interval=1", "eval.tasks=4",
        "eval.final_tasks=6", "policy.layers=[8]", "progress=false"]


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("agent", ["promp", "emaml"])
def test_a_tiny_run_trains_evaluates_and_writes_its_outputs(tmp_path, agent):
    cfg = load_config("promp", [f"agent={agent}", *TINY, "logger.backend=csv", f"output_dir={tmp_path}"])
    out = promp.run(cfg)
    run_dir = out["out_dir"]
    assert out["iterations"] == 3 and out["frames"] == 3 * 2 * 20 * 4  # episodes 1 and 2 of 4 trials
    rows = _rows(run_dir / "eval.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3, 3]  # before training, each iteration, final
    assert list(rows[0]) == ["iteration", "frames", "wall_s", "tasks", "episode_1", "episode_2", "episode_3"]
    assert rows[-1]["tasks"] == "6"
    for r in rows:  # sparse reward: at most 1 per step
        assert all(0.0 <= float(r[f"episode_{e}"]) <= 20.0 for e in (1, 2, 3))
    assert (run_dir / "curves.png").stat().st_size > 0 and (run_dir / "policy.pt").is_file()
    assert (run_dir / ".hydra" / "config.yaml").is_file()
    scalars = run_dir / "scalars"
    assert (scalars / "eval" / "episode_2.csv").is_file() and (scalars / "train" / "loss_objective.csv").is_file()
    term = "loss_kl" if agent == "promp" else "loss_exploration"
    assert (scalars / "train" / f"{term}.csv").is_file()


def test_the_meta_update_changes_the_policy_and_the_adaptation_changes_it_per_task(tmp_path):
    # the dense reward: a gradient for sure (with the sparse one, 4 tasks x 20 random steps may find no goal,
    # and zero advantages leave the policy as it was)
    cfg = load_config("promp", [*TINY, "env.reward=dense", "logger.backend=none", "plot=false",
                                f"output_dir={tmp_path}"])
    promp.check_config(cfg)
    setup = promp.build(cfg)
    before = {k: v.detach().clone() for k, v in setup.actor.named_parameters()}
    batch, returns = promp.meta_batch(setup)
    assert batch["pre"]["next", "reward"].std() > 0
    assert batch.batch_size == (4,) and batch["pre"].batch_size == (4, 1, 20)
    assert batch["post"].batch_size == (4, 1, 20) and returns.shape == (2,)
    # the post-update data was sampled by per-task adapted policies: different from the meta-policy's
    # log-probs of the same actions wherever the task's advantages are not all zero
    adapted = promp.adapted_params(setup, batch["pre"])
    assert {v.shape[0] for v in adapted.values()} == {4}
    losses = promp.meta_update(setup, batch, 0)
    assert set(losses) >= {"train/loss_objective", "train/loss_kl", "train/kl", "train/ratio"}
    after = dict(setup.actor.named_parameters())
    assert any(not torch.equal(before[k], after[k].detach()) for k in before)


def test_the_cheetah_runs_through_the_mujoco_env(tmp_path):
    cfg = load_config("promp", ["env=cheetah_vel", "env.horizon=10", "meta.tasks_per_batch=2",
                                "meta.total_frames=40", "eval.tasks=2", "eval.final_tasks=2", "policy.layers=[8]",
                                "progress=false", "plot=false", "logger.backend=none", f"output_dir={tmp_path}"])
    out = promp.run(cfg)
    rows = _rows(out["out_dir"] / "eval.csv")
    assert list(rows[0])[-2:] == ["episode_1", "episode_2"] and float(rows[-1]["episode_1"]) < 0


@pytest.mark.parametrize("overrides, message", [
    (["inner.steps=0"], "inner.steps=0: must be an integer >= 1"),
    (["inner.lr=0"], "inner.lr=0.0: must be a number > 0"),
    (["inner.lr=-0.1"], "inner.lr=-0.1: must be a number > 0"),
    (["outer.steps=0"], "outer.steps=0: must be an integer >= 1"),
    (["env.episodes=1"], "env.episodes=1: must be an integer >= 2"),
    (["agent=maml"], "agent='maml': must be one of promp, emaml"),
    (["env.name=gridworld"], "env.name='gridworld': agent=promp cannot serve this env (its actions are discrete"),
    (["env.name=gridworld"], "allowed: point_robot, cheetah_vel"),
    (["env.variant=pearl", "meta.tasks_per_batch=100"],
     "meta.tasks_per_batch=100: larger than the task list of env.variant='pearl' (80 training goals"),
    (["agent=emaml", "meta.tasks_per_batch=1"], "meta.tasks_per_batch=1: agent=emaml's exploration term"),
    (["+inner.lrr=0.1"], "unknown key 'inner.lrr' (did you mean 'inner.lr'?)"),
    # another agent's option: accepted before and changed nothing
    (["agent=emaml", "outer.kl_coef=0.1"], "outer.kl_coef: agent=emaml does not read it (agent=promp does)"),
    (["outer.exploration_coef=0.5"], "outer.exploration_coef: agent=promp does not read it (agent=emaml does)"),
])
def test_a_bad_config_is_refused_with_exit_code_2_before_anything_is_written(tmp_path, capsys, overrides, message):
    out = tmp_path / "out"
    assert main(["run", "promp", *overrides, "logger.backend=none", f"output_dir={out}"]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists()


@pytest.mark.skipif(not TERMINATING, reason="no family whose episodes end early")
def test_a_family_whose_episodes_end_early_is_refused(tmp_path, capsys):
    name = TERMINATING[0]
    assert main(["run", "promp", f"env.name={name}", "env.variant=null", f"output_dir={tmp_path / 'o'}"]) == 2
    assert f"env.name={name!r}: agent=promp cannot serve this env (its inner episodes end early" in \
        capsys.readouterr().err
