"""controlkit.models: learned dynamics (GPs on gpytorch, neural-network ensembles)."""

from .base import DynamicsModel, rollout_mean, rollout_samples
from .casadi_torch import CasadiTorch
from .ensemble import EnsembleConfig, EnsembleDynamicsModel
from .gp import GPConfig, GPDynamicsModel, GPFunctionSamples, PhysicsPrior, SODConfig
from .gp_casadi import gp_mean_function
from .kernels import KernelConfig, PolynomialKernel, make_kernel

__all__ = [
    "CasadiTorch",
    "DynamicsModel",
    "EnsembleConfig",
    "EnsembleDynamicsModel",
    "GPConfig",
    "GPDynamicsModel",
    "GPFunctionSamples",
    "KernelConfig",
    "PhysicsPrior",
    "PolynomialKernel",
    "SODConfig",
    "gp_mean_function",
    "make_kernel",
    "rollout_mean",
    "rollout_samples",
]
