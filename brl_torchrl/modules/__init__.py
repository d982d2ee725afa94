"""Networks and tables for agents."""
from .bayesian_q import NormalGammaQTable, expected_excess, student_t_cdf
from .tabular import BoltzmannActionSelector, TabularQFunction, TabularValueFunction
from .varibad import (
    GridCellOneHot,
    MultiHeadBernoulliRewardDecoder,
    RewardRegressionDecoder,
    StateTransitionDecoder,
    TaskDecoder,
    TrajectoryEncoder,
    grid_cell_index,
    mlp,
)
from .pearl import ContextEncoder, posterior_from_statistics, prior_kl, product_of_gaussians, sample_latent
from .vae_belief import VAEBeliefModule
from .direct import DirectTensorDictModule
from .noisy_episodes import NoisyFirstEpisodes

__all__ = [
    "NormalGammaQTable", "student_t_cdf", "expected_excess",
    "TabularQFunction", "TabularValueFunction", "BoltzmannActionSelector",
    "TrajectoryEncoder", "MultiHeadBernoulliRewardDecoder", "RewardRegressionDecoder",
    "StateTransitionDecoder", "TaskDecoder", "GridCellOneHot", "grid_cell_index", "mlp", "VAEBeliefModule",
    "ContextEncoder", "product_of_gaussians", "posterior_from_statistics", "prior_kl", "sample_latent",
    "DirectTensorDictModule", "NoisyFirstEpisodes",
]
