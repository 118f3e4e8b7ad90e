"""controlkit.models: learned dynamics (GPs on gpytorch, neural-network ensembles).

The names below are loaded on first use, so that importing one module of the package (the
torch-only `casadi_torch`, say) does not import gpytorch.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "CasadiTorch": "casadi_torch",
    "DynamicsModel": "base", "rollout_mean": "base", "rollout_samples": "base",
    "EnsembleConfig": "ensemble", "EnsembleDynamicsModel": "ensemble",
    "GPConfig": "gp", "GPDynamicsModel": "gp", "GPFunctionSamples": "gp", "PhysicsPrior": "gp", "SODConfig": "gp",
    "gp_mean_function": "gp_casadi",
    "KernelConfig": "kernels", "PolynomialKernel": "kernels", "make_kernel": "kernels",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'controlkit.models' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
