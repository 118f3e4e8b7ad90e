"""The learned-dynamics contract shared by GP and neural-network models."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import torch
from numpy.typing import ArrayLike

from ..core.errors import ShapeError

__all__ = ["DynamicsModel", "Policy", "rollout_mean", "rollout_samples"]

#: A policy for particles: (x (P, nx), step k) -> u (P, nu).
Policy = Callable[[torch.Tensor, int], torch.Tensor]


class DynamicsModel(Protocol):
    """A learned one-step model x⁺ ~ p(x⁺ | x, u).

    ``fit`` trains on transitions; ``predict`` returns the next-state mean and variance (P, nx)
    for particles; ``sample`` a reparameterised draw, differentiable in x, u (and so in the
    parameters of a policy that produced u).
    """

    nx: int
    nu: int

    def fit(self, X: ArrayLike, U: ArrayLike, X_next: ArrayLike, *, generator: Any = None,
            warm_start: bool = False) -> DynamicsModel:
        """Train on X (N, nx), U (N, nu), X_next (N, nx).

        ``generator``: a ``torch.Generator`` for the fit's own random choices (a model that draws
        from a seed of its own ignores it); ``warm_start``: continue from the current parameters
        (a refit; a model that always restarts, or always tries both, ignores it).
        """
        ...

    def predict(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance of x⁺, each (P, nx)."""
        ...

    def sample(self, x: torch.Tensor, u: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Reparameterised x⁺ (P, nx) from standard-normal noise ``eps`` (P, n_outputs)."""
        ...

    @property
    def n_outputs(self) -> int:
        """Number of independent noise channels a sample needs."""
        ...


def _inputs(model: DynamicsModel, policy: Policy | ArrayLike, x: torch.Tensor, k: int) -> torch.Tensor:
    if callable(policy):
        u = policy(x, k)
    else:
        U = torch.as_tensor(np.asarray(policy), dtype=x.dtype)
        u = U[k].expand(x.shape[0], model.nu)
    if u.shape != (x.shape[0], model.nu):
        raise ShapeError(f"policy returned shape {tuple(u.shape)} at step {k}, expected ({x.shape[0]}, {model.nu})")
    return u


def rollout_mean(model: DynamicsModel, x0: ArrayLike, policy: Policy | ArrayLike, horizon: int) -> torch.Tensor:
    """Deterministic rollout propagating the mean only: (horizon+1, nx)."""
    x = torch.as_tensor(np.asarray(x0, dtype=np.float64)).reshape(1, model.nx)
    out = [x[0]]
    for k in range(horizon):
        x, _ = model.predict(x, _inputs(model, policy, x, k))
        out.append(x[0])
    return torch.stack(out)


def rollout_samples(model: DynamicsModel, x0: torch.Tensor, policy: Policy | ArrayLike, horizon: int,
                    generator: torch.Generator) -> torch.Tensor:
    """Particles through the model with reparameterised samples: (horizon+1, P, nx).

    Differentiable with respect to x0 and anything the policy depends on.
    """
    if x0.ndim != 2 or x0.shape[1] != model.nx:
        raise ShapeError(f"x0 has shape {tuple(x0.shape)}, expected (P, {model.nx})")
    x = x0
    out = [x]
    for k in range(horizon):
        u = _inputs(model, policy, x, k)
        eps = torch.randn(x.shape[0], model.n_outputs, generator=generator, dtype=x.dtype)
        x = model.sample(x, u, eps)
        out.append(x)
    return torch.stack(out)
