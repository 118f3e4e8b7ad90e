"""A nominal CasADi plant as a GP dynamics model's prior mean."""

from __future__ import annotations

from typing import Any

import torch

from ..core.plant import DiscretizationSpec, SymbolicPlant
from .casadi_torch import CasadiTorch

__all__ = ["PhysicsPrior"]


class PhysicsPrior:
    """A nominal CasADi plant as the GP's prior mean: the GP learns the residual.

    Args:
        plant: The plant with nominal (possibly wrong) parameters.
        spec: Its discretisation at the model's sampling time.
        compile: Evaluate the discrete map as compiled C (`CasadiTorch` ``compile=True``; the same
            function, several times faster than CasADi's virtual machine inside particle rollouts).
    """

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec, *, compile: bool = False) -> None:
        self.plant, self.spec = plant, spec
        self.step = CasadiTorch(plant.discretize(spec), compile=compile)

    def __call__(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Nominal next state (P, nx), differentiable through CasADi's reverse mode."""
        return self.step(x, u)

    def describe(self) -> dict[str, Any]:
        """What the prior is (for the saved config)."""
        return {"plant": type(self.plant).__name__, "params": self.plant.params.to_dict(),
                "dt": self.spec.dt, "scheme": self.spec.scheme, "substeps": self.spec.substeps,
                "compiled": self.step.compiled}
