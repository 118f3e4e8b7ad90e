"""A fitted GP dynamics model's posterior: everything a predictor of it needs, as one public object.

`GPDynamicsModel.fit` (and ``load``) produce a `GPPosterior`; the approximate predictors
(`gp_approx`), the pathwise function samples (`gp_paths`) and the CasADi mean (`gp_casadi`) read it
and nothing private of the model. All quantities are per output GP and standardised (the targets
minus ``mu``, over ``sd``); a model turns standardised latent values into targets with
`GPDynamicsModel.latent_to_targets`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import torch

from .gp_cross import FastCross, dense_kernel

__all__ = ["GPPosterior", "PosteriorModel", "symmetric_kernel"]


def symmetric_kernel(kernel: Any, flip: torch.Tensor | None, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """Dense kernel matrix; with a reflection ``flip`` its odd part ½[k(x1, x2) - k(x1, R x2)]."""
    K = dense_kernel(kernel, x1, x2)
    if flip is not None:
        K = 0.5 * (K - dense_kernel(kernel, x1, x2 * flip))
    return K


@dataclass(frozen=True, eq=False)
class GPPosterior:
    """The exact posterior of m independent output GPs on their (padded) training sets.

    Attributes:
        Z: Training features (m, n, d), each output's subset padded to the longest one.
        Y: Standardised training targets (m, n).
        mask: Which of the n rows are data (m, n); padding rows are False.
        L: Cholesky factor of K + σ²I (m, n, n) (identity on the padding).
        alpha: (K + σ²I)⁻¹ Y (m, n), zero on the padding.
        Kinv: (K + σ²I)⁻¹ (m, n, n), zero on the padding.
        mu, sd: The targets' mean and scale (m,): target = latent · sd + mu (+ a prior mean).
        noise: The standardised noise variances σ² (m,).
        kernel: The fitted kernel (a gpytorch module, hyperparameters frozen).
        flip: The reflection R of an odd (mirror-symmetric) GP, None otherwise.
        fast: The kernel's cross-covariance evaluator on Z (`FastCross`).
        full: True when no output has padding rows (every GP keeps every point); a plain bool,
            so that predictors branch on it without reading a tensor (and compiled code does not break).
    """

    Z: torch.Tensor
    Y: torch.Tensor
    mask: torch.Tensor
    L: torch.Tensor
    alpha: torch.Tensor
    Kinv: torch.Tensor
    mu: torch.Tensor
    sd: torch.Tensor
    noise: torch.Tensor
    kernel: Any
    flip: torch.Tensor | None
    fast: FastCross
    full: bool

    @property
    def m(self) -> int:
        """Number of output GPs."""
        return int(self.Z.shape[0])

    @property
    def dim(self) -> int:
        """Feature dimension d."""
        return int(self.Z.shape[-1])

    def k(self, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        """Dense kernel matrix of the output GPs (the odd part for an odd GP)."""
        return symmetric_kernel(self.kernel, self.flip, x1, x2)


class PosteriorModel(Protocol):
    """What the function samples need of a fitted model (`GPDynamicsModel` is one)."""

    nx: int
    nu: int
    m: int
    dim: int
    states: Any
    target: Any
    config: Any

    @property
    def posterior(self) -> GPPosterior | None:
        """The fitted posterior (None before fitting)."""

    @property
    def approximation(self) -> str:
        """``"exact"`` or the approximate predictor's kind."""

    def features(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """GP input features of states and inputs."""

    def latent_to_targets(self, latent: torch.Tensor, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Standardised latent values (m, P) -> targets (P, m)."""
