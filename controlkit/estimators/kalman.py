"""Kalman filters on CasADi plants, through filterpy (>= 2.0).

* `LinearKalmanFilter`: the plant's discretised linearisation at an operating point (affine).
* `ExtendedKalmanFilter`: the discrete CasADi map and its exact Jacobians (CasADi AD, no
  hand-written or numeric Jacobians).
* `UnscentedKalmanFilter`: the discrete CasADi map through Merwe scaled sigma points.

All take the measurement model (which states, what noise) that the simulator uses, so the
measurement noise covariance R is declared once. Non-finite measurements are reported and the
update is skipped (the prediction is kept); a covariance that is not positive definite raises.

References:
    Simon, D., "Optimal State Estimation", Wiley 2006 (KF, EKF, UKF, RTS).
    Wan, E. A. and van der Merwe, R., "The unscented Kalman filter for nonlinear estimation", 2000.
"""

from __future__ import annotations

import logging

import casadi as ca
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter as _FilterpyEKF
from filterpy.kalman import KalmanFilter as _FilterpyKF
from filterpy.kalman import MerweScaledSigmaPoints
from filterpy.kalman import UnscentedKalmanFilter as _FilterpyUKF
from numpy.typing import ArrayLike, NDArray

from ..core.errors import ShapeError, as_vector
from ..core.measurement import MeasurementModel
from ..core.plant import DiscretizationSpec, SymbolicPlant
from .base import check_covariance, check_measurement

__all__ = ["ExtendedKalmanFilter", "LinearKalmanFilter", "UnscentedKalmanFilter"]

log = logging.getLogger(__name__)


class _KalmanBase:
    """Shared plumbing: sizes, Q, R, P0, the reset/update contract, NaN handling."""

    kind = "kf"

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec | float, measurement: MeasurementModel,
                 Q: ArrayLike, P0: ArrayLike | None = None) -> None:
        if not isinstance(spec, DiscretizationSpec):
            spec = DiscretizationSpec(dt=spec)
        if measurement.states.names != plant.state_names:
            raise ShapeError(f"measurement model is for states {measurement.states.names}, "
                             f"plant has {plant.state_names}")
        self.plant, self.spec, self.measurement = plant, spec, measurement
        self.nx, self.ny, self.nu = plant.nx, measurement.ny, plant.nu
        self.Q = check_covariance("Q", Q, self.nx, allow_psd=True)
        self.R = check_covariance("R (measurement noise_std²)", measurement.R, self.ny)
        self.P0 = check_covariance("P0", np.eye(self.nx) * 1e-4 if P0 is None else P0, self.nx)
        self.C = measurement.C
        self._F = plant.discretize(spec)
        self.n_skipped = 0
        self._first = True
        self._filter = self._make_filter()

    @property
    def filterpy(self):
        """The filterpy filter this estimator runs (its state, covariance and smoother)."""
        return self._filter

    def _make_filter(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def _predict(self, u: NDArray[np.float64]) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _correct(self, y: NDArray[np.float64]) -> None:
        self._filter.update(y)

    @property
    def x(self) -> NDArray[np.float64]:
        """Current estimate (nx,)."""
        return np.asarray(self._filter.x, dtype=np.float64).ravel().copy()

    @property
    def P(self) -> NDArray[np.float64]:
        """Current covariance (nx, nx)."""
        return np.asarray(self._filter.P, dtype=np.float64).copy()

    def reset(self, x0: NDArray[np.float64], P0: NDArray[np.float64] | None = None) -> None:
        """Prior N(x0, P0) (P0 defaults to the constructor's)."""
        x0 = as_vector("x0", x0, self.nx)
        P = self.P0 if P0 is None else check_covariance("P0", P0, self.nx)
        self._filter = self._make_filter()
        self._set(x0, P)
        self._first = True

    def _set(self, x: NDArray[np.float64], P: NDArray[np.float64]) -> None:
        self._filter.x = x.copy()
        self._filter.P = P.copy()

    def update(self, y: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        """Predict with the previous input u (skipped on the first call), correct with y."""
        y, ok = check_measurement(y, self.ny, self.measurement.measured)
        u = as_vector("u", u, self.nu)
        if not self._first:  # a diverged estimate is named here, not by the linear algebra of the next step
            self._check_finite()
            self._predict(u)
            self._check_finite()
        self._first = False
        if ok:
            self._correct(y)
        else:
            self.n_skipped += 1
            log.warning("%s: non-finite measurement %s; update skipped (%d so far), prediction kept",
                        type(self).__name__, y.tolist(), self.n_skipped)
        self._check_finite()
        return self.x

    def _check_finite(self) -> None:
        if not np.all(np.isfinite(self.P)) or not np.all(np.isfinite(self.x)):
            raise FloatingPointError(f"{type(self).__name__}: the estimate became non-finite")


class LinearKalmanFilter(_KalmanBase):
    """KF on the affine discrete model x⁺ ≈ F(x_op, u_op) + Ad (x - x_op) + Bd (u - u_op).

    Args:
        plant: The plant.
        spec: Discretisation (or dt for RK4) — the model's sampling time must equal the sensor's.
        measurement: Measured states and noise std (R = diag(std²)).
        Q: Process-noise covariance (nx, nx), positive semi-definite.
        x_op: Operating state (nx,), default the first declared equilibrium.
        u_op: Operating input (nu,).
        P0: Default prior covariance (nx, nx).
    """

    kind = "kf"

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec | float, measurement: MeasurementModel,
                 Q: ArrayLike, *, x_op: ArrayLike | None = None, u_op: ArrayLike | None = None,
                 P0: ArrayLike | None = None) -> None:
        eq = next(iter(plant.equilibria().values()), (np.zeros(plant.nx), np.zeros(plant.nu)))
        self.x_op = as_vector("x_op", eq[0] if x_op is None else x_op, plant.nx)
        self.u_op = as_vector("u_op", eq[1] if u_op is None else u_op, plant.nu)
        super().__init__(plant, spec, measurement, Q, P0)

    def _make_filter(self):
        Ad, Bd = self.plant.linearize_discrete(self.x_op, self.u_op, self.spec)
        self.Ad, self.Bd = Ad, Bd
        self.offset = np.asarray(self._F(self.x_op, self.u_op)).ravel() - Ad @ self.x_op - Bd @ self.u_op
        kf = _FilterpyKF(dim_x=self.nx, dim_z=self.ny, dim_u=self.nu)
        kf.F, kf.B, kf.H, kf.Q, kf.R = Ad, Bd, self.C, self.Q, self.R
        kf.x, kf.P = self.x_op.copy(), self.P0.copy()
        return kf

    def _predict(self, u):
        self._filter.predict(u=u)
        self._filter.x = self._filter.x + self.offset


class ExtendedKalmanFilter(_KalmanBase):
    """EKF: mean through the discrete CasADi map, covariance through its exact Jacobian.

    Args:
        plant: The plant.
        spec: Discretisation (or dt for RK4).
        measurement: Measured states and noise.
        Q: Process-noise covariance (nx, nx).
        P0: Default prior covariance.
    """

    kind = "ekf"

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec | float, measurement: MeasurementModel,
                 Q: ArrayLike, *, P0: ArrayLike | None = None) -> None:
        super().__init__(plant, spec, measurement, Q, P0)
        xs, us = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu)
        xn = self._F(xs, us)
        # One function returns the next mean and its Jacobian (CasADi AD, evaluated together).
        self._FJ = ca.Function("ekf_step", [xs, us], [xn, ca.jacobian(xn, xs)])

    def _make_filter(self):
        ekf = _FilterpyEKF(dim_x=self.nx, dim_z=self.ny, dim_u=self.nu)
        ekf.Q, ekf.R = self.Q, self.R
        ekf.x, ekf.P = np.zeros(self.nx), self.P0.copy()
        outer = self

        def predict_x(u=0):
            xn, J = outer._FJ(ekf.x, u)
            ekf.F = np.asarray(J)
            ekf.x = np.asarray(xn).ravel()

        ekf.predict_x = predict_x  # filterpy's documented override point for a nonlinear model
        return ekf

    def _predict(self, u):
        self._filter.predict(u=u)

    def _correct(self, y):
        C = self.C
        self._filter.update(y, HJacobian=lambda x: C, Hx=lambda x: C @ x)


class UnscentedKalmanFilter(_KalmanBase):
    """UKF on the discrete CasADi map (all sigma points in one mapped CasADi call).

    Args:
        plant: The plant.
        spec: Discretisation (or dt for RK4).
        measurement: Measured states and noise.
        Q: Process-noise covariance.
        P0: Default prior covariance.
        alpha: Sigma-point spread (Merwe), default 1e-3... here 0.5 for a robust spread.
        beta: Prior knowledge of the distribution (2 for Gaussian).
        kappa: Secondary scaling, default 3 - nx.
    """

    kind = "ukf"

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec | float, measurement: MeasurementModel,
                 Q: ArrayLike, *, P0: ArrayLike | None = None, alpha: float = 0.5, beta: float = 2.0,
                 kappa: float | None = None) -> None:
        self.alpha, self.beta = float(alpha), float(beta)
        self.kappa = float(3 - plant.nx if kappa is None else kappa)
        super().__init__(plant, spec, measurement, Q, P0)

    def _make_filter(self):
        points = MerweScaledSigmaPoints(self.nx, alpha=self.alpha, beta=self.beta, kappa=self.kappa)
        self._Fmap = self._F.map(2 * self.nx + 1)
        C = self.C
        ukf = _FilterpyUKF(dim_x=self.nx, dim_z=self.ny, dt=self.spec.dt, hx=lambda x: C @ x,
                           fx=lambda x, dt, u=None: x, points=points)
        ukf.Q, ukf.R = self.Q, self.R
        ukf.x, ukf.P = np.zeros(self.nx), self.P0.copy()
        return ukf

    def _predict(self, u):
        ukf = self._filter
        sigmas = ukf.points_fn.sigma_points(ukf.x, ukf.P)
        U = np.tile(u, (sigmas.shape[0], 1))
        propagated = np.asarray(self._Fmap(sigmas.T, U.T)).T
        it = iter(propagated)
        # filterpy calls fx once per sigma point, in order; hand it the batched results.
        ukf.predict(fx=lambda x, dt, **_: next(it))
