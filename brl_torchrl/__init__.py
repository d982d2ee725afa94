"""brl-torchrl: Bayesian reinforcement learning on TorchRL."""
__version__ = "0.1.0"
