"""wat: action-driven stochastic human motion prediction (WAT, CVPR 2022) and its baselines."""

__version__ = "0.1.0"
