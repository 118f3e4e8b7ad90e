"""The estimator contract and helpers shared by every estimator."""

from __future__ import annotations

import logging
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.errors import ConfigError, ShapeError, as_array

__all__ = ["Estimator", "check_covariance", "check_measurement", "estimated_velocities"]

log = logging.getLogger(__name__)


class Estimator(Protocol):
    """A state estimator: ``reset(x0, P0)`` then ``update(y, u) -> x_hat`` once per sample.

    ``update(y_k, u_{k-1})`` first propagates the previous estimate with the input applied over
    the last period (skipped on the first call after ``reset``), then corrects with y_k.
    """

    def reset(self, x0: NDArray[np.float64], P0: NDArray[np.float64] | None = None) -> None:
        """Start from the prior mean x0 (nx,) and covariance P0 (nx, nx)."""

    def update(self, y: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Estimate (nx,) after the measurement y (ny,) and the previous input u (nu,)."""
        ...


def check_covariance(name: str, P: ArrayLike, n: int, *, allow_psd: bool = False) -> NDArray[np.float64]:
    """A symmetric positive-definite (or semi-definite with ``allow_psd``) (n, n) matrix."""
    P = np.atleast_2d(as_array(name, np.atleast_2d(np.asarray(P, dtype=np.float64)), (n, n)))
    if not np.allclose(P, P.T, rtol=1e-10, atol=1e-14):
        raise ConfigError(f"{name} must be symmetric, got max |P - Pᵀ| = {np.abs(P - P.T).max():.3g}")
    w = np.linalg.eigvalsh((P + P.T) / 2)
    if (w.min() < 0 and allow_psd and w.min() < -1e-12 * max(1.0, w.max())) or (not allow_psd and w.min() <= 0):
        kind = "positive semi-definite" if allow_psd else "positive definite"
        raise ConfigError(f"{name} must be {kind}, smallest eigenvalue is {w.min():.3g}")
    return (P + P.T) / 2


def check_measurement(y: ArrayLike, ny: int, names: tuple[str, ...]) -> tuple[NDArray[np.float64], bool]:
    """(y as float64 (ny,), finite?) — wrong sizes raise, NaN/inf are reported, not raised."""
    arr = np.atleast_1d(np.asarray(y, dtype=np.float64))
    if arr.shape != (ny,):
        raise ShapeError(f"y has shape {arr.shape}, expected ({ny},) for measured outputs {names}")
    return arr, bool(np.all(np.isfinite(arr)))


def estimated_velocities(measurement: Any, name: str) -> list[tuple[int, int, int]]:
    """(position state, velocity state, column of the position in y) for every unmeasured velocity.

    Raises:
        ConfigError: a velocity's position is not measured, or a state is neither measured nor the
            velocity of a measured position (``name`` prefixes the message).
    """
    states = measurement.states
    meas = list(measurement.measured)
    pairs = []
    for p, v in states.velocity_pairs():
        if states.names[v] in meas:
            continue
        if states.names[p] not in meas:
            raise ConfigError(f"{name}: velocity {states.names[v]!r} cannot be estimated, its position "
                              f"{states.names[p]!r} is not measured (measured: {measurement.measured})")
        pairs.append((p, v, meas.index(states.names[p])))
    covered = set(measurement.indices) | {v for _, v, _ in pairs}
    missing = [states.names[i] for i in range(len(states)) if i not in covered]
    if missing:
        raise ConfigError(f"{name}: states {missing} are neither measured nor velocities of measured positions")
    return pairs
