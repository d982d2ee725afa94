"""The ``brl`` command: ``brl list`` shows the recipes, ``brl run NAME [key=value ...]`` runs one
with Hydra-style overrides (``brl run`` alone runs the default recipe). A thin front over the
recipes' ``@hydra.main`` scripts (``python recipes/NAME/NAME.py``): the same config, and the same run
directory with its ``.hydra/`` snapshot (``config.yaml``, ``overrides.yaml``). It lives with the recipes
(``brl_recipes``): the library ``brl_torchrl`` never imports them."""
from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

__all__ = ["main", "list_recipes", "load_config", "DEFAULT_RECIPE"]

DEFAULT_RECIPE = "classical"


def _recipes_root() -> Path:
    return Path(__file__).resolve().parent


def list_recipes() -> dict[str, str]:
    """Recipe name -> first line of its docstring."""
    out = {}
    for folder in sorted(p for p in _recipes_root().iterdir() if p.is_dir()):
        script = folder / f"{folder.name}.py"
        if script.exists() and (folder / "config.yaml").exists():
            module = importlib.import_module(f"brl_recipes.{folder.name}.{folder.name}")
            doc = (module.__doc__ or "").strip().splitlines()
            out[folder.name] = doc[0] if doc else ""
    return out


def load_config(name: str, overrides: list[str] | None = None):
    """Compose a recipe's Hydra config with ``key=value`` overrides."""
    from hydra import compose, initialize_config_dir

    from brl_torchrl.results import register_resolvers

    register_resolvers()  # the configs' ${generate_exp_name:...} and ${for_agent:...}
    recipes = list_recipes()
    if name not in recipes:
        raise ValueError(f"unknown recipe {name!r}; available: {', '.join(recipes)}")
    config_dir = str(_recipes_root() / name)
    with initialize_config_dir(config_dir=config_dir, version_base=None):
        return compose(config_name="config", overrides=list(overrides or []))


def run_recipe(name: str, overrides: list[str] | None = None) -> int:
    """Run recipe ``name``; returns its exit status (non-zero: a reproduced value mismatched its
    reference, for the recipes that check one)."""
    cfg = load_config(name, overrides)
    module = importlib.import_module(f"brl_recipes.{name}.{name}")
    result = module.run(cfg, overrides=list(overrides or []))
    status = getattr(module, "exit_status", None)
    return int(status(result)) if status is not None else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="brl", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="list the recipes")
    run = sub.add_parser("run", help="run a recipe: brl run NAME [key=value ...]")
    run.add_argument("name", nargs="?", default=DEFAULT_RECIPE)
    run.add_argument("overrides", nargs="*", help="Hydra-style overrides, e.g. epsilon=1e-8")
    args = parser.parse_args(argv)
    if args.command == "list":
        for name, doc in list_recipes().items():
            mark = " (default)" if name == DEFAULT_RECIPE else ""
            sys.stdout.write(f"{name}{mark}: {doc}\n")
        return 0
    if "=" in args.name:  # `brl run key=value` runs the default recipe
        args.overrides.insert(0, args.name)
        args.name = DEFAULT_RECIPE
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        status = run_recipe(args.name, args.overrides)
    except (ValueError, HydraException, OmegaConfBaseException) as err:
        sys.stderr.write(f"brl run {args.name}: error: {_one_paragraph(err)}\n")
        return 2
    if status:
        sys.stderr.write(f"brl run {args.name}: a reproduced value mismatches its reference "
                         f"(exit status {status})\n")
    return status


def _one_paragraph(err: Exception) -> str:
    """Hydra / OmegaConf messages carry a key / object-type / search-path trailer: keep the first
    paragraph, and a missing group option's list of the available ones."""
    text = str(err)
    head = text.split("\n\n")[0].strip()
    if "\n\nAvailable options in " in text:
        block = text.split("\n\nAvailable options in ", 1)[1].split("Config search path:")[0]
        group, _, options = block.partition(":")
        head += f"; available in {group}: " + ", ".join(o.strip() for o in options.split() if o.strip())
    return head


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
