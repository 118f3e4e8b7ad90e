"""controlkit: model-based control on shared plants."""

__version__ = "0.1.0"
