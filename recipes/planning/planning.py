"""Solve every shipped domain exactly and compare with the published optima.

    brl run planning [domains=[chain,grid5]] [epsilon=1e-8] [logger.backend=csv]

Prints a table (domain, criterion, our exact value, the reference value and its source), writes
``planning.csv`` into the run's own directory ``output_dir/<exp_name>`` (with ``.hydra/``, the config)
and logs the values to the configured logger (step 1: the values do not depend on training).

    python recipes/planning/planning.py --cfg job      # the composed config (Hydra), also --help, -m
"""
from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import hydra
import torch

from brl_envs.domains import DOMAINS
from brl_torchrl.loggers import finish_logger, log_metrics, make_logger, metric_key
from brl_torchrl.planning import average_reward, finite_horizon, value_iteration
from brl_torchrl.results import format_table, make_run_dir, mean_ci95, register_resolvers, write_csv_atomic

from brl_recipes.schema import RunConfig, check_output_dir, config_dict, recipe_main, setting, validate

register_resolvers()  # ${generate_exp_name:...} in config.yaml's hydra.run.dir


@dataclass
class Row:
    domain: str
    criterion: str
    value: float
    reference: float | None = None
    source: str = ""
    tolerance: float = 0.0
    ci95: float | None = None

    @property
    def status(self) -> str:
        if self.reference is None:
            return ""
        err = abs(self.value - self.reference)
        slack = self.tolerance + (self.ci95 or 0.0)
        return "ok" if err <= slack else "MISMATCH"


EXACT = "anchors (exact DP)"


def _vi(mdp, gamma, eps):
    mdp.discount = gamma
    return value_iteration(mdp, stop="sup", epsilon=eps).value_from_start(mdp).item()


def _fh(mdp, horizon):
    return finite_horizon(mdp, horizon).value_from_start(mdp).item()


def _gain(mdp, eps):
    return average_reward(mdp, epsilon=eps).gain.item()


def _sampled(prior, n, gen, fn):
    task = prior.sample(n, gen)
    return mean_ci95(fn(prior.mdp(task)))


def solve_domain(name: str, eps: float, n: int, gen: torch.Generator) -> list[Row]:
    prior = DOMAINS[name]()
    rows: list[Row] = []
    if name == "chain":
        m = prior.true_mdp()
        g = _gain(m, eps)
        rows += [
            Row(name, "gain per step", g, 3.6768, EXACT, 5e-5),
            Row(name, "1000 x gain", 1000 * g, 3677, "Poupart et al. 2006 (optimal)", 0.5),
            Row(name, "1000-step total from s0", _fh(m, 1000), 3665.83, EXACT, 5e-3),
            Row(name, "V*(s0), gamma 0.95", _vi(m, 0.95, eps), 61.379, EXACT, 5e-4),
            Row(name, "V*(s0), gamma 0.99", _vi(m, 0.99, eps), 354.768, EXACT, 5e-4),
        ]
    elif name == "double_loop":
        m = prior.true_mdp()
        rows += [
            Row(name, "1000-step total from s0", _fh(m, 1000), 400, EXACT, 0.5),
            Row(name, "gain per step", _gain(m, eps), 0.4, EXACT, 5e-5),
            Row(name, "V*(s0), gamma 0.95", _vi(m, 0.95, eps), 7.201, EXACT, 5e-4),
        ]
    elif name in ("grid5", "grid10"):
        ref = {"grid5": 92.10, "grid10": 43.21}[name]
        rows.append(Row(name, "1000-step total from s0", _fh(prior.true_mdp(), 1000), ref, EXACT, 5e-3))
    elif name == "dearden_maze":
        m = prior.true_mdp()
        rows += [
            Row(name, "1000-step total from s0", _fh(m, 1000), 90.50, EXACT, 5e-3),
            Row(name, "20000-step total from s0", _fh(m, 20000), 1825.96, EXACT, 5e-3),
            Row(name, "V*(s0), gamma 0.95", _vi(m, 0.95, eps), 0.7811, EXACT, 5e-5),
        ]
    elif name == "riverswim":
        rows.append(Row(name, "gain per step", _gain(prior.true_mdp(), eps), 0.42862, EXACT, 5e-6))
    elif name == "russell_norvig":
        m = prior.true_mdp()
        v = value_iteration(m, stop="sup", epsilon=eps).values
        book = {(1, 3): 0.812, (2, 3): 0.868, (3, 3): 0.918, (1, 2): 0.762, (3, 2): 0.660,
                (1, 1): 0.705, (2, 1): 0.655, (3, 1): 0.611, (4, 1): 0.388}
        for cell, ref in book.items():
            rows.append(Row(name, f"U{cell}", v[prior.state_of[cell]].item(), ref,
                            "Russell & Norvig, AIMA fig. 17.3", 5e-4))
    elif name == "taxi":
        m = prior.true_mdp()
        rows += [
            Row(name, "optimal return, 200 steps (start distribution)", _fh(m, 200)),
            Row(name, "V*(start), gamma 0.95", _vi(m, 0.95, eps)),
        ]
    elif name == "varibad_gridworld":
        task = prior.task_for_goals(prior.goal_cells)
        vals = finite_horizon(prior.mdp(task), 15).value_from_start(prior.mdp(task))
        rows.append(Row(name, "oracle return per 15-step episode (mean over goals)",
                        vals.mean().item(), 11.071, EXACT, 5e-4))
    elif name == "bernoulli_bandit":
        mean, ci = _sampled(prior, n, gen,
                            lambda m: finite_horizon(m, 10).value_from_start(m))
        rows.append(Row(name, f"oracle total over 10 pulls (mean of {n} tasks)", mean,
                        20 / 3, "E[max of 2 uniforms] x 10 (exact)", 0.0, ci))
    elif name in ("generalised_chain", "generalised_double_loop", "bbrl_grid"):
        mean, ci = _sampled(prior, n, gen, lambda m: finite_horizon(m, 250, discount=0.95)
                            .value_from_start(m))
        rows.append(Row(name, f"oracle discounted return, 250 steps (mean of {n} MDPs)", mean,
                        ci95=ci))
    elif name == "random_dirichlet_mdp":
        mean, ci = _sampled(prior, n, gen, lambda m: finite_horizon(m, 20).value_from_start(m))
        rows.append(Row(name, f"oracle total over a 20-step episode (mean of {n} MDPs)", mean,
                        ci95=ci))
    else:  # pragma: no cover - every DOMAINS entry is handled above
        raise ValueError(f"planning recipe: no criterion for domain {name!r}")
    return rows


def _fmt(x: float | None) -> str:
    if x is None:
        return "-"
    return f"{x:.6g}" if abs(x) < 1e5 else f"{x:.1f}"


HEADER = ("domain", "criterion", "ours", "+-95%", "reference", "source", "")


def table_rows(rows: list[Row]) -> list[tuple[str, ...]]:
    return [(r.domain, r.criterion, _fmt(r.value), _fmt(r.ci95) if r.ci95 is not None else "",
             _fmt(r.reference), r.source, r.status) for r in rows]


def write_csv(rows: list[Row], path: Path) -> None:
    write_csv_atomic(path, ["domain", "criterion", "value", "ci95", "reference", "source", "status"],
                     [[r.domain, r.criterion, repr(r.value), r.ci95 if r.ci95 is not None else "",
                       r.reference if r.reference is not None else "", r.source, r.status] for r in rows])


@dataclass
class PlanningConfig(RunConfig):
    """``brl run planning``: which domains, how exactly (the solvers' epsilon), how many sampled tasks."""

    domains: list[str] = setting(list(DOMAINS), choices=tuple(DOMAINS), nonempty=True)
    # value iteration's (sup-norm rule) and relative VI's tolerance; below 1e-12 float64 cannot resolve
    # the shipped domains' value scales
    epsilon: float = setting(1e-10, ge=1e-12, le=1.0)
    num_sampled_tasks: int = setting(500, ge=2, le=10**7)  # tasks drawn from distribution-only domains
    output_dir: str = setting("runs/planning", check=check_output_dir)


def domain_generator(seed: int, name: str) -> torch.Generator:
    """The generator of one domain's sampled tasks: from the seed and the domain's name, so a domain's
    values do not depend on which other domains the list holds, or in which order."""
    return torch.Generator().manual_seed(int(seed) * 1_000_003 + zlib.crc32(name.encode()))


def check_config(cfg) -> dict:
    """The config checked against :class:`PlanningConfig` (a ``ConfigError`` names the field)."""
    return validate(config_dict(cfg), PlanningConfig)


def run(cfg, overrides=None) -> list[Row]:
    """Solve ``cfg.domains``; ``overrides`` (the command line's, for the run's ``.hydra/overrides.yaml``)."""
    from omegaconf import OmegaConf

    check_config(cfg)
    run_dir = make_run_dir(cfg, "planning", overrides)
    logger = make_logger(cfg.logger, run_dir, OmegaConf.to_container(cfg, resolve=True))
    rows: list[Row] = []
    t0 = time.perf_counter()
    for name in cfg.domains:
        gen = domain_generator(cfg.seed, name)
        rows += solve_domain(name, float(cfg.epsilon), int(cfg.num_sampled_tasks), gen)
    elapsed = time.perf_counter() - t0
    print(format_table(HEADER, table_rows(rows)))
    bad = [r for r in rows if r.status == "MISMATCH"]
    print(f"\n{len(rows)} values in {elapsed:.2f} s; {len(bad)} mismatch(es) with the references.")
    path = run_dir / "planning.csv"
    write_csv(rows, path)
    print(f"wrote {path}")
    log_metrics(logger, {metric_key(r.domain, r.criterion): r.value for r in rows}, step=1)
    finish_logger(logger)
    return rows


def exit_status(rows: list[Row]) -> int:
    """The command's exit status: 1 when a value mismatches its reference, else 0."""
    return int(any(r.status == "MISMATCH" for r in rows))


@hydra.main(config_path=".", config_name="config", version_base=None)
@recipe_main
def main(cfg) -> int:
    return exit_status(run(cfg))


if __name__ == "__main__":
    main()
