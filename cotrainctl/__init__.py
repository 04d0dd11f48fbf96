"""cotrainctl: declarative experiment management for sim-and-real cotraining of diffusion policies."""

__version__ = "0.1.0"
