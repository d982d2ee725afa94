"""The PEARL recipe: tiny end-to-end runs on each family, its collection, and its refusals."""
from __future__ import annotations

import csv

import pytest
import torch

from brl_recipes.cli import load_config, main
from brl_recipes.pearl import pearl
from brl_recipes.varibad.utils import load_checkpoint
from brl_torchrl.data import MultiTaskReplayBuffer

TINY = ["network.layers=[16,16]", "network.encoder_layers=[16]", "algo.updates_per_iteration=3",
        "algo.meta_batch=4", "algo.batch_size=8", "algo.context_batch=8", "eval.interval=1",
        "logger.backend=none", "progress=false"]


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("env, extra, episodes, pearl_episodes", [
    ("point_robot", ["algo.total_frames=2400", "algo.initial_steps=20", "algo.posterior_steps=20",
                     "algo.prior_steps=20"], 3, 6),
    ("gridworld", ["algo.total_frames=3300", "algo.initial_steps=15"], 4, 4),
    ("cheetah_vel", ["algo.total_frames=400", "env.horizon=10", "env.train_tasks=6", "env.test_tasks=2",
                     "algo.initial_steps=10", "algo.prior_steps=10", "algo.extra_rl_steps=10"], 2, 3),
])
def test_tiny_runs_write_both_protocols(tmp_path, env, extra, episodes, pearl_episodes):
    cfg = load_config("pearl", [f"env={env}", *TINY, *extra, f"output_dir={tmp_path}", "plot=true"])
    out = pearl.run(cfg)
    rows = _rows(out["out_dir"] / "eval.csv")
    assert len(rows) >= 2 and int(rows[-1]["frames"]) >= cfg.algo.total_frames
    assert [k for k in rows[0] if k.startswith("episode_")] == [f"episode_{e + 1}" for e in range(episodes)]
    assert sum(k.startswith("pearl_episode_") for k in rows[0]) == pearl_episodes
    H = cfg.env.horizon
    low, high = {"point_robot": (0.0, H), "gridworld": (-0.1 * H, H), "cheetah_vel": (-float("inf"), 0.0)}[env]
    for row in rows:
        values = [float(v) for k, v in row.items() if "episode_" in k]
        assert all(low - 1e-4 <= v <= high + 1e-4 for v in values), row
    assert (out["out_dir"] / "curves.png").stat().st_size > 0 and (out["out_dir"] / "weights.pt").exists()
    saved = load_checkpoint(out["out_dir"] / "weights.pt")
    fresh = pearl.make_agent(cfg, pearl.env_info(cfg), "cpu")
    fresh.loss.load_state_dict(saved["loss"])  # strict: a fresh agent has every key of a trained one
    torch.testing.assert_close(fresh.encoder.state_dict(), saved["encoder"])
    if env == "gridworld":  # exact references beside the curves
        assert out["references"]["bayes_optimal"][0] == pytest.approx(4.0, abs=1e-6)


def test_collection_keeps_z_fixed_and_stores_the_critic_reward():
    cfg = load_config("pearl", ["env=point_robot", *TINY])
    info = pearl.env_info(cfg)
    train, test = pearl.task_lists(cfg)
    assert train.shape == (80, 2) and test.shape == (20, 2)
    assert not (train.unsqueeze(1) == test.unsqueeze(0)).all(-1).any()  # disjoint goal lists
    agent = pearl.make_agent(cfg, info, "cpu")
    col = pearl.Collector(cfg, agent, train, "cpu")
    ids = torch.tensor([3, 7])
    z = torch.randn(2, cfg.network.latent_dim)
    (roll,) = col.trajectories(ids, 20, lambda _: z)
    assert roll.batch_size == (2, 20) and col.frames == 40
    goals = train[ids]
    # the stored rewards are those of the tasks the rollouts ran on: sparse (context) and dense (critic)
    dense = -(roll["next", "observation"] - goals.unsqueeze(1)).norm(dim=-1, keepdim=True)
    torch.testing.assert_close(roll["next", "dense_reward"], dense)
    ctx = MultiTaskReplayBuffer(80, 100)
    ctx.extend(ids, roll)
    drawn = pearl.posterior_z(agent, ctx, 8)(ids)
    assert drawn.shape == (2, cfg.network.latent_dim) and torch.isfinite(drawn).all()
    col.close()


@pytest.mark.parametrize(("overrides", "message"), [
    (["algo.meta_batch=100"], "algo.meta_batch=100: larger than the 80 training tasks"),
    (["env=cheetah_vel", "env.train_tasks=4"], "algo.meta_batch=16: larger than the 4 training tasks"),
    (["network.latent_dim=0"], "network.latent_dim=0"),
    (["algo.context_batch=0"], "algo.context_batch=0"),
    (["env=cheetah_vel", "env.test_tasks=null"], "env.train_tasks / env.test_tasks"),
    (["env=cheetah_vel", "algo.critic_reward=dense_reward"], "only the point robot has a dense reward"),
    (["eval.prior_episodes=7"], "eval.prior_episodes=7 must be <= eval.pearl_episodes=6"),
    (["algo.prior_steps=0"], "algo.prior_steps=0"),  # the posterior steps would read a cleared context
    (["algo.initial_steps=0"], "algo.initial_steps=0"),  # the meta-batch would draw tasks with no data
    (["env=cheetah_vel", "env.reward=dense"], "env.reward=dense: only the point robot has a dense reward"),
    (["env.name=chain"], "env.name='chain': must be one of"),
    (["env=cheetah_vel", "env.name=ant_dir"], "env.name='ant_dir': its episodes end early"),
    # options that were accepted and changed nothing
    (["env.train_tasks=5"], "env.train_tasks=5: env.name='point_robot' (variant pearl) has its own task list"),
    (["env=gridworld", "env.test_tasks=3"], "env.test_tasks=3: env.name='gridworld' has its own task list"),
    (["algo.total_frames=30"], "algo.total_frames=30: the initial collection alone takes 16000 frames"),
])
def test_bad_pearl_config_is_refused_before_anything_is_written(tmp_path, capsys, overrides, message):
    out = tmp_path / "out"
    assert main(["run", "pearl", *overrides, f"output_dir={out}", "logger.backend=none"]) == 2
    err = capsys.readouterr().err
    assert message in err, err
    assert not out.exists()


def test_an_unbounded_continuous_action_space_is_refused():
    from torchrl.data import Unbounded

    from brl_recipes.varibad.tasks import EnvInfo

    cfg = load_config("pearl", ["env=point_robot", *TINY])
    info = EnvInfo(2, 2, False, 2, None, Unbounded(shape=(2,)))
    with pytest.raises(ValueError, match="bounded action space"):
        pearl.make_agent(cfg, info, "cpu")


def test_the_guide_example_runs(capsys):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "pearl.md").read_text(encoding="utf-8")
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "PEARLLoss(" in b]
    exec(compile(block, "docs/pearl.md", "exec"), {"__name__": "docs_example"})
    assert "tensor([" in capsys.readouterr().out
