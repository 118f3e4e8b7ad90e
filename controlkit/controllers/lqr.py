"""Discrete LQR on the plant's discretised linearisation (python-control)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.errors import SolverError, as_array
from ..core.plant import DiscretizationSpec, SymbolicPlant

__all__ = ["LQR"]


class LQR:
    r"""State feedback :math:`u = u_{eq} - K\,(x - x_{eq})` with angle errors wrapped to (-π, π].

    Args:
        K: Gain (nu, nx).
        x_eq: Operating state (nx,).
        u_eq: Operating input (nu,).
        angle_indices: States whose error is wrapped.
        u_low: Optional lower input bound (nu,).
        u_high: Optional upper input bound (nu,).
    """

    def __init__(self, K: ArrayLike, x_eq: ArrayLike, u_eq: ArrayLike, *,
                 angle_indices: Sequence[int] = (), u_low: ArrayLike | None = None,
                 u_high: ArrayLike | None = None) -> None:
        self.K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        nu, nx = self.K.shape
        self.x_eq = as_array("x_eq", x_eq, (nx,))
        self.u_eq = as_array("u_eq", u_eq, (nu,))
        self.angle_indices = tuple(angle_indices)
        self.u_low = None if u_low is None else np.asarray(u_low, float)
        self.u_high = None if u_high is None else np.asarray(u_high, float)

    @classmethod
    def from_plant(cls, plant: SymbolicPlant, x_eq: ArrayLike, u_eq: ArrayLike, Q: ArrayLike,
                   R: ArrayLike, spec: DiscretizationSpec | float, *, clip: bool = True) -> LQR:
        """Design by ``control.dlqr`` on (Ad, Bd) of the discrete map ``spec`` at (x_eq, u_eq).

        Raises:
            ShapeError: Q is not (nx, nx) or R not (nu, nu).
            SolverError: the Riccati equation has no stabilising solution (names the reason).
        """
        import control  # lazily: python-control imports matplotlib at import time

        Q = as_array("Q", Q, (plant.nx, plant.nx), what=f"(nx, nx) for the states {list(plant.state_names)}")
        R = as_array("R", R, (plant.nu, plant.nu), what=f"(nu, nu) for the inputs {list(plant.input_names)}")
        Ad, Bd = plant.linearize_discrete(x_eq, u_eq, spec)
        try:
            K, _, E = control.dlqr(Ad, Bd, Q, R)
        except Exception as exc:  # slycot / scipy raise various types
            raise SolverError(f"dlqr failed for {type(plant).__name__} at x_eq={np.asarray(x_eq, float).tolist()}: "
                              f"{exc or type(exc).__name__} (is every unstable or marginal mode weighted in Q?)"
                              ) from exc
        ctrl = cls(K, x_eq, u_eq, angle_indices=plant.states.angles,
                   u_low=plant.inputs.low if clip else None, u_high=plant.inputs.high if clip else None)
        ctrl.closed_loop_poles = np.asarray(E)
        return ctrl

    def reset(self, *, seed: int | None = None) -> None:
        """Stateless."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input (nu,) for the state estimate (nx,)."""
        e = np.asarray(x_hat, dtype=np.float64) - self.x_eq
        for i in self.angle_indices:
            e[i] = np.arctan2(np.sin(e[i]), np.cos(e[i]))
        u = self.u_eq - self.K @ e
        if self.u_low is not None:
            u = np.clip(u, self.u_low, self.u_high)
        return u
