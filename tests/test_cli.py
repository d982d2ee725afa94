"""The `brl` command and the default `planning` recipe."""
import csv
import subprocess
import sys

import pytest

from brl_recipes.cli import list_recipes, main


def test_list_shows_the_planning_recipe(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "classical (default)" in out and "planning" in out
    assert "planning" in list_recipes()


def test_planning_recipe_reproduces_the_anchors(tmp_path, capsys):
    code = main(["run", "planning", "domains=[chain,double_loop,riverswim,varibad_gridworld]",
                 f"output_dir={tmp_path}", "logger.backend=csv"])
    assert code == 0
    out = capsys.readouterr().out
    assert "0 mismatch(es)" in out
    (run_dir,) = tmp_path.iterdir()  # results and the logger's files share the run's directory
    with open(run_dir / "planning.csv") as f:
        rows = list(csv.DictReader(f))
    values = {(r["domain"], r["criterion"]): float(r["value"]) for r in rows}
    assert values[("chain", "1000-step total from s0")] == pytest.approx(3665.83, abs=5e-3)
    assert values[("riverswim", "gain per step")] == pytest.approx(0.42862, abs=5e-6)
    assert all(r["status"] == "ok" for r in rows)
    assert any((run_dir / "scalars").rglob("*.csv"))


def test_bad_config_values_fail_before_writing(tmp_path, capsys):
    assert main(["run", "planning", "domains=[chain,atlantis]", f"output_dir={tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert "domains.1='atlantis': must be one of chain" in err
    assert main(["run", "planning", "domains=[chain]", "logger.backend=mlflow",
                 f"output_dir={tmp_path}"]) == 2
    assert "logger.backend='mlflow': must be one of" in capsys.readouterr().err
    assert main(["run", "planning", "epsilon=-1", f"output_dir={tmp_path}"]) == 2
    assert main(["run", "planning", "no_such_key=1", f"output_dir={tmp_path}"]) == 2
    assert main(["run", "atlantis"]) == 2
    assert "unknown recipe 'atlantis'" in capsys.readouterr().err
    assert not list(tmp_path.rglob("planning.csv"))


def test_wandb_offline_run_needs_no_network(tmp_path):
    """The default logger: wandb in offline mode writes a local run folder and never waits."""
    cmd = [sys.executable, "-m", "brl_recipes.cli", "run", "planning", "domains=[chain,grid5]",
           f"output_dir={tmp_path}/out"]
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "WANDB_SILENT": "true"}
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0, res.stderr
    assert list((tmp_path / "out").glob("planning_*/wandb/offline-run-*"))


def _short_classical(tmp_path, preset="classical", steps=40):
    from omegaconf import OmegaConf

    from brl_recipes.cli import load_config

    cfg = load_config("classical", [f"preset={preset}", "runs=4", "progress=false",
                                    f"output_dir={tmp_path}", "logger.backend=csv"])
    OmegaConf.set_struct(cfg, False)
    for exp in cfg.preset.experiments:
        exp.steps = min(exp.steps, steps)
        if exp.get("episode_length"):
            exp.episode_length = 20
    return cfg


def test_classical_recipe_writes_its_table_plot_and_logs(tmp_path, capsys):
    from brl_recipes.classical.classical import run

    rows = run(_short_classical(tmp_path))
    out = capsys.readouterr().out
    assert "bayes_optimal" in out and "Poupart et al. 2006" in out
    (run_dir,) = tmp_path.iterdir()
    with open(run_dir / "classical.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(rows) == 14
    by = {(r["experiment"], r["agent"]): r for r in table}
    # a bandit over 10 pulls earns between 0 and 10; regrets are finite; totals below the optimum + noise
    assert 0 <= float(by[("bandit-2arm-T10", "bayes_optimal")]["mean"]) <= 10
    assert float(by[("chain-full", "beb")]["optimum"]) > 0
    assert (run_dir / "classical.png").stat().st_size > 10_000
    assert any((run_dir / "scalars").rglob("*.csv"))


@pytest.mark.parametrize("preset", ["poupart2006", "guez2012", "osband2013", "bbrl", "bandit"])
def test_every_preset_is_valid_and_runs(tmp_path, preset):
    from brl_recipes.classical.classical import check_config

    cfg = _short_classical(tmp_path, preset)
    check_config(cfg)  # builds every agent of the preset


def test_classical_bad_inputs_fail_before_any_run(tmp_path, capsys):
    assert main(["run", "classical", "preset=atlantis", f"output_dir={tmp_path}"]) == 2
    assert "atlantis" in capsys.readouterr().err
    assert main(["run", "classical", "preset.experiments.0.agents.0=wizard", f"output_dir={tmp_path}"]) == 2
    assert "unknown agent 'wizard'" in capsys.readouterr().err
    assert main(["run", "classical", "preset.experiments.0.agents.1.beta=-1", f"output_dir={tmp_path}",
                 "progress=false"]) == 2
    assert "preset.experiments.0.agents.1.beta=-1.0: must be a number >= 0" in capsys.readouterr().err
    assert main(["run", "classical", "preset.experiments.0.domain=atlantis", f"output_dir={tmp_path}"]) == 2
    assert "preset.experiments.0.domain='atlantis': must be one of" in capsys.readouterr().err
    assert main(["run", "classical", "runs=1", f"output_dir={tmp_path}"]) == 2
    assert not list(tmp_path.rglob("*.csv"))


def test_a_sampled_domains_values_do_not_depend_on_the_other_domains_in_the_list(tmp_path):
    def oracle(domains, sub):
        main(["run", "planning", f"domains=[{domains}]", "num_sampled_tasks=50", f"output_dir={tmp_path / sub}",
              "logger.backend=none"])
        (run_dir,) = (tmp_path / sub).iterdir()
        with open(run_dir / "planning.csv") as f:
            return {r["domain"]: float(r["value"]) for r in csv.DictReader(f)}["bernoulli_bandit"]

    assert oracle("bernoulli_bandit", "alone") == oracle("generalised_chain,bernoulli_bandit", "second")


def test_the_classical_optimum_follows_the_criterion_and_the_episodes():
    """The oracle's value under the experiment's own protocol. Chain from state 0: the best first step
    is action b, 2 w.p. 0.8 (1.6 expected), and it returns to state 0; 20 one-step (or two-step) episodes
    discounted by 0.95 over the run give 1.6 · (1 − 0.95²⁰) / 0.05 = 20.528. A bandit with arms 0.3 and
    0.7 pulled 10 times at γ 0.9: 0.7 · (1 − 0.9¹⁰) / 0.1 = 4.5592."""
    from brl_recipes.classical.utils import check_experiment, make_env, optimum

    def best(**exp):
        exp = check_experiment({"name": "x", "runs": 2, "agents": ["random"], **exp})
        env, *_ = make_env(exp, 2, 0)
        env.reset()
        return optimum(env, exp)

    for ep in (1, 2):
        got = best(domain="chain", steps=20, discount=0.95, criterion="discounted", episode_length=ep)
        assert got.tolist() == pytest.approx([1.6 * (1 - 0.95 ** 20) / 0.05] * 2, abs=1e-5)  # float32 tables
    got = best(domain="bernoulli_bandit", domain_kwargs={"means": [0.3, 0.7]}, steps=10, discount=0.9,
               criterion="discounted")
    assert got.tolist() == pytest.approx([0.7 * (1 - 0.9 ** 10) / 0.1] * 2, abs=1e-5)


def test_a_classical_experiment_takes_the_schemas_defaults_and_names_are_unique(tmp_path, capsys):
    from brl_recipes.classical.utils import check_experiment

    exp = check_experiment({"name": "x", "domain": "chain", "steps": 10, "runs": 2, "agents": ["random"]})
    assert exp["discount"] == 0.95 and exp["criterion"] == "total" and exp["belief"] == "prior"
    assert main(["run", "classical", "preset=bandit", "preset.experiments.1.name=${preset.experiments.0.name}",
                 f"output_dir={tmp_path}", "logger.backend=none"]) == 2
    assert "is used by more than one experiment" in capsys.readouterr().err
