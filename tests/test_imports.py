"""Architecture checks on the import graph of the source trees, built by parsing every ``.py`` file
with :mod:`ast` (module-level and function-level imports alike, plus ``importlib.import_module`` /
``__import__`` calls on a literal or f-string name), so nothing is imported:

* the dependency direction is ``brl_recipes -> brl_envs -> brl_torchrl``: no module of ``brl_torchrl``
  imports ``brl_envs`` or ``brl_recipes``;
* the top-level sub-packages and modules of ``brl_torchrl`` (``brl_torchrl.X``; the package's own
  ``__init__`` is the node ``brl_torchrl``) import each other without a cycle;
* no shipped source file outside ``brl_torchrl/beliefs/`` reads a private attribute of a belief
  (``belief._x`` or ``self.b._x``).
"""
from __future__ import annotations

import ast
import re
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# import name -> source folder
TREES = {"brl_torchrl": ROOT / "brl_torchrl", "brl_envs": ROOT / "envs"}
# the shipped source scanned for private belief attributes (tests are white-box and not scanned)
SOURCE_DIRS = [ROOT / "brl_torchrl", ROOT / "envs", ROOT / "recipes", ROOT / "benchmarks"]
FORBIDDEN_FROM_TORCHRL = ("brl_envs", "brl_recipes")
PRIVATE_BELIEF = re.compile(r"belief\._[a-z]|\.b\._[a-z]")


def _module_name(top: str, tree: Path, path: Path) -> str:
    parts = [top, *path.relative_to(tree).with_suffix("").parts]
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _source_modules() -> dict[str, Path]:
    modules = {}
    for top, tree in TREES.items():
        for path in sorted(tree.rglob("*.py")):
            if "__pycache__" not in path.parts:
                modules[_module_name(top, tree, path)] = path
    return modules


MODULES = _source_modules()


def _dynamic_name(call: ast.Call) -> str | None:
    """The (leading literal part of the) module name of ``importlib.import_module("...")`` /
    ``__import__("...")``, or None."""
    func = call.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    if name not in ("import_module", "__import__") or not call.args:
        return None
    arg = call.args[0]
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        text = arg.value
    elif isinstance(arg, ast.JoinedStr) and arg.values and isinstance(arg.values[0], ast.Constant):
        text = str(arg.values[0].value)
    else:
        return None
    text = text.split("{")[0].rstrip(".")
    return text if text and not text.startswith(".") else None


def _imports(module: str, path: Path) -> list[tuple[str, int]]:
    """``(absolute imported module, line)`` of every import in the file, at any nesting level."""
    is_package = path.name == "__init__.py"
    package = module.split(".") if is_package else module.split(".")[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            # `from pkg import sub` imports the submodule pkg.sub when there is one
            subs = [f"{target}.{alias.name}" for alias in node.names if f"{target}.{alias.name}" in MODULES]
            out += [(name, node.lineno) for name in subs] or [(target, node.lineno)]
        elif isinstance(node, ast.Call):
            name = _dynamic_name(node)
            if name:
                out.append((name, node.lineno))
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _where(module: str, line: int) -> str:
    return f"{MODULES[module].relative_to(ROOT)}:{line}"


def _node(module: str) -> str | None:
    """``brl_torchrl.X`` of a module of brl_torchrl (``brl_torchrl`` for the package itself), else None."""
    parts = module.split(".")
    if parts[0] != "brl_torchrl":
        return None
    return ".".join(parts[:2])


def _find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One directed cycle ``[a, b, ..., a]`` of the graph, or None."""
    state: dict[str, int] = {}  # 1: on the DFS stack, 2: done
    stack: list[str] = []

    def visit(u):
        state[u] = 1
        stack.append(u)
        for v in sorted(edges.get(u, ())):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state:
                found = visit(v)
                if found:
                    return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(edges):
        if u not in state:
            found = visit(u)
            if found:
                return found
    return None


def _subpackage_edges():
    edges: dict[str, set[str]] = defaultdict(set)
    evidence: dict[tuple[str, str], list[str]] = defaultdict(list)
    for module, imports in GRAPH.items():
        src = _node(module)
        if src is None:
            continue
        for target, line in imports:
            dst = _node(target)
            if dst is None or dst == src:
                continue
            edges[src].add(dst)
            evidence[src, dst].append(_where(module, line))
    return edges, evidence


def test_graph_is_built():
    assert "brl_torchrl.planning.goal_search" in MODULES and "brl_envs.tabular_env" in MODULES
    assert any(target.startswith("brl_torchrl") for target, _ in GRAPH["brl_envs.tabular_env"])
    # function-level imports are seen too
    assert any(target == "brl_torchrl.policies._bfs3_numba" for target, _ in GRAPH["brl_torchrl.policies.bfs3"])


def test_find_cycle_reports_a_cycle():
    assert _find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert _find_cycle({"a": {"b"}, "b": {"c"}}) is None


def test_brl_torchrl_does_not_import_envs_or_recipes():
    bad = [f"{_where(module, line)}: {module} imports {target}"
           for module, imports in sorted(GRAPH.items()) if module.split(".")[0] == "brl_torchrl"
           for target, line in sorted(imports, key=lambda item: item[1])
           if target.split(".")[0] in FORBIDDEN_FROM_TORCHRL]
    assert not bad, "dependency direction is brl_recipes -> brl_envs -> brl_torchrl; found:\n" + "\n".join(bad)


def test_no_cycle_among_brl_torchrl_subpackages():
    edges, evidence = _subpackage_edges()
    cycle = _find_cycle(edges)
    if cycle:
        steps = [f"  {a} -> {b}: {', '.join(evidence[a, b])}" for a, b in zip(cycle[:-1], cycle[1:], strict=True)]
        pytest.fail("import cycle among brl_torchrl sub-packages: " + " -> ".join(cycle) + "\n" + "\n".join(steps))


def test_no_private_belief_access_outside_beliefs():
    beliefs = ROOT / "brl_torchrl" / "beliefs"
    bad = []
    for folder in SOURCE_DIRS:
        for path in sorted(folder.rglob("*.py")):
            if beliefs in path.parents or "__pycache__" in path.parts:
                continue
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if PRIVATE_BELIEF.search(line):
                    bad.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not bad, "private belief attributes read outside brl_torchrl/beliefs/:\n" + "\n".join(bad)
