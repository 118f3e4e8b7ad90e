"""controlkit.controllers: everything compare() can run."""

from .base import OpenLoop, ZeroInput
from .computed_torque import ComputedTorque, JointPD
from .lqr import LQR

__all__ = ["LQR", "ComputedTorque", "JointPD", "OpenLoop", "ZeroInput"]
