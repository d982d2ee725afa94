"""Networks and tables for agents."""
from .tabular import BoltzmannActionSelector, TabularQFunction, TabularValueFunction

__all__ = ["TabularQFunction", "TabularValueFunction", "BoltzmannActionSelector"]
