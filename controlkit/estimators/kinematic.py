"""A model-free Kalman filter for velocities, through filterpy.

Each measured position is a white-acceleration (constant-velocity) random walk.

State per channel i: (p_i, v_i); p_{k+1} = p_k + dt v_k + ½dt² a_k, v_{k+1} = v_k + dt a_k with
a_k ~ N(0, q_i²) (the "discrete white-noise acceleration" model: Q = q² [[dt⁴/4, dt³/2],
[dt³/2, dt²]]); y = p + noise with the measurement model's std. It needs no plant model, so it is
the Kalman alternative to the finite-difference low-pass of MC-PILCO4PMS.

Because the model is linear and time-invariant, the gain sequence K_0, K_1, ... depends only on
(F, H, Q, R, P0), not on the measurements: `gains` returns it, so the same filter can run on
particle tensors during policy optimisation (`controlkit.controllers.mcpilco`) and on the plant.

Reference: Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to Tracking and
Navigation", Wiley 2001, §6.3.2 (discrete white-noise acceleration model).
"""

from __future__ import annotations

import copy
import logging

import numpy as np
from filterpy.kalman import KalmanFilter as _FilterpyKF
from numpy.typing import ArrayLike, NDArray

from ..core.errors import ConfigError, check_int, check_positive
from ..core.measurement import MeasurementModel
from .base import check_measurement, estimated_velocities

__all__ = ["KinematicKalmanFilter"]

log = logging.getLogger(__name__)


class KinematicKalmanFilter:
    """Positions measured -> full state with Kalman-filtered positions and velocities.

    Args:
        measurement: The measurement model; every unmeasured state must be the velocity
            (``derivative_of``) of a measured position, and every measured position with an
            unmeasured velocity needs a noise std > 0.
        dt: Sampling time [s].
        accel_std: Standard deviation q of the white acceleration per filtered channel (scalar
            broadcasts) [position units / s²]: larger tracks faster, smaller smooths more.
        v0_std: Prior standard deviation of the velocities at ``reset`` (the prior mean is 0).

    Raises:
        ConfigError: a state cannot be estimated, a noise std is zero, or a setting is not positive.
    """

    def __init__(self, measurement: MeasurementModel, dt: float, *, accel_std: ArrayLike = 10.0,
                 v0_std: float = 0.1) -> None:
        self.dt = check_positive("dt", dt)
        self.v0_std = check_positive("v0_std", v0_std)
        self.measurement = measurement
        states = measurement.states
        pairs = estimated_velocities(measurement, "kinematic KF")
        self.pos_idx = [p for p, _, _ in pairs]
        self.vel_idx = [v for _, v, _ in pairs]
        #: the measurement's index of each filtered position
        self.meas_idx = np.array([j for _, _, j in pairs], dtype=int)
        n = len(pairs)
        self.n = n
        q = np.broadcast_to(np.asarray(accel_std, dtype=np.float64), (n,)).copy()
        if np.any(~np.isfinite(q)) or np.any(q <= 0):
            raise ConfigError(f"accel_std must be finite and > 0, got {q}")
        r = measurement.noise_std[self.meas_idx] if n else np.zeros(0)
        if np.any(r <= 0):
            raise ConfigError("kinematic KF: every filtered position needs a measurement noise std > 0, got "
                              f"{dict(zip([states.names[i] for i in self.pos_idx], r))}")
        I, Z = np.eye(n), np.zeros((n, n))
        self.F = np.block([[I, dt * I], [Z, I]])
        self.H = np.hstack([I, Z])
        q2 = np.diag(q**2)  # channels independent
        self.Q = np.block([[dt**4 / 4 * q2, dt**3 / 2 * q2], [dt**3 / 2 * q2, dt**2 * q2]])
        self.R = np.diag(r**2)
        self.P0 = np.diag(np.concatenate([r**2, np.full(n, self.v0_std**2)]))
        self._kf = _FilterpyKF(dim_x=2 * n, dim_z=n)
        self._kf.F, self._kf.H, self._kf.Q, self._kf.R = self.F, self.H, self.Q, self.R
        self._x = np.zeros(len(states))
        self._first = True
        self.n_skipped = 0

    def reset(self, x0: NDArray[np.float64], P0: NDArray[np.float64] | None = None) -> None:
        """Prior: the positions of x0, zero velocities, covariance diag(noise², v0_std²)."""
        x0 = np.asarray(x0, dtype=np.float64)
        self._x = x0.copy()
        self._kf.x = np.concatenate([x0[self.pos_idx], np.zeros(self.n)]).reshape(-1, 1)
        self._kf.P = self.P0.copy()
        self._first = True

    def update(self, y: NDArray[np.float64], u: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Predict (not on the first call after `reset`), then correct with y.

        Measured states come from y, the filtered positions and their velocities from the filter.
        """
        y, ok = check_measurement(y, self.measurement.ny, self.measurement.measured)
        if not self._first:
            self._kf.predict()
        self._first = False
        if ok:
            self._kf.update(y[self.meas_idx].reshape(-1, 1))
        else:
            self.n_skipped += 1
            log.warning("kinematic KF: non-finite measurement %s skipped (%d so far); keeping the prediction",
                        y.tolist(), self.n_skipped)
        x = self._x.copy()
        if ok:
            x[list(self.measurement.indices)] = y
        est = self._kf.x.ravel()
        x[self.pos_idx] = est[: self.n]
        x[self.vel_idx] = est[self.n:]
        self._x = x
        return x.copy()

    def gains(self, n_steps: int) -> NDArray[np.float64]:
        """Kalman gains (n_steps, 2n, n) of the first ``n_steps`` updates after `reset`.

        filterpy's covariance recursion on a copy; the gains do not depend on the measurements.
        """
        n_steps = check_int("n_steps", n_steps, low=1)
        kf = copy.deepcopy(self._kf)
        kf.x = np.zeros((2 * self.n, 1))
        kf.P = self.P0.copy()
        out = np.empty((n_steps, 2 * self.n, self.n))
        for k in range(n_steps):
            if k:
                kf.predict()
            kf.update(np.zeros((self.n, 1)))
            out[k] = kf.K
        return out

    def __repr__(self) -> str:
        return f"KinematicKalmanFilter(n={self.n}, dt={self.dt})"
