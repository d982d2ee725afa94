"""The runnable examples in the docstrings run and give the values they show.

Every module of ``brl_torchrl`` and ``brl_envs`` (the ``envs/`` folder) whose source has a ``>>>``
example is discovered with :func:`pkgutil.walk_packages` and its doctests are run, one test per module
(so a failure names the module). Modules without examples -- the private ``_*_numba.py`` kernels
among them -- are not collected.
"""
import doctest
import importlib
import importlib.util
import pkgutil

import pytest

PACKAGES = ("brl_torchrl", "brl_envs", "brl_recipes")

# Modules whose examples are known to fail, with the reason; the owner of the module removes the entry
# once its docstrings are fixed.
EXPECTED_FAILURES: dict[str, str] = {}


def _discover():
    """``(module names with examples, {package: import error})`` of the source trees of PACKAGES."""
    names, errors = [], {}

    def onerror(name):  # a (sub)package that does not import must fail loudly, not vanish
        errors.setdefault(name, "import failed during discovery")

    for top in PACKAGES:
        try:
            package = importlib.import_module(top)
        except Exception as exc:  # reported by test_discovery
            errors[top] = repr(exc)
            continue
        candidates = [top] + [info.name for info in
                              pkgutil.walk_packages(package.__path__, top + ".", onerror=onerror)]
        for name in candidates:
            try:
                spec = importlib.util.find_spec(name)
            except Exception as exc:
                errors[name] = repr(exc)
                continue
            if spec is None or not spec.origin or not spec.origin.endswith(".py"):
                continue
            with open(spec.origin, encoding="utf-8") as f:
                if ">>>" in f.read():
                    names.append(name)
    return sorted(names), errors


MODULES, DISCOVERY_ERRORS = _discover()


def _params():
    out = []
    for name in MODULES:
        marks = [pytest.mark.skip(reason=EXPECTED_FAILURES[name])] if name in EXPECTED_FAILURES else []
        out.append(pytest.param(name, marks=marks, id=name))
    return out


def test_discovery():
    assert not DISCOVERY_ERRORS, f"modules that could not be imported for doctest discovery: {DISCOVERY_ERRORS}"
    assert "brl_torchrl.passive" in MODULES
    assert any(name.startswith("brl_envs.") for name in MODULES)
    stale = sorted(set(EXPECTED_FAILURES) - set(MODULES))
    assert not stale, f"EXPECTED_FAILURES names modules without examples (or gone): {stale}"


@pytest.mark.parametrize("name", _params())
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has '>>>' in its source but doctest finds no examples"
    assert result.failed == 0, f"{name}: {result.failed} of {result.attempted} doctest examples failed"
