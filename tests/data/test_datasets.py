"""BOReL's data layer: trial datasets on disk (round trip, atomic and resumable writing, clear errors on
bad files) and the reward / state relabelling transforms (relabelled rewards equal ``step()``'s; the
relabelled posterior equals the online :class:`VAEBelief`'s)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import step_mdp

from brl_envs import MujocoMetaEnv, PointRobotEnv, TabularBAMDPEnv
from brl_envs.domains import varibad_gridworld
from brl_torchrl.beliefs import VAEBelief
from brl_torchrl.data import (DatasetWriter, RewardRelabel, StateRelabel, env_metadata, goal_reward_function,
                              load_dataset, relabel_states)
from brl_torchrl.data import datasets as dsmod
from brl_torchrl.modules import TrajectoryEncoder

ROOT = Path(__file__).resolve().parents[2]
H, K = 12, 2  # a short BOReL point robot: 2 episodes of 12 steps (the goal is reachable)
GOALS = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])


def _point_env(n, seed, start="uniform", reward="sparse"):
    return PointRobotEnv(num_envs=n, variant="borel", horizon=H, start=start, reward=reward, seed=seed)


def _to_goal_policy(goal, noise, gen):
    """Heads for ``goal`` with Gaussian noise: sparse rewards do occur."""
    def policy(td):
        s = td["observation"]
        a = ((goal - s) / 0.1).clamp(-1, 1) + noise * torch.randn(s.shape, generator=gen)
        return td.set("action", a.clamp(-1, 1))
    return policy


def collect_point(goal, n, seed, start="uniform", reward="sparse", env=None):
    """``n`` whole trials of the point robot on ``goal``, deterministic in ``seed``."""
    env = env or _point_env(n, seed, start, reward)
    td = env.reset()
    env.set_tasks(goal.expand(n, 2))
    gen = torch.Generator().manual_seed(seed)
    return env.rollout(H * K, _to_goal_policy(goal, 0.7, gen), auto_reset=False, tensordict=td)


def write_point_dataset(path, n=4, chunks=2, start="uniform", reward="sparse"):
    env = _point_env(1, 0, start, reward)
    w = DatasetWriter(path, env_metadata(env), {"name": "to-goal", "noise": 0.7})
    data = {}
    for k, goal in enumerate(GOALS):
        parts = [collect_point(goal, n, seed=100 * k + c, start=start, reward=reward) for c in range(chunks)]
        for p in parts:
            w.add_trials(k, goal, p)
        data[k] = torch.cat(parts)
    return w.finalize(), data


# ------------------------------------------------------------------ round trip
def test_round_trip_identical_tensors_and_manifest(tmp_path):
    ds, data = write_point_dataset(tmp_path / "ds")
    ds = load_dataset(tmp_path / "ds", expect_env=_point_env(1, 0))
    assert ds.task_ids == [0, 1, 2] and ds.num_trials == 24 and ds.trial_length == H * K
    assert ds.num_transitions == 24 * H * K
    for k, want in data.items():
        got = ds.trials(k)
        assert set(got.keys(True, True)) == set(want.keys(True, True)) | {"task", "task_id"}
        for key in want.keys(True, True):
            assert got[key].dtype == want[key].dtype and torch.equal(got[key], want[key]), key
        assert torch.equal(got["task"], GOALS[k].expand(8, H * K, 2))
        assert bool((got["task_id"] == k).all())
        assert torch.equal(ds.task_parameters(k), GOALS[k])
    m = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert m["format"] == "brl-trial-dataset" and m["version"] == 1
    assert m["env"]["id"] == "PointRobotEnv" and m["env"]["variant"] == "borel" and m["env"]["horizon"] == H
    assert m["env"]["settings"]["start"] == "uniform"
    assert m["agent"] == {"name": "to-goal", "noise": 0.7}
    assert [t["trials"] for t in m["tasks"]] == [8, 8, 8] and m["tasks"][1]["offset"] == 8
    assert set(m["versions"]) == {"brl_torchrl", "torch", "torchrl", "tensordict"}
    files = {p.relative_to(tmp_path / "ds").as_posix() for p in (tmp_path / "ds").rglob("*") if p.is_file()}
    assert files == set(m["files"]) | {"manifest.json"}  # no chunks or journal left behind
    assert not (tmp_path / "ds.partial").exists()
    # a TorchRL replay buffer of whole trials; writes to a loaded dataset never reach the files
    rb = ds.replay_buffer(5)
    assert rb.sample().batch_size == (5, H * K)
    ds.data["observation"].view(-1)[:3] = 1e6
    assert torch.equal(load_dataset(tmp_path / "ds").trials(0)["observation"], data[0]["observation"])


# ------------------------------------------------------------------ resume
def test_add_trials_is_idempotent_with_first_trial_and_refuses_gaps(tmp_path):
    a, b = collect_point(GOALS[0], 3, 1), collect_point(GOALS[0], 3, 2)
    w = DatasetWriter(tmp_path / "ds", env_metadata(_point_env(1, 0)), {"name": "x"})
    w.add_trials(0, GOALS[0], a, first_trial=0)
    w.add_trials(0, GOALS[0], a, first_trial=0)          # replayed: skipped
    w.add_trials(0, GOALS[0], torch.cat([a[2:], b]), first_trial=2)  # overlaps by one trial
    assert w.num_trials(0) == 6
    with pytest.raises(ValueError, match="gap"):
        w.add_trials(0, GOALS[0], a, first_trial=9)
    for bad in (-2, 1.5, True):
        with pytest.raises(ValueError, match=f"first_trial must be an integer >= 0, got {bad!r}"):
            w.add_trials(0, GOALS[0], a, first_trial=bad)
    assert w.num_trials(0) == 6
    ds = w.finalize()
    assert torch.equal(ds.trials(0)["action"], torch.cat([a, b])["action"])


def test_crash_between_chunk_and_commit_then_resume_equals_uninterrupted(tmp_path, monkeypatch):
    batches = [collect_point(GOALS[k % 3], 2, seed=k) for k in range(6)]
    meta, agent = env_metadata(_point_env(1, 0)), {"name": "x"}

    def run(writer):
        for i, b in enumerate(batches):
            task = i % 3
            writer.add_trials(task, GOALS[task], b, first_trial=2 * (i // 3))
        return writer.finalize()

    clean = run(DatasetWriter(tmp_path / "clean", meta, agent))
    real = dsmod._write_json
    calls = {"n": 0}

    def crash(path, data):
        calls["n"] += 1
        if calls["n"] == 5:  # the 4th chunk is on disk, not yet committed
            raise KeyboardInterrupt("killed")
        return real(path, data)

    monkeypatch.setattr(dsmod, "_write_json", crash)
    w = DatasetWriter(tmp_path / "ds", meta, agent)
    with pytest.raises(KeyboardInterrupt):
        run(w)
    monkeypatch.setattr(dsmod, "_write_json", real)
    with pytest.raises(ValueError, match="not finalized"):
        load_dataset(tmp_path / "ds")
    with pytest.raises(ValueError, match="resume=True"):
        DatasetWriter(tmp_path / "ds", meta, agent)
    with pytest.raises(ValueError, match=r"journal field agent differs .*\['name'\]"):
        DatasetWriter(tmp_path / "ds", meta, {"name": "other"}, resume=True)
    w = DatasetWriter(tmp_path / "ds", meta, agent, resume=True)
    assert w.progress() == {0: 2, 1: 2, 2: 2}
    got = run(w)
    for key in clean.data.keys(True, True):
        assert torch.equal(got.data[key], clean.data[key]), key
    assert [t["trials"] for t in got.manifest["tasks"]] == [4, 4, 4]


def synthetic_trials(task_id, c, n=2, T=H * K):
    """``n`` whole trials for task ``task_id``'s ``c``-th batch, deterministic in ``(task_id, c)``."""
    g = torch.Generator().manual_seed(1000 * task_id + c)
    done = torch.zeros(n, T, 1, dtype=torch.bool)
    done[:, -1] = True
    return TensorDict({"observation": torch.randn(n, T, 2, generator=g),
                       "action": torch.rand(n, T, 2, generator=g),
                       "episode": torch.randint(K, (n, T), generator=g),
                       "next": {"observation": torch.randn(n, T, 2, generator=g),
                                "reward": torch.randn(n, T, 1, generator=g), "done": done}}, batch_size=[n, T])


def collect_loop(writer):
    """A collection loop that resumes where each task stopped (``num_trials``)."""
    for k in range(3):
        for c in range(writer.num_trials(k) // 2, 3):
            writer.add_trials(k, GOALS[k], synthetic_trials(k, c), first_trial=2 * c)
    return writer.finalize()


# the killed collection runs in a fresh process that imports only brl_torchrl.data (fast)
_KILL_SCRIPT = textwrap.dedent("""
    import os, sys, torch
    from tensordict import TensorDict
    from brl_torchrl.data import DatasetWriter
    from brl_torchrl.data import datasets as dsmod
    H, K = {H}, {K}
    GOALS = torch.tensor({goals})
    {source}
    real, n = dsmod._files_of, [0]
    def files_of(*a):
        n[0] += 1
        if n[0] == int(sys.argv[2]):
            os._exit(9)  # killed while a chunk's files are written, before its rename
        return real(*a)
    dsmod._files_of = files_of
    collect_loop(DatasetWriter(sys.argv[1], {meta!r}, {{"name": "x"}}, resume=True))
""")

META = {"id": "toy", "horizon": H, "episodes_per_trial": K}


def test_killed_process_resumes_exactly(tmp_path):
    import inspect

    source = inspect.getsource(synthetic_trials) + "\n" + inspect.getsource(collect_loop)
    script = tmp_path / "collect.py"
    script.write_text(_KILL_SCRIPT.format(H=H, K=K, goals=GOALS.tolist(), meta=META,
                                          source=source))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    killed = subprocess.run([sys.executable, str(script), str(tmp_path / "ds"), "5"], env=env, cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    assert killed.returncode == 9, killed.stderr
    assert not (tmp_path / "ds").exists() and (tmp_path / "ds.partial").is_dir()
    assert any(p.name.startswith(".chunk-tmp") for p in (tmp_path / "ds.partial").iterdir())
    w = DatasetWriter(tmp_path / "ds", META, {"name": "x"}, resume=True)
    assert w.progress() == {0: 6, 1: 2}  # 4 chunks committed; the 5th was half written
    got = collect_loop(w)
    want = collect_loop(DatasetWriter(tmp_path / "clean", META, {"name": "x"}))
    assert got.num_trials == want.num_trials == 18
    for key in want.data.keys(True, True):
        assert torch.equal(got.data[key], want.data[key]), key


def test_crash_during_finalize_then_resume(tmp_path, monkeypatch):
    meta, agent = env_metadata(_point_env(1, 0)), {"name": "x"}
    a = collect_point(GOALS[0], 3, 0)
    w = DatasetWriter(tmp_path / "ds", meta, agent)
    w.add_trials(0, GOALS[0], a)
    real = dsmod._files_of
    monkeypatch.setattr(dsmod, "_files_of", lambda *args: (_ for _ in ()).throw(OSError("disk full")))
    with pytest.raises(OSError):
        w.finalize()  # crashed while consolidating
    monkeypatch.setattr(dsmod, "_files_of", real)
    real_replace = os.replace

    def no_rename(src, dst):
        if Path(src).name == "ds.partial":
            raise KeyboardInterrupt("killed before the rename")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", no_rename)
    with pytest.raises(KeyboardInterrupt):
        DatasetWriter(tmp_path / "ds", meta, agent, resume=True).finalize()
    monkeypatch.setattr(os, "replace", real_replace)
    assert not (tmp_path / "ds").exists()
    ds = DatasetWriter(tmp_path / "ds", meta, agent, resume=True).finalize()
    assert torch.equal(ds.trials(0)["action"], a["action"])


# ------------------------------------------------------------------ bad input
@pytest.fixture()
def dataset_dir(tmp_path):
    write_point_dataset(tmp_path / "ds", n=2, chunks=1)
    return tmp_path / "ds"


def test_corrupt_file_is_a_checksum_mismatch(dataset_dir):
    f = dataset_dir / "trials" / "next" / "reward.memmap"
    raw = bytearray(f.read_bytes())
    raw[5] ^= 0xFF
    f.write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=r"checksum mismatch in file .*next/reward\.memmap"):
        load_dataset(dataset_dir)
    load_dataset(dataset_dir, verify=False)  # sizes still fit: only the checksum sees it


def test_truncated_file_and_missing_file(dataset_dir):
    f = dataset_dir / "trials" / "observation.memmap"
    f.write_bytes(f.read_bytes()[:-8])
    for verify in (True, False):
        with pytest.raises(ValueError, match=r"observation\.memmap.* bytes, the manifest says .*truncated"):
            load_dataset(dataset_dir, verify=verify)
    f.unlink()
    with pytest.raises(ValueError, match=r"observation\.memmap.* is missing"):
        load_dataset(dataset_dir)


def test_bad_manifest(dataset_dir):
    m = dataset_dir / "manifest.json"
    good = m.read_text()
    m.write_text(good[: len(good) // 2])
    with pytest.raises(ValueError, match=r"manifest\.json.* not valid JSON"):
        load_dataset(dataset_dir)
    data = json.loads(good)
    m.write_text(json.dumps({**data, "version": 99}))
    with pytest.raises(ValueError, match=r"manifest .*manifest\.json.*field version is 99"):
        load_dataset(dataset_dir)
    m.write_text(json.dumps({k: v for k, v in data.items() if k != "schema"}))
    with pytest.raises(ValueError, match="field schema is missing"):
        load_dataset(dataset_dir)
    # an edited task entry would select another task's rows
    tasks = [dict(e) for e in data["tasks"]]
    tasks[1]["offset"] += 1
    m.write_text(json.dumps({**data, "tasks": tasks}))
    with pytest.raises(ValueError, match=r"field tasks\[1\]\.offset is 3, expected 2"):
        load_dataset(dataset_dir)
    tasks = [dict(e) for e in data["tasks"]]
    del tasks[2]["trials"]
    m.write_text(json.dumps({**data, "tasks": tasks}))
    with pytest.raises(ValueError, match=r"field tasks\[2\]\.trials is missing"):
        load_dataset(dataset_dir)
    tasks = [dict(e) for e in data["tasks"]]
    tasks[2]["id"] = tasks[0]["id"]
    m.write_text(json.dumps({**data, "tasks": tasks}))
    with pytest.raises(ValueError, match=r"field tasks\[2\]\.id 0 appears twice"):
        load_dataset(dataset_dir)
    # another task's parameters in an entry: its rows hold other parameters (relabelling would use them)
    tasks = [dict(e) for e in data["tasks"]]
    tasks[0]["task"] = tasks[1]["task"]
    m.write_text(json.dumps({**data, "tasks": tasks}))
    with pytest.raises(ValueError, match=r"field tasks\[0\]\.task .* differs from the 'task' of its rows"):
        load_dataset(dataset_dir)
    tasks = [dict(e) for e in data["tasks"]]
    tasks[0]["id"], tasks[1]["id"] = tasks[1]["id"], tasks[0]["id"]
    m.write_text(json.dumps({**data, "tasks": tasks}))
    with pytest.raises(ValueError, match=r"field tasks\[0\]\.id .* differs from the 'task_id' of its rows"):
        load_dataset(dataset_dir)
    m.write_text(good)
    load_dataset(dataset_dir)


def test_wrong_env_or_prior_in_manifest(dataset_dir):
    with pytest.raises(ValueError, match=r"manifest\.json.*field env\.id is 'PointRobotEnv', "
                                         r"expected 'HalfCheetah'"):
        load_dataset(dataset_dir, expect_env={"id": "HalfCheetah"})
    with pytest.raises(ValueError, match=r"field env\.variant is 'borel', expected 'varibad'"):
        load_dataset(dataset_dir, expect_env=PointRobotEnv(variant="varibad", horizon=H))
    with pytest.raises(ValueError, match=r"field env\.horizon is 12, expected 60"):
        load_dataset(dataset_dir, expect_env=PointRobotEnv(variant="borel"))
    grid = TabularBAMDPEnv(varibad_gridworld(), episodes_per_trial=K, horizon=H, tasks="prior")
    with pytest.raises(ValueError, match=r"field env\.id"):
        load_dataset(dataset_dir, expect_env=grid)
    with pytest.raises(ValueError, match=r"field agent\.name is 'to-goal', expected 'SAC'"):
        load_dataset(dataset_dir, expect_agent={"name": "SAC"})
    # the evaluation env may start elsewhere (the start distribution is not an identity field)
    load_dataset(dataset_dir, expect_env=_point_env(1, 0, start="origin"))
    # the reward the data holds is: relabelling would mix a sparse and a dense reward in one trial
    with pytest.raises(ValueError, match=r"field env\.settings\.reward is 'sparse', expected 'dense'"):
        load_dataset(dataset_dir, expect_env=_point_env(1, 0, reward="dense"))
    with pytest.raises(ValueError, match=r"field env\.settings\.goal_radius is 0\.2, expected 0\.5"):
        load_dataset(dataset_dir, expect_env=PointRobotEnv(variant="borel", horizon=H, goal_radius=0.5))


def test_a_dataset_of_another_task_list_or_model_is_refused(tmp_path):
    # a fixed task list is part of the task distribution: the same number of other goals is another one
    def pearl(goals, n=1):
        return PointRobotEnv(n, variant="pearl", goals=goals, split="all", horizon=H, episodes_per_trial=K)

    goals = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    w = DatasetWriter(tmp_path / "ds", env_metadata(pearl(goals)), {"name": "x"})
    w.add_trials(0, goals[0], collect_point(goals[0], 2, seed=0, env=pearl(goals, 2)), first_trial=0)
    w.finalize()
    load_dataset(tmp_path / "ds", expect_env=pearl(goals.clone()))
    with pytest.raises(ValueError, match=r"field env\.tasks is 'sha256:[0-9a-f]{16}', expected 'sha256:"):
        load_dataset(tmp_path / "ds", expect_env=pearl(goals.flip(0)))
    # MuJoCo: the task list and the model file
    def cheetah(**kw):
        return env_metadata(MujocoMetaEnv("cheetah_vel", 1, **kw))

    high, low = torch.tensor([[2.9], [3.0]]), torch.tensor([[0.1], [0.2]])
    assert cheetah(task_list=high)["tasks"] != cheetah(task_list=low)["tasks"]
    assert "tasks" not in cheetah() and cheetah()["model"].startswith("sha256:")
    assert "tasks" in dsmod.IDENTITY_FIELDS and "model" in dsmod.IDENTITY_FIELDS


def test_writer_refuses_bad_trials(tmp_path):
    w = DatasetWriter(tmp_path / "ds", env_metadata(_point_env(1, 0)), {"name": "x"})
    a = collect_point(GOALS[0], 2, 0)
    with pytest.raises(ValueError, match="24"):
        w.add_trials(0, GOALS[0], a[:, :6])
    cut = a.clone()
    cut["next", "done"][:, 5] = True  # two trials in a row
    with pytest.raises(ValueError, match="whole trials"):
        w.add_trials(0, GOALS[0], cut)
    w.add_trials(0, GOALS[0], a)
    with pytest.raises(ValueError, match=r"\['observation'\] differ"):
        w.add_trials(1, GOALS[1], a.set("observation", a["observation"].double()))
    with pytest.raises(ValueError, match="task 0 was recorded with parameters"):
        w.add_trials(0, GOALS[1], a)
    with pytest.raises(ValueError, match="finite"):
        w.add_trials(1, [float("nan"), 0.0], a)
    w.finalize()
    with pytest.raises(ValueError, match="already exists"):
        DatasetWriter(tmp_path / "ds", env_metadata(_point_env(1, 0)), {"name": "x"})


def test_encoder_that_does_not_fit_is_refused_before_anything_is_written(dataset_dir, tmp_path):
    ds = load_dataset(dataset_dir)
    for enc, field in ((TrajectoryEncoder(3, 2, discrete_actions=False), "encoder.obs_dim is 3"),
                       (TrajectoryEncoder(2, 5, discrete_actions=False), "encoder.action_dim is 5")):
        with pytest.raises(ValueError, match=rf"{field}.*manifest\.json"):
            relabel_states(ds, enc, tmp_path / "out")
        assert not (tmp_path / "out").exists() and not (tmp_path / "out.partial").exists()


# ------------------------------------------------------------------ reward relabelling
@pytest.mark.parametrize("reward", ["sparse", "dense"])
def test_relabelled_rewards_equal_step_for_the_relabelled_task_point_robot(tmp_path, reward):
    ds, _ = write_point_dataset(tmp_path / "ds", n=4, chunks=1, start="origin", reward=reward)
    env = _point_env(1, 0, start="origin", reward=reward)
    rb = ds.replay_buffer(16, transform=RewardRelabel(ds, env.reward_function, seed=1,
                                                      extra_reward_fns={("next", "dense_reward"): lambda *a:
                                                                        env.reward_function(*a, reward="dense")}))
    batch = rb.sample()
    task = batch["task"][:, 0]
    # replay the relabelled first episode's actions from the same start under each trial's own task
    replay = _point_env(16, 0, start="origin", reward=reward)
    td = replay.reset()
    replay.set_tasks(task)
    rewards, finals = [], []
    for t in range(H):
        td = replay.step(td.set("action", batch["action"][:, t]))
        rewards.append(td["next", "reward"])
        finals.append(td["next", "final_observation"])
        td = step_mdp(td)
    rewards, finals = torch.stack(rewards, 1), torch.stack(finals, 1)
    assert torch.allclose(finals, batch["next", "final_observation"][:, :H])  # the same states
    assert torch.equal(rewards, batch["next", "reward"][:, :H])               # step()'s rewards
    # the segment came from other tasks' trials (their goals differ from the trial's own)
    src = ds.data[torch.arange(ds.num_trials)]
    match = (batch["action"][:, None, :H] == src["action"][None, :, :H]).flatten(2).all(-1)
    donors = match.float().argmax(1)
    assert bool(match.any(1).all()) and bool((src["task_id"][donors, 0] != batch["task_id"][:, 0]).all())
    # the rest of the trial is the sampled trial's own, rewards untouched
    own = src[batch["task_id"][:, 0] * 0 + (batch["action"][:, None, H:] == src["action"][None, :, H:])
              .flatten(2).all(-1).float().argmax(1)]
    assert torch.equal(batch["next", "reward"][:, H:], own["next", "reward"][:, H:])
    assert torch.equal(batch["next", "observation"][:, H - 1], batch["observation"][:, H])
    if reward == "sparse":
        assert bool((own["next", "reward"][:, :H] != batch["next", "reward"][:, :H]).any())


def test_reward_relabelling_uniform_starts_matches_reward_function_and_disabled_is_identity(tmp_path):
    ds, _ = write_point_dataset(tmp_path / "ds", n=3, chunks=1)
    env = _point_env(1, 0)
    batch = ds.replay_buffer(12, transform=RewardRelabel(ds, env.reward_function, seed=0)).sample()
    want = env.reward_function(batch["task"], batch["observation"], batch["action"],
                               batch["next", "final_observation"])
    assert torch.equal(batch["next", "reward"], want)
    rb_off = ds.replay_buffer(12, transform=RewardRelabel(ds, env.reward_function, enabled=False))
    torch.manual_seed(0)
    plain = ds.replay_buffer(12).sample()
    torch.manual_seed(0)
    off = rb_off.sample()
    for key in plain.keys(True, True):
        assert torch.equal(off[key], plain[key]), key
    with pytest.raises(ValueError, match="episodes must be"):
        RewardRelabel(ds, env.reward_function, episodes=2)


def _killed_at_commit(n, write):
    """Run ``write`` with the process "killed" (KeyboardInterrupt) at the ``n``-th ``add_trials`` call."""
    real, calls = DatasetWriter.add_trials, {"n": 0}

    def add_then_die(self, *a, **kw):
        calls["n"] += 1
        if calls["n"] == n:
            raise KeyboardInterrupt("killed")
        return real(self, *a, **kw)

    DatasetWriter.add_trials = add_then_die
    try:
        with pytest.raises(KeyboardInterrupt):
            write()
    finally:
        DatasetWriter.add_trials = real


def _grid_dataset(path, trials=6, goals=(6, 12, 24)):
    """Random-action gridworld trials (4 episodes of 15 steps) of ``goals``, one task each."""
    prior = varibad_gridworld()
    env = TabularBAMDPEnv(prior, trials, episodes_per_trial=4, horizon=15, tasks="prior",
                          observation_mode="coords", expose_task=True, seed=0)
    w = DatasetWriter(path, env_metadata(env), {"name": "random"})
    for k, g in enumerate(goals):
        td = env.reset()
        env.set_tasks(prior.task_for_goals(torch.full((trials,), g)))
        torch.manual_seed(k)
        w.add_trials(k, [float(g)], env.rollout(60, auto_reset=False, tensordict=td))
    return w.finalize(), goal_reward_function(prior, "coords")


def test_relabelled_rewards_equal_step_gridworld(tmp_path):
    prior = varibad_gridworld()
    Hg, Kg = 15, 4
    ds, reward_fn = _grid_dataset(tmp_path / "grid")
    batch = ds.replay_buffer(12, transform=RewardRelabel(ds, reward_fn, seed=0)).sample()
    assert RewardRelabel(ds, reward_fn).episodes == 2
    goal = batch["task"][:, 0, 0].long()
    replay = TabularBAMDPEnv(prior, 12, episodes_per_trial=Kg, horizon=Hg, tasks="prior",
                             observation_mode="coords", seed=1)
    td = replay.reset()
    replay.set_tasks(prior.task_for_goals(goal))
    rewards, finals = [], []
    for t in range(2 * Hg):  # episodes 1-2 (two donors), each from the start cell
        td = replay.step(td.set("action", batch["action"][:, t]))
        rewards.append(td["next", "reward"])
        finals.append(td["next", "final_observation"])
        td = step_mdp(td)
    assert torch.equal(torch.stack(finals, 1), batch["next", "final_observation"][:, :2 * Hg])
    assert torch.equal(torch.stack(rewards, 1), batch["next", "reward"][:, :2 * Hg])
    # the state relabelling pass takes index actions; an encoder for another action count is refused
    with pytest.raises(ValueError, match=r"encoder\.action_dim is 4 .*num_actions=5 "
                                         r"\(field env\.num_actions in manifest"):
        relabel_states(ds, TrajectoryEncoder(2, 4), tmp_path / "bamdp")
    out = relabel_states(ds, TrajectoryEncoder(2, 5), tmp_path / "bamdp")
    assert out.data["next", "belief_mean"].shape == (18, 60, 5)
    # the reward function equals step() on the stored (unrelabelled) data too
    raw = ds.data
    assert torch.equal(reward_fn(raw["task"], raw["observation"], raw["action"], raw["next", "final_observation"]),
                       raw["next", "reward"])


def test_state_relabelling_with_reward_relabelled_copies(tmp_path):
    """BOReL's relabelling for the RL data: each task's trials, then two reward-relabelled copies, all
    state-relabelled. The copies' first 2 episodes come from other tasks with this task's rewards
    (equal to the reward function), their last 2 are the originals, their posteriors are the encoder's
    on the stored trial; keep_original=False writes the same copies alone; a killed pass resumes exactly."""
    ds, reward_fn = _grid_dataset(tmp_path / "grid")
    torch.manual_seed(0)
    enc = TrajectoryEncoder(2, 5, latent_dim=3, hidden_size=8)
    plain = relabel_states(ds, enc, tmp_path / "plain", batch_trials=4)
    rr = RewardRelabel(ds, reward_fn, seed=7)
    out = relabel_states(ds, enc, tmp_path / "rr", batch_trials=4, reward_relabel=rr, relabelled_copies=2)
    assert out.manifest["agent"]["state_relabelling"]["reward_relabelling"] == {
        "copies": 2, "keep_original": True, "episodes": 2, "fraction": 1.0, "seed": 7}
    for k in ds.task_ids:
        src, got = ds.trials(k), out.trials(k)
        assert got.batch_size[0] == 18
        assert torch.equal(got[:6]["next", "belief_mean"], plain.trials(k)["next", "belief_mean"])
        copies = got[6:]
        assert torch.equal(copies["observation"][:, 30:], src["observation"].repeat(2, 1, 1)[:, 30:])
        assert torch.equal(copies["next", "reward"][:, 30:], src["next", "reward"].repeat(2, 1, 1)[:, 30:])
        assert not torch.equal(copies["action"][:, :30], src["action"].repeat(2, 1)[:, :30])
        rew = reward_fn(copies["task"], copies["observation"], copies["action"],
                        copies["next", "final_observation"])
        assert torch.equal(rew, copies["next", "reward"])
        ref = StateRelabel(enc)(copies.exclude("belief_mean", "belief_logvar", ("next", "belief_mean"),
                                               ("next", "belief_logvar")).clone())
        assert torch.allclose(ref["next", "belief_mean"], copies["next", "belief_mean"], atol=1e-6)
    def copies_of(seed=7):
        return {"reward_relabel": RewardRelabel(ds, reward_fn, seed=seed), "relabelled_copies": 2}

    alone = relabel_states(ds, enc, tmp_path / "alone", batch_trials=4, keep_original=False, **copies_of())
    assert torch.equal(alone.trials(1)["action"], out.trials(1)["action"][6:])
    _killed_at_commit(8, lambda: relabel_states(ds, enc, tmp_path / "again", batch_trials=4, **copies_of()))
    again = relabel_states(ds, enc, tmp_path / "again", batch_trials=4, resume=True, **copies_of())
    for key in ("action", ("next", "reward"), ("next", "belief_mean")):
        assert torch.equal(again.data[key], out.data[key]), key
    for bad, match in (({"relabelled_copies": 0}, "relabelled_copies"), ({"keep_original": 1}, "keep_original")):
        with pytest.raises(ValueError, match=match):
            relabel_states(ds, enc, tmp_path / "bad", reward_relabel=rr, **bad)
    with pytest.raises(ValueError, match="disabled"):
        relabel_states(ds, enc, tmp_path / "bad", reward_relabel=RewardRelabel(ds, reward_fn, enabled=False))
    assert not (tmp_path / "bad").exists()


# ------------------------------------------------------------------ state relabelling
def test_state_relabelling_pass_equals_online_vae_belief(tmp_path):
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=2, action_dim=2, latent_dim=5, hidden_size=32, action_embedding=4,
                            discrete_actions=False)
    keys = ("vae_hidden", "belief_mean", "belief_logvar")
    env = TransformedEnv(_point_env(3, 0), VAEBelief(enc))
    w = DatasetWriter(tmp_path / "ds", env_metadata(env), {"name": "to-goal"})
    online = {}
    for k, goal in enumerate(GOALS[:2]):
        td = env.reset()
        env.base_env.set_tasks(goal.expand(3, 2))
        gen = torch.Generator().manual_seed(k)
        roll = env.rollout(H * K, _to_goal_policy(goal, 0.7, gen), auto_reset=False, tensordict=td)
        online[k] = roll
        w.add_trials(k, goal, roll.exclude(*keys, *[("next", x) for x in keys]))
    ds = w.finalize()
    out = relabel_states(ds, enc, tmp_path / "bamdp", batch_trials=2, hyperstate_key="hyperstate")
    out = load_dataset(tmp_path / "bamdp")
    assert out.manifest["agent"]["state_relabelling"]["encoder"]["latent_dim"] == 5
    for k in (0, 1):
        got, want = out.trials(k), online[k]
        for key in ("belief_mean", "belief_logvar", ("next", "belief_mean"), ("next", "belief_logvar")):
            assert torch.allclose(got[key], want[key], atol=1e-5), key
        assert torch.equal(got["observation"], want["observation"])
        hyper = torch.cat([want["next", "observation"], want["next", "belief_mean"],
                           want["next", "belief_logvar"]], -1)
        assert torch.allclose(got["next", "hyperstate"], hyper, atol=1e-5)
    # an interrupted pass resumes to the same dataset; a finished one is just loaded
    _killed_at_commit(3, lambda: relabel_states(ds, enc, tmp_path / "again", batch_trials=2))
    again = relabel_states(ds, enc, tmp_path / "again", batch_trials=2, resume=True)
    assert torch.equal(again.data["next", "belief_mean"], out.data["next", "belief_mean"])
    assert relabel_states(ds, enc, tmp_path / "again", resume=True).num_trials == 6
    # the same as a replay-buffer transform on sampled trials
    batch = ds.replay_buffer(3, transform=StateRelabel(enc)).sample()
    ref = VAEBelief(enc)(batch.exclude("belief_mean", "belief_logvar", ("next", "belief_mean"),
                                       ("next", "belief_logvar")).clone())
    assert torch.allclose(batch["next", "belief_mean"], ref["next", "belief_mean"], atol=1e-5)


def test_the_next_hyper_state_can_hold_the_state_reached_at_an_inner_episodes_end(tmp_path):
    torch.manual_seed(0)
    enc = TrajectoryEncoder(obs_dim=2, action_dim=2, latent_dim=3, hidden_size=8, discrete_actions=False)
    env = _point_env(2, 0, start="uniform")
    w = DatasetWriter(tmp_path / "ds", env_metadata(env), {"name": "random"})
    td = env.rollout(H * K, auto_reset=True, break_when_any_done=False)
    w.add_trials(0, GOALS[0], td)
    w.add_trials(1, GOALS[1], td)
    ds = w.finalize()
    out = relabel_states(ds, enc, tmp_path / "reached", hyperstate_key="h",
                         next_hyperstate_observation_key="final_observation")
    got = out.trials(0)
    assert out.manifest["agent"]["state_relabelling"]["next_hyperstate_observation_key"] == "final_observation"
    # at episode 1's last step the next observation is episode 2's (uniform) start; the state reached differs
    assert not torch.allclose(got["next", "observation"][:, H - 1], got["next", "final_observation"][:, H - 1])
    torch.testing.assert_close(got["next", "h"][..., :2], got["next", "final_observation"])
    torch.testing.assert_close(got["next", "h"][..., 2:5], got["next", "belief_mean"])
    torch.testing.assert_close(got["h"][..., :2], got["observation"])

