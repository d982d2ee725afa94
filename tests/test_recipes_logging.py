"""Recipe logging and run directories: TorchRL's loggers (``get_logger``) with the same scalars on a real
step axis and the same pictures on every backend, one run directory per run (``generate_exp_name``) with
its ``.hydra`` snapshot, and the recipes as ``@hydra.main`` scripts."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from brl_recipes.cli import load_config, main

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = "experiments=[riverswim-no-reset,bandit-2arm-T10]"
STEPS = 40


def _tiny_classical(out, backend):
    cfg = load_config("classical", [EXPERIMENTS, "runs=4", "progress=false", f"output_dir={out}",
                                    f"logger.backend={backend}"])
    OmegaConf.set_struct(cfg, False)
    for exp in cfg.preset.experiments:
        exp.steps = min(exp.steps, STEPS)
    return cfg


def _run_dir(out: Path) -> Path:
    (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
    return run_dir


def _csv_scalars(run_dir):
    out = {}
    for f in (run_dir / "scalars").rglob("*.csv"):
        key = f.relative_to(run_dir / "scalars").with_suffix("").as_posix()
        out[key] = [int(line.split(",")[0]) for line in f.read_text().splitlines()]
    images = {p.read_text() for p in (run_dir / "texts").rglob("*.txt")}
    return out, images


def _tensorboard_scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = {f.parent for f in run_dir.rglob("events.out.tfevents.*")}
    acc = EventAccumulator(str(events), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    scalars = {tag: [e.step for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}
    return scalars, set(acc.Tags()["images"])


@pytest.fixture(scope="module")
def classical_runs(tmp_path_factory):
    """The tiny classical run once per backend; wandb's payloads are recorded on their way to wandb."""
    import wandb
    from wandb.sdk.wandb_run import Run

    payloads = []
    original = Run.log

    def spy(self, data, *args, **kwargs):
        payloads.append(dict(data))
        return original(self, data, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(Run, "log", spy)
    mp.setenv("WANDB_SILENT", "true")
    mp.delenv("WANDB_MODE", raising=False)
    runs = {}
    try:
        for backend in ("csv", "tensorboard", "wandb", "none"):
            out = tmp_path_factory.mktemp(backend)
            from brl_recipes.classical.classical import run

            rows = run(_tiny_classical(out, backend))
            runs[backend] = (_run_dir(out), rows)
            assert "WANDB_MODE" not in os.environ  # the mode goes to wandb.init, not to the process
    finally:
        mp.undo()
    scalars, images = {}, set()
    for p in payloads:
        for k, v in p.items():
            if isinstance(v, wandb.Image):
                images.add(k)
            elif not (k == "step" or k.endswith("/step")):
                step_key = k.rpartition("/")[0] + "/step" if "/" in k else "step"
                scalars.setdefault(k, []).append(int(p[step_key]))
    runs["wandb_logged"] = (scalars, images)
    return runs


def test_every_backend_gets_the_same_scalars_on_a_real_step_axis_and_the_picture(classical_runs):
    csv_scalars, csv_images = _csv_scalars(classical_runs["csv"][0])
    tb_scalars, tb_images = _tensorboard_scalars(classical_runs["tensorboard"][0])
    wb_scalars, wb_images = classical_runs["wandb_logged"]
    assert csv_scalars.keys() == tb_scalars.keys() == wb_scalars.keys()
    keys = set(csv_scalars)
    # each agent's learning curve and the table's values
    assert {"riverswim-no-reset/psrl/cumulative_regret", "riverswim-no-reset/ucrl2/regret_mean",
            "bandit-2arm-T10/bayes_optimal/cumulative_reward", "bandit-2arm-T10/thompson/total_ci95"} <= keys
    for scalars in (csv_scalars, tb_scalars, wb_scalars):
        assert all(min(steps) > 0 for steps in scalars.values())
        assert scalars["riverswim-no-reset/psrl/cumulative_regret"] == list(range(1, STEPS + 1))
        assert scalars["bandit-2arm-T10/ucb1/cumulative_reward"] == list(range(1, 11))
        assert scalars["riverswim-no-reset/psrl/regret_mean"] == [STEPS]
    assert tb_images == wb_images == {"curves"}
    png = classical_runs["csv"][0] / "classical.png"
    assert csv_images == {str(png)} and png.stat().st_size > 10_000
    assert list(classical_runs["wandb"][0].rglob("offline-run-*"))  # wandb's files are in the run dir


def test_every_run_directory_holds_results_logs_and_the_config_snapshot(classical_runs):
    for backend in ("csv", "tensorboard", "wandb", "none"):
        run_dir, rows = classical_runs[backend]
        assert run_dir.name.startswith("classical_classical_")  # generate_exp_name("classical", exp_name)
        assert (run_dir / "classical.csv").exists() and (run_dir / "classical.png").exists()
        snap = OmegaConf.load(run_dir / ".hydra" / "config.yaml")
        assert snap.logger.backend == backend and snap.preset.name == "classical"
    assert not (classical_runs["none"][0] / "scalars").exists()
    # the table does not depend on the backend (the last column is the wall time)
    tables = [[row[:-1] for row in classical_runs[b][1]] for b in ("csv", "tensorboard", "wandb", "none")]
    assert all(t == tables[0] for t in tables)


def test_a_rerun_into_the_same_output_dir_gets_its_own_run_directory(tmp_path, capsys):
    args = ["run", "planning", "domains=[chain]", f"output_dir={tmp_path}", "logger.backend=csv"]
    assert main(args) == 0
    assert main(args) == 0
    first, second = sorted(p for p in tmp_path.iterdir())
    assert first != second
    for run_dir in (first, second):
        assert (run_dir / "planning.csv").exists()
        assert (run_dir / ".hydra" / "config.yaml").exists()
        assert OmegaConf.load(run_dir / ".hydra" / "overrides.yaml") == args[2:]
        # one value per metric: nothing appended from the other run
        assert (run_dir / "scalars" / "chain" / "gain_per_step.csv").read_text().splitlines() == [
            (run_dir / "scalars" / "chain" / "gain_per_step.csv").read_text().splitlines()[0]]


def _script(*args, timeout=180):
    env = {"PATH": "/usr/bin:/bin", "HOME": "/tmp", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=ROOT)


def test_recipe_scripts_are_hydra_apps_showing_their_config():
    res = _script("recipes/planning/planning.py", "--cfg", "job")
    assert res.returncode == 0, res.stderr
    cfg = OmegaConf.create(res.stdout)
    assert "chain" in cfg.domains and cfg.logger.backend == "wandb"
    res = _script("recipes/varibad/varibad.py", "--help")
    assert res.returncode == 0, res.stderr
    assert "collector:" in res.stdout and "clip_epsilon" in res.stdout and "Configuration groups" in res.stdout


def test_hydra_multirun_writes_one_run_directory_with_its_snapshot_per_job(tmp_path):
    res = _script("recipes/classical/classical.py", "-m", "seed=0,1", "preset=bandit",
                  "experiments=[bandit-2arm-T10]", "runs=8", "progress=false", "plot=false",
                  "logger.backend=none", f"output_dir={tmp_path}", timeout=300)
    assert res.returncode == 0, res.stderr
    runs = sorted(p for p in tmp_path.iterdir() if p.is_dir())
    assert len(runs) == 2
    for seed, run_dir in zip((0, 1), sorted(runs, key=lambda p: OmegaConf.load(p / ".hydra/config.yaml").seed),
                             strict=True):
        assert run_dir.name.startswith("classical_bandit_")
        assert (run_dir / "bandit.csv").exists()
        assert OmegaConf.load(run_dir / ".hydra" / "config.yaml").seed == seed
        assert f"seed={seed}" in OmegaConf.load(run_dir / ".hydra" / "overrides.yaml")
