"""Task distributions ``p(M)`` over tabular MDPs: the prior types live in :mod:`brl_torchrl.priors`
(the agents build posteriors from them); the environment suite uses and re-exports them."""
from brl_torchrl.priors import (
    BetaRewards,
    DirichletMDPPrior,
    GoalPrior,
    NormalGammaRewards,
    TabularPrior,
    successor_form,
)

__all__ = [
    "TabularPrior",
    "DirichletMDPPrior",
    "GoalPrior",
    "BetaRewards",
    "NormalGammaRewards",
    "successor_form",
]
