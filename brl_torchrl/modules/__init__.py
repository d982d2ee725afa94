"""Networks and tables for agents."""
from .bayesian_q import NormalGammaQTable
from .tabular import BoltzmannActionSelector, TabularQFunction, TabularValueFunction

__all__ = ["NormalGammaQTable", "TabularQFunction", "TabularValueFunction", "BoltzmannActionSelector"]
