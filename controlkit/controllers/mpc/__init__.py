"""Gradient-based MPC on the CasADi plants: the OCP (`ocp`) and the receding-horizon controller (`nmpc`)."""

from .nmpc import NMPC, SOLVERS, NMPCConfig
from .ocp import OCP, LearnedModel, OCPConfig

__all__ = ["NMPC", "OCP", "SOLVERS", "LearnedModel", "NMPCConfig", "OCPConfig"]
