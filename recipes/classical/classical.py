"""Compare classical Bayesian RL agents with the exact optimum and the published tables.

    brl run classical [preset=classical|poupart2006|guez2012|osband2013|bbrl|bandit] [runs=N]

Each experiment of the preset runs every agent on ``runs`` independent sub-envs of one batched
env (one trial per run), prints mean ± 95% interval next to the exact optimum and the published
values, and writes ``<preset>.csv`` and ``<preset>.png`` (reward or regret over time) into the run's
own directory ``output_dir/<exp_name>`` (a TorchRL ``generate_exp_name`` name; ``.hydra/`` holds the
config). The configured logger (wandb offline by default, csv, tensorboard) gets every agent's learning
curve against the step axis, the table's values and the picture.

    python recipes/classical/classical.py -m seed=0,1 preset=bandit   # Hydra multirun, one run dir each
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import hydra
import torch
from omegaconf import OmegaConf
from torchrl.collectors import Collector
from tqdm import tqdm

from brl_torchrl.loggers import finish_logger, log_image, log_metrics, make_logger, metric_key
from brl_torchrl.results import format_table, make_run_dir, mean_ci95, register_resolvers, write_csv_atomic

# Absolute imports: the recipe runs the same through `brl run classical` and as a script.
from brl_recipes.classical.utils import PRESETS, PresetConfig, check_experiment, make_agent, make_env, optimum
from brl_recipes.schema import (ConfigError, RunConfig, check_output_dir, config_dict, recipe_main, setting,
                                validate)

register_resolvers()  # ${generate_exp_name:...} in config.yaml's hydra.run.dir


def run_agent(exp, spec, runs, seed, device):
    """Run one agent on ``runs`` sub-envs; returns (score per run [N], curve [T], optimum [N], secs)."""
    # TorchRL's EGreedyModule draws from torch's global generator: seed it, so every row repeats
    torch.manual_seed(seed)
    env, belief, rewards, _ = make_env(exp, runs, seed, device)
    agent = make_agent(spec, env, belief, rewards, exp, seed)
    steps = exp["steps"]
    # the collector adds the InitTracker and state primer of the planners that carry per-run state
    collector = Collector(env, agent.policy, frames_per_batch=runs, total_frames=runs * steps,
                          auto_register_policy_transforms=True, device=device, trust_policy=True)
    best = optimum(env, exp)  # the tasks drawn by the collector's first reset
    t0 = time.perf_counter()
    rewards_t = []
    for batch in collector:
        rewards_t.append(batch["next", "reward"].reshape(runs).to(torch.float64).cpu())
        if agent.learn is not None:
            agent.learn(batch)
    elapsed = time.perf_counter() - t0
    collector.shutdown()
    r = torch.stack(rewards_t, -1)  # [N, T]
    crit = exp.get("criterion", "total")
    if crit == "discounted":
        weights = exp["discount"] ** torch.arange(steps, dtype=torch.float64)
        score = (r * weights).sum(-1)
        curve = (r * weights).cumsum(-1).mean(0)
    elif crit == "regret":
        score = best.cpu() - r.sum(-1)
        per_step = best.cpu() / steps
        curve = (per_step.unsqueeze(-1) * torch.arange(1, steps + 1) - r.cumsum(-1)).mean(0)
    else:
        score = r.sum(-1)
        curve = r.cumsum(-1).mean(0)
    return agent.name, score, curve, best.cpu(), elapsed


def _fmt(x):
    if x is None:
        return "-"
    return f"{x:.4g}" if abs(x) < 1e4 else f"{x:.3e}"


def _published(exp, label):
    pub = (exp.get("published") or {}).get(label)
    if pub is None:
        return None, ""
    return float(pub["value"]), str(pub.get("source", ""))


@dataclass
class ClassicalConfig(RunConfig):
    """``brl run classical``: a preset (its experiments and agents), optionally fewer runs or experiments."""

    preset: PresetConfig = setting(PresetConfig)
    runs: int | None = setting(None, ge=2)  # every experiment's number of runs (null: the preset's)
    experiments: list[str] | None = setting(None, nonempty=True)  # the preset's experiments to run (null: all)
    progress: bool = setting(True)
    plot: bool = setting(True)
    output_dir: str = setting("runs/classical", check=check_output_dir)


def check_config(cfg) -> dict:
    """The config checked against :class:`ClassicalConfig`, every experiment and agent parameter included,
    and every agent built once on a 2-run env (``ConfigError`` names the field)."""
    data = config_dict(cfg)
    preset = data.get("preset")
    if isinstance(preset, dict) and "name" not in preset:
        raise ConfigError(f"preset: must be one of {', '.join(PRESETS)} (preset=NAME)")
    out = validate(data, ClassicalConfig)
    exps = [check_experiment(exp, where=f"preset.experiments.{i}")
            for i, exp in enumerate(out["preset"]["experiments"])]
    names = [e["name"] for e in exps]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ConfigError(f"preset.experiments: the name {repeated[0]!r} is used by more than one experiment; the "
                          f"results table, plot and logged metrics are keyed by name")
    if out.get("experiments") is not None:
        unknown = [n for n in out["experiments"] if n not in names]
        if unknown:
            raise ConfigError(f"experiments={out['experiments']}: unknown {unknown}; the preset has {names}")
    for i, exp in enumerate(exps):
        # build every agent once on a 2-run env: what only a constructor can check fails before any run
        for j, spec in enumerate(exp["agents"]):
            env, belief, rewards, _ = make_env(exp, 2, 0, "cpu")
            try:
                make_agent(spec, env, belief, rewards, exp, 0)
            except (TypeError, ValueError) as err:
                raise ConfigError(f"preset.experiments.{i}.agents.{j}: {err}") from None
    out["preset"]["experiments"] = exps  # checked, with the schema's defaults for the keys left out
    return out


def plot(curves, preset_name, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(curves)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        info = curves[name]
        for label, curve in info["agents"].items():
            ax.plot(range(1, len(curve) + 1), curve.numpy(), label=label)
        if info["criterion"] == "total" and info["optimum_curve"] is not None:
            ax.plot(range(1, len(info["optimum_curve"]) + 1), info["optimum_curve"], "k--", lw=0.8,
                    label="optimum")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("step")
        ax.set_ylabel({"regret": "cumulative regret", "discounted": "discounted return"}.get(
            info["criterion"], "cumulative reward"))
        ax.legend(fontsize=7)
    fig.suptitle(f"brl run classical preset={preset_name}", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    tmp.replace(path)
    return path


CURVE_NAMES = {"total": "cumulative_reward", "regret": "cumulative_regret", "discounted": "discounted_return"}
CURVE_POINTS = 100  # logged points of each learning curve


def log_curve(logger, exp_name: str, label: str, crit: str, curve: torch.Tensor) -> None:
    """The agent's learning curve (mean over runs) at every ``T / CURVE_POINTS`` steps and at ``T``."""
    if logger is None:
        return
    T = len(curve)
    every = max(1, T // CURVE_POINTS)
    key = metric_key(exp_name, label, CURVE_NAMES[crit])
    for t in sorted(set(range(every, T + 1, every)) | {T}):
        logger.log_metrics({key: float(curve[t - 1])}, step=t)


def run(cfg, overrides=None):
    """Run the preset; ``overrides`` (the command line's, for the run's ``.hydra/overrides.yaml``)."""
    preset = check_config(cfg)["preset"]  # its experiments checked, with the schema's defaults
    if cfg.experiments is not None:
        preset["experiments"] = [e for e in preset["experiments"] if e["name"] in cfg.experiments]
        preset["references"] = [r for r in preset.get("references") or [] if r["experiment"] in cfg.experiments]
    run_dir = make_run_dir(cfg, "classical", overrides)
    logger = make_logger(cfg.logger, run_dir, OmegaConf.to_container(cfg, resolve=True))
    rows, table, curves = [], [], {}
    jobs = [(exp, spec) for exp in preset["experiments"] for spec in exp["agents"]]
    bar = tqdm(jobs, desc=f"classical/{preset['name']}", disable=not cfg.progress)
    for exp, spec in bar:
        runs = cfg.runs or exp["runs"]
        label, score, curve, best, secs = run_agent(exp, spec, runs, int(cfg.seed), cfg.device)
        bar.set_postfix_str(f"{exp['name']}/{label}")
        mean, ci = mean_ci95(score)
        opt_mean = best.mean().item()
        pub, source = _published(exp, label)
        crit = exp.get("criterion", "total")
        rows.append([exp["name"], label, crit, runs, exp["steps"], mean, ci, opt_mean,
                     pub if pub is not None else "", source, round(secs, 3)])
        table.append((exp["name"], label, crit, f"{_fmt(mean)} ± {_fmt(ci)}",
                      "0" if crit == "regret" else _fmt(opt_mean), _fmt(pub), source,
                      f"{runs * exp['steps'] / secs:.3g}"))
        info = curves.setdefault(exp["name"], {"criterion": crit, "agents": {}, "optimum_curve": None})
        info["agents"][label] = curve
        if crit == "total":
            info["optimum_curve"] = [opt_mean * (t + 1) / exp["steps"] for t in range(exp["steps"])]
        log_curve(logger, exp["name"], label, crit, curve)
        log_metrics(logger, {metric_key(exp["name"], label, f"{crit}_mean"): mean,
                             metric_key(exp["name"], label, f"{crit}_ci95"): ci}, exp["steps"])
    # published values of methods that are not (yet) among the agents
    refs = list(preset.get("references") or [])
    for exp in preset["experiments"]:
        labels = {r[1] for r in rows if r[0] == exp["name"]}
        for label, pub in (exp.get("published") or {}).items():
            if label not in labels:
                refs.append({"experiment": exp["name"], "label": label, **pub})
    for ref in refs:
        table.append((ref["experiment"], str(ref["label"]), "", "-", "", _fmt(float(ref["value"])),
                      str(ref.get("source", "")), ""))
    header = ("experiment", "agent", "criterion", "ours (mean ± 95%)", "optimum", "published",
              "source", "steps/s")
    print(format_table(header, table))
    out = run_dir
    csv_path = write_csv_atomic(out / f"{preset['name']}.csv",
                                ["experiment", "agent", "criterion", "runs", "steps", "mean", "ci95",
                                 "optimum", "published", "source", "seconds"], rows)
    png = plot(curves, preset["name"], out / f"{preset['name']}.png") if cfg.plot else None
    print(f"wrote {csv_path}" + (f" and {png}" if png else ""))
    if png is not None:
        log_image(logger, "curves", png, step=max(exp["steps"] for exp in preset["experiments"]))
    finish_logger(logger)
    return rows


@hydra.main(config_path=".", config_name="config", version_base=None)
@recipe_main
def main(cfg) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
