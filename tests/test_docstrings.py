"""The runnable examples in the public docstrings run and give the values they show."""
import doctest
import importlib

import pytest

MODULES = [
    "brl_torchrl.planning.mdp",
    "brl_torchrl.planning.solvers",
    "brl_envs.priors",
    "brl_envs.tabular_env",
    "brl_envs.gym_env",
    "brl_envs.domains.chains",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
