"""controlkit.models: learned dynamics (GPs on gpytorch, neural-network ensembles).

The names below are loaded on first use, so that importing one module of the package (the
torch-only `casadi_torch`, say) does not import gpytorch.
"""

from __future__ import annotations

from ..core.lazy import lazy_getattr

_WHERE = {
    "CasadiTorch": "casadi_torch",
    "DynamicsModel": "base", "rollout_mean": "base", "rollout_samples": "base",
    "EnsembleConfig": "ensemble", "EnsembleDynamicsModel": "ensemble",
    "GPConfig": "gp", "GPDynamicsModel": "gp", "GPFunctionSamples": "gp", "PhysicsPrior": "gp", "SODConfig": "gp",
    "gp_mean_function": "gp_casadi", "GPLinearization": "gp_linearize",
    "KernelConfig": "kernels", "PolynomialKernel": "kernels", "make_kernel": "kernels",
}

__all__ = sorted(_WHERE)


__getattr__ = lazy_getattr(__name__, _WHERE, globals())
