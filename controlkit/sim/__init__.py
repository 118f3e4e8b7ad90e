"""controlkit.sim: plant -> data."""

from .simulator import Simulator

__all__ = ["Simulator"]
