r"""Kernels as gpytorch modules: SE with ARD (gpytorch's), MC-PILCO's polynomial kernel, their sum.

The polynomial kernel of degree d (Amadio et al., IEEE T-RO 2022, eq. for P^(d)) is a product of
d linear kernels on the input augmented with a constant,

.. math::
    k_{P^{(d)}}(x, x') = \prod_{r=1}^{d} \tilde x^T \Sigma_r \tilde x', \qquad \tilde x = [1, x],

with each Σ_r diagonal and positive (trainable). Expanded, it is a weighted sum of all monomials
of degree ≤ d — which is *not* gpytorch's ``PolynomialKernel`` ((xᵀx' + c)^d with one scale).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import gpytorch
import torch
from gpytorch.constraints import Positive

from ..core.errors import ConfigError, check_int

__all__ = ["KernelConfig", "PolynomialKernel", "make_kernel"]


class PolynomialKernel(gpytorch.kernels.Kernel):
    """Product of ``degree`` linear kernels on [1, x] with per-input positive weights.

    Args:
        degree: d >= 1.
        ard_num_dims: Input dimension.
        batch_shape: Batch of independent kernels (one per output).
    """

    has_lengthscale = False

    def __init__(self, degree: int, ard_num_dims: int, batch_shape: torch.Size | None = None, **kwargs) -> None:
        batch_shape = torch.Size() if batch_shape is None else torch.Size(batch_shape)
        super().__init__(batch_shape=batch_shape, **kwargs)
        self.degree = check_int("degree", degree, low=1)
        self.dim = check_int("ard_num_dims", ard_num_dims, low=1)
        self.register_parameter("raw_weights", torch.nn.Parameter(torch.zeros(*batch_shape, degree, 1 + ard_num_dims)))
        self.register_constraint("raw_weights", Positive())

    @property
    def weights(self) -> torch.Tensor:
        """Σ_r diagonals, shape (*batch, degree, 1 + d); column 0 weighs the constant."""
        return self.raw_weights_constraint.transform(self.raw_weights)

    @weights.setter
    def weights(self, value: torch.Tensor) -> None:
        value = torch.as_tensor(value, dtype=self.raw_weights.dtype).expand_as(self.raw_weights)
        self.initialize(raw_weights=self.raw_weights_constraint.inverse_transform(value))

    def forward(self, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False, **params) -> torch.Tensor:
        """Dense kernel matrix (*batch, n1, n2), or its diagonal with ``diag``."""
        w = self.weights  # (*b, d, 1+D)
        out = None
        for r in range(self.degree):
            wr = w[..., r, :]
            w0, wx = wr[..., :1], wr[..., 1:]  # (*b, 1), (*b, D)
            if diag:
                lin = w0 + ((x1 * x1) * wx.unsqueeze(-2)).sum(-1)
            else:
                lin = w0.unsqueeze(-1) + (x1 * wx.unsqueeze(-2)) @ x2.transpose(-2, -1)
            out = lin if out is None else out * lin
        return out


@dataclass(frozen=True, kw_only=True)
class KernelConfig:
    """Which kernel each output GP uses, and which hyperparameters are trained.

    Attributes:
        kind: ``"se"``, ``"poly"`` or ``"se+poly"``.
        degree: Polynomial degree (for ``poly`` kinds).
        train_lengthscale: Train the SE lengthscales.
        train_outputscale: Train the SE amplitude (MC-PILCO keeps it fixed at 1).
        train_poly: Train the polynomial weights.
        outputscale_init: Initial SE amplitude (on standardised targets).
    """

    kind: Literal["se", "poly", "se+poly"] = "se+poly"
    degree: int = 2
    train_lengthscale: bool = True
    train_outputscale: bool = True
    train_poly: bool = True
    outputscale_init: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ("se", "poly", "se+poly"):
            raise ConfigError(f"kernel kind must be 'se', 'poly' or 'se+poly', got {self.kind!r}")
        check_int("degree", self.degree, low=1)
        if self.outputscale_init <= 0:
            raise ConfigError(f"outputscale_init must be > 0, got {self.outputscale_init}")

    @property
    def label(self) -> str:
        """Short name: SE, P(2), SE+P(2)."""
        return {"se": "SE", "poly": f"P({self.degree})", "se+poly": f"SE+P({self.degree})"}[self.kind]


def make_kernel(config: KernelConfig, dim: int, batch_shape: torch.Size) -> gpytorch.kernels.Kernel:
    """Build the (batched) kernel module described by ``config`` for ``dim`` inputs."""
    parts = []
    if config.kind in ("se", "se+poly"):
        se = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=dim, batch_shape=batch_shape),
                                          batch_shape=batch_shape)
        se.outputscale = torch.full(batch_shape, config.outputscale_init)
        se.base_kernel.raw_lengthscale.requires_grad_(config.train_lengthscale)
        se.raw_outputscale.requires_grad_(config.train_outputscale)
        parts.append(se)
    if config.kind in ("poly", "se+poly"):
        poly = PolynomialKernel(config.degree, dim, batch_shape=batch_shape)
        poly.raw_weights.requires_grad_(config.train_poly)
        parts.append(poly)
    return parts[0] if len(parts) == 1 else gpytorch.kernels.AdditiveKernel(*parts)
