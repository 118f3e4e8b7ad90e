"""controlkit.controllers: everything compare() can run."""

from .base import OpenLoop, ZeroInput
from .lqr import LQR

__all__ = ["LQR", "OpenLoop", "ZeroInput"]
