"""dicc-stereo: DICC stereo network, baselines and the RDS robustness suite."""

__version__ = "0.1.0"
