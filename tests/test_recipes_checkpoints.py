"""Runs, checkpoints, results: resume restores the run's whole config, checkpoints are verified on load,
result files are written atomically with the same permissions."""
import os
import stat

import pytest
import torch

from brl_recipes.cli import load_config, main
from brl_recipes.varibad import varibad
from brl_recipes.varibad.utils import CHECKPOINT_VERSION, load_checkpoint, save_checkpoint
from brl_torchrl.results import write_csv_atomic

QUICK = ["env=gridworld3", "logger.backend=none", "progress=false", "plot=false", "env.num_envs=32",
         "eval.final_trials=200", "eval.interval=1", "eval.trials=16", "checkpoint.interval=1",
         "vae.batch_trials=8"]
PER_ITER = 32 * 16


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def _default_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


class _Stop(Exception):
    pass


def _interrupted_run(tmp_path, monkeypatch, extra=()):
    """A 3-iteration run stopped right after its iteration-2 checkpoint; returns the checkpoint's path."""
    original = varibad.checkpoint

    def checkpoint_then_stop(setup, progress):
        original(setup, progress)
        if progress.iteration == 2:
            raise _Stop
    monkeypatch.setattr(varibad, "checkpoint", checkpoint_then_stop)
    with pytest.raises(_Stop):
        varibad.run(load_config("varibad", QUICK + [f"collector.total_frames={3 * PER_ITER}",
                                                    f"output_dir={tmp_path / 'b'}", *extra]))
    monkeypatch.setattr(varibad, "checkpoint", original)
    (run_dir,) = (tmp_path / "b").iterdir()
    return run_dir / "checkpoint.pt"


def _guard_budget(monkeypatch, iterations):
    """Fail (instead of training to the default 2e7 frames) if a run goes past ``iterations``."""
    original = varibad.train_iteration

    def guarded(setup, progress, batches, *rest):
        if progress.iteration >= iterations:
            budget = setup.cfg.collector.total_frames
            raise AssertionError(f"trained past iteration {iterations} (budget {budget})")
        return original(setup, progress, batches, *rest)
    monkeypatch.setattr(varibad, "train_iteration", guarded)


# ------------------------------------------------------------------------------------------ case 1: resume
def test_resume_without_restating_the_budget_trains_to_the_checkpoints_budget(tmp_path, monkeypatch, capsys):
    straight = varibad.run(load_config("varibad", QUICK + [f"collector.total_frames={3 * PER_ITER}",
                                                           f"output_dir={tmp_path / 'a'}"]))
    ckpt = _interrupted_run(tmp_path, monkeypatch)
    assert load_checkpoint(ckpt)["iteration"] == 2
    _guard_budget(monkeypatch, 3)
    capsys.readouterr()
    overrides = [f"resume={ckpt}"]  # nothing else restated: everything comes from the checkpoint
    resumed = varibad.run(load_config("varibad", overrides), overrides)
    out = capsys.readouterr().out
    assert "resume" in out and "no overrides" in out, out
    assert resumed["frames"] == straight["frames"] == 3 * PER_ITER
    assert resumed["out_dir"].parent == tmp_path / "b"  # the checkpoint's output_dir
    for k, v in straight["losses"].items():
        assert resumed["losses"][k] == pytest.approx(v, rel=1e-6, abs=1e-7), k
    strip = [{k: v for k, v in row.items() if k != "wall_s"} for row in straight["history"]]
    assert [{k: v for k, v in row.items() if k != "wall_s"} for row in resumed["history"]] == strip


def test_resume_applies_only_the_given_overrides_and_names_them(tmp_path, monkeypatch, capsys):
    ckpt = _interrupted_run(tmp_path, monkeypatch)
    _guard_budget(monkeypatch, 4)
    capsys.readouterr()
    overrides = [f"resume={ckpt}", f"collector.total_frames={4 * PER_ITER}", f"output_dir={tmp_path / 'c'}",
                 "env=gridworld3"]  # restating a checkpoint's value is allowed
    resumed = varibad.run(load_config("varibad", overrides), overrides)
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "overrides" in ln)
    assert f"collector.total_frames={4 * PER_ITER}" in line and "output_dir=" in line, line
    assert "env=" not in line, line
    assert resumed["frames"] == 4 * PER_ITER
    assert resumed["out_dir"].parent == tmp_path / "c"


def test_resume_refuses_to_change_an_option_fixed_by_the_checkpoint(tmp_path, monkeypatch, capsys):
    ckpt = _interrupted_run(tmp_path, monkeypatch)
    out = tmp_path / "d"
    assert main(["run", "varibad", f"resume={ckpt}", "vae.latent_dim=7", f"output_dir={out}"]) == 2
    err = capsys.readouterr().err
    assert "vae.latent_dim" in err and "resume" in err, err
    assert not out.exists()


def test_resume_refuses_a_checkpoint_of_another_agent(tmp_path, monkeypatch, capsys):
    """`brl run rl2 resume=<a variBAD checkpoint>` trained variBAD inside an rl2 run folder, with no word."""
    ckpt = _interrupted_run(tmp_path, monkeypatch)
    out = tmp_path / "d"
    assert main(["run", "rl2", f"resume={ckpt}", f"output_dir={out}"]) == 2
    err = capsys.readouterr().err
    assert "agent" in err and "varibad" in err and "rl2" in err, err
    assert not out.exists()


def test_resume_refuses_a_checkpoint_of_another_recipe(tmp_path, capsys):
    """A brl checkpoint of another recipe (PEARL's weights.pt, BOReL's) is refused in one clear line."""
    path = tmp_path / "weights.pt"
    save_checkpoint(path, {"config": {"seed": 0, "algo": {"total_frames": 10}}, "weights": torch.zeros(3)})
    out = tmp_path / "d"
    assert main(["run", "varibad", f"resume={path}", f"output_dir={out}"]) == 2
    err = capsys.readouterr().err.strip()
    assert "not a checkpoint of brl run varibad / rl2" in err, err
    assert not out.exists()


# ------------------------------------------------------------------------------------------ case 2: checkpoints
STATE = {"iteration": 3, "weights": torch.arange(1000.0), "config": {"seed": 0}}


def _good(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, STATE)
    return path


def test_a_checkpoint_round_trips_with_its_format_version_and_checksum(tmp_path):
    path = _good(tmp_path)
    raw = torch.load(path, weights_only=True)
    assert raw["format"] == "brl-checkpoint" and raw["version"] == CHECKPOINT_VERSION
    assert isinstance(raw["payload"], bytes) and len(raw["sha256"]) == 64
    state = load_checkpoint(path)
    assert state["iteration"] == 3 and torch.equal(state["weights"], STATE["weights"])
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temp file left


def _truncated(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _empty(path):
    path.write_bytes(b"")


def _random(path):
    path.write_bytes(torch.randint(0, 256, (5000,), generator=torch.Generator().manual_seed(0),
                                   dtype=torch.uint8).numpy().tobytes())


def _foreign(path):
    torch.save({"model": torch.zeros(3)}, path)


def _foreign_tensor(path):
    torch.save(torch.zeros(3), path)


def _bit_flipped(path):
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))


def _newer(path):
    raw = torch.load(path, weights_only=True)
    raw["version"] = CHECKPOINT_VERSION + 1
    torch.save(raw, path)


def _bad_checksum(path):
    raw = torch.load(path, weights_only=True)
    raw["payload"] = raw["payload"][:-1] + bytes([raw["payload"][-1] ^ 1])
    torch.save(raw, path)


BAD = [(_truncated, "not a readable checkpoint"), (_empty, "empty"), (_random, "not a readable checkpoint"),
       (_foreign, "not a brl checkpoint"), (_foreign_tensor, "not a brl checkpoint"),
       (_bit_flipped, "damaged"), (_newer, "version"), (_bad_checksum, "checksum")]


@pytest.mark.parametrize("corrupt, message", BAD, ids=[f.__name__.strip("_") for f, _ in BAD])
def test_a_damaged_or_foreign_checkpoint_is_refused_with_a_clear_error(tmp_path, corrupt, message):
    path = _good(tmp_path)
    corrupt(path)
    with pytest.raises(ValueError) as err:
        load_checkpoint(path)
    text = str(err.value)
    assert str(path) in text and message in text, text


@pytest.mark.parametrize("corrupt", [_truncated, _foreign, _bit_flipped], ids=["truncated", "foreign", "flipped"])
def test_brl_run_resume_of_a_bad_checkpoint_exits_2_and_writes_nothing(tmp_path, capsys, corrupt):
    path = _good(tmp_path)
    corrupt(path)
    out = tmp_path / "out"
    assert main(["run", "varibad", f"resume={path}", f"output_dir={out}", "logger.backend=none"]) == 2
    err = capsys.readouterr().err
    assert "error" in err and str(path) in err and "Traceback" not in err, err
    assert not out.exists()


@pytest.mark.parametrize("where", ["serialise", "write", "rename"])
def test_a_failed_save_keeps_the_previous_good_checkpoint(tmp_path, monkeypatch, where):
    path = _good(tmp_path)

    def fail(*args, **kwargs):
        raise OSError("disk full")
    if where == "serialise":
        monkeypatch.setattr(torch, "save", fail)
    elif where == "write":
        monkeypatch.setattr(os, "fsync", fail)
    else:
        monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, {"iteration": 4})
    monkeypatch.undo()
    assert load_checkpoint(path)["iteration"] == 3
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # the temp file is removed


# ------------------------------------------------------------------------------------------ case 3: modes
@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_csv_and_checkpoint_files_get_the_default_mode(tmp_path, umask):
    old = os.umask(umask)
    try:
        csv_path = write_csv_atomic(tmp_path / "r.csv", ["a"], [[1]])
        ckpt = tmp_path / "c.pt"
        save_checkpoint(ckpt, {"x": 1})
        plain = tmp_path / "plain"
        plain.write_text("x")
    finally:
        os.umask(old)
    assert _mode(csv_path) == _mode(ckpt) == _mode(plain) == 0o666 & ~umask


def test_a_runs_result_files_share_one_mode(tmp_path):
    out = varibad.run(load_config("varibad", [o for o in QUICK if o != "plot=false"] + [
        "plot=true", f"collector.total_frames={PER_ITER}", f"output_dir={tmp_path}"]))
    run_dir = out["out_dir"]
    files = ["eval.csv", "curves.png", "belief.png", "checkpoint.pt"]
    modes = {name: _mode(run_dir / name) for name in files}
    assert set(modes.values()) == {_default_mode()}, {k: oct(v) for k, v in modes.items()}
    assert not [p.name for p in run_dir.iterdir() if p.name.startswith(".") and p.name != ".hydra"]


def test_a_checkpoint_from_before_noisy_first_episodes_resumes_without_them():
    """The 5×5 gridworld's variBAD default turned the noise on after checkpoints without the option were
    saved: such a checkpoint keeps training as it was (0), unless the command line turns the noise on."""
    from omegaconf import OmegaConf

    saved = OmegaConf.to_container(load_config("varibad"), resolve=True)
    assert saved["collector"].pop("noisy_first_episodes") == 0.25  # the current default
    cfg, _ = varibad.resumed_config(load_config("varibad", ["resume=old.pt"]), saved, ["resume=old.pt"])
    assert cfg.collector.noisy_first_episodes == 0.0
    overrides = ["resume=old.pt", "collector.noisy_first_episodes=0.25"]
    cfg, applied = varibad.resumed_config(load_config("varibad", overrides), saved, overrides)
    assert cfg.collector.noisy_first_episodes == 0.25 and applied == overrides[1:]
    saved["collector"]["noisy_first_episodes"] = 0.5  # a checkpoint that has the option keeps its value
    cfg, _ = varibad.resumed_config(load_config("varibad", ["resume=old.pt"]), saved, ["resume=old.pt"])
    assert cfg.collector.noisy_first_episodes == 0.5


def test_the_rng_snapshot_holds_every_generator_a_run_draws_from(monkeypatch):
    """A checkpoint's RNG snapshot holds torch's CPU generator and, where CUDA is in use, every CUDA
    device's: a run on a GPU samples its actions there, and a resume that put back the CPU state alone
    would collect other trials than the straight run (CUDA stood in for by a recording fake here)."""
    from brl_recipes.varibad.utils import set_torch_rng_state, torch_rng_state

    snap = torch_rng_state()
    first = torch.rand(4)
    set_torch_rng_state(snap)
    assert torch.equal(torch.rand(4), first)
    set_torch_rng_state(snap["cpu"])  # checkpoints of before 2026-12-25 held the CPU state alone
    assert torch.equal(torch.rand(4), first)

    calls = []
    monkeypatch.setattr(torch.cuda, "is_initialized", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_rng_state_all", lambda: [torch.tensor([7], dtype=torch.uint8)])
    monkeypatch.setattr(torch.cuda, "set_rng_state_all", lambda states: calls.append(list(states)))
    snap = torch_rng_state()
    assert torch.equal(snap["cuda"][0], torch.tensor([7], dtype=torch.uint8))
    set_torch_rng_state(snap)
    assert len(calls) == 1 and torch.equal(calls[0][0], snap["cuda"][0])


def test_a_checkpoint_saved_with_network_options_rl2_ignores_still_resumes(tmp_path, monkeypatch):
    """Runs saved before RL²'s unread network options were refused carry values RL² never read (the point
    robot's 64-unit embeddings): they resume, with those options at their unread values."""
    ckpt = _interrupted_run(tmp_path, monkeypatch, ["agent=rl2"])
    state = load_checkpoint(ckpt)
    state["config"]["network"].update(state_embedding=64, latent_embedding=64, normalize_inputs=True)
    save_checkpoint(ckpt, state)
    _guard_budget(monkeypatch, 3)
    overrides = ["agent=rl2", f"resume={ckpt}"]  # the checkpoint's agent (another agent is refused)
    resumed = varibad.run(load_config("varibad", overrides), overrides)
    assert resumed["frames"] == 3 * PER_ITER
