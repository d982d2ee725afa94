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
    "brl_torchrl.planning.bandits",
    "brl_torchrl.planning.bayes_adaptive",
    "brl_torchrl.beliefs.dirichlet",
    "brl_torchrl.beliefs.bonus",
    "brl_torchrl.policies.model_based",
    "brl_torchrl.policies.bamcp",
    "brl_torchrl.policies.bfs3",
    "brl_torchrl.policies.beetle",
    "brl_torchrl.planning.beetle",
    "brl_torchrl.losses.td",
    "brl_torchrl.losses.bayesian_q",
    "brl_torchrl.modules.tabular",
    "brl_torchrl.modules.varibad",
    "brl_torchrl.beliefs.vae",
    "brl_torchrl.losses.varibad",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0
