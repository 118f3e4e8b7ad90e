"""Simple controllers: zero input and open-loop sequences."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.errors import as_array
from .kind import ControllerKind

__all__ = ["ZERO", "OpenLoop", "ZeroInput"]


class ZeroInput:
    """u = 0 (nu,)."""

    def __init__(self, nu: int) -> None:
        self.nu = int(nu)

    def reset(self, *, seed: int | None = None) -> None:
        """Nothing to reset (``seed`` is unused: no randomness)."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Zero input."""
        return np.zeros(self.nu)


class OpenLoop:
    """Plays a fixed input sequence U (T, nu), one row per control step of length ``dt``."""

    def __init__(self, U: ArrayLike, dt: float) -> None:
        self.U = as_array("U", U, (None, None))
        self.dt = float(dt)

    def reset(self, *, seed: int | None = None) -> None:
        """Nothing to reset (the sequence is indexed by time)."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """The row for step round(t / dt)."""
        k = round(t / self.dt)
        if not 0 <= k < self.U.shape[0]:
            raise IndexError(f"open-loop sequence has {self.U.shape[0]} steps, asked for step {k}")
        return self.U[k].copy()


def _zero(plant, sim, task, rng):
    return ZeroInput(sim.nu)


#: The ``zero`` kind: u = 0, the do-nothing baseline.
ZERO = ControllerKind("zero", _zero, description="u = 0: the do-nothing baseline")
