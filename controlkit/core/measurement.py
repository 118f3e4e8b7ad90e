"""Which states are measured, and with how much noise: declared once, shared by simulator and estimators."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigError, as_vector
from .signals import SignalSpec

__all__ = ["MeasurementModel"]


@dataclass(frozen=True)
class MeasurementModel:
    """Linear selection of states plus independent Gaussian noise: y = C x + v, v ~ N(0, diag(std²)).

    Args:
        states: The plant's state signals.
        measured: Names of the measured states, in output order.
        noise_std: Noise standard deviation per measured state (scalar broadcasts), >= 0.
    """

    states: SignalSpec
    measured: tuple[str, ...]
    noise_std: NDArray[np.float64]

    def __init__(self, states: SignalSpec, measured: Sequence[str] | None = None,
                 noise_std: ArrayLike = 0.0) -> None:
        measured = tuple(states.names if measured is None else measured)
        idx = states.indices(measured)  # raises on unknown names
        if len(set(idx)) != len(idx):
            raise ConfigError(f"measured states must be distinct, got {measured}")
        std = np.broadcast_to(np.asarray(noise_std, dtype=np.float64), (len(measured),)).copy()
        std = as_vector("noise_std", std, len(measured))
        if np.any(std < 0):
            raise ConfigError(f"noise_std must be >= 0, got {std}")
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "measured", measured)
        object.__setattr__(self, "noise_std", std)

    @property
    def indices(self) -> tuple[int, ...]:
        """State indices of the outputs."""
        return self.states.indices(self.measured)

    @property
    def ny(self) -> int:
        """Number of outputs."""
        return len(self.measured)

    @property
    def C(self) -> NDArray[np.float64]:
        """Output matrix (ny, nx)."""
        C = np.zeros((self.ny, len(self.states)))
        C[np.arange(self.ny), list(self.indices)] = 1.0
        return C

    @property
    def R(self) -> NDArray[np.float64]:
        """Noise covariance (ny, ny)."""
        return np.diag(self.noise_std**2)

    @property
    def is_full_state(self) -> bool:
        """All states measured, in the plant's order."""
        return self.indices == tuple(range(len(self.states)))

    def measure(self, x: ArrayLike, rng: np.random.Generator | None) -> NDArray[np.float64]:
        """Y (ny,) for a state x (nx,); noise needs ``rng`` unless every std is zero."""
        x = as_vector("x", x, len(self.states))
        y = x[list(self.indices)]
        if np.any(self.noise_std > 0):
            if rng is None:
                raise ValueError("measurement noise is set, so measure() needs an rng (np.random.Generator)")
            y = y + self.noise_std * rng.standard_normal(self.ny)
        return y
