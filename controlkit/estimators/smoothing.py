"""Offline state reconstruction for learning data.

`zero_phase_states`: zero-phase (forward-backward) Butterworth filtering of the measured positions
and central differences for the velocities — what MC-PILCO4PMS trains its GP on.
`rts_smooth`: filterpy's Rauch-Tung-Striebel smoother on a `LinearKalmanFilter` model.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from ..core.errors import ConfigError, as_array, check_positive
from ..core.measurement import MeasurementModel
from .kalman import LinearKalmanFilter

__all__ = ["rts_smooth", "zero_phase_states"]


def zero_phase_states(Y: ArrayLike, measurement: MeasurementModel, dt: float, *, cutoff_hz: float,
                      order: int = 2) -> NDArray[np.float64]:
    """Full states (T, nx) from position measurements (T, ny), offline.

    Positions: ``filtfilt`` with a Butterworth low-pass (zero phase). Velocities of measured
    positions: central differences of the filtered positions (one-sided at the ends). Measured
    velocities are filtered the same way.

    Raises:
        ConfigError: a state is neither measured nor the velocity of a measured position, or the
            record is too short for the filter.
    """
    check_positive("dt", dt)
    Y = as_array("Y", Y, (None, measurement.ny))
    if cutoff_hz >= 0.5 / dt:
        raise ConfigError(f"cutoff_hz={cutoff_hz} must be below the Nyquist frequency {0.5 / dt:g} Hz")
    b, a = signal.butter(order, cutoff_hz, fs=1.0 / dt)
    padlen = 3 * max(len(a), len(b))
    if Y.shape[0] <= padlen:
        raise ConfigError(f"need more than {padlen} samples for zero-phase filtering, got {Y.shape[0]}")
    Yf = signal.filtfilt(b, a, Y, axis=0)
    states = measurement.states
    X = np.full((Y.shape[0], len(states)), np.nan)
    X[:, list(measurement.indices)] = Yf
    for p, v in states.velocity_pairs():
        if states.names[v] in measurement.measured:
            continue
        if states.names[p] not in measurement.measured:
            raise ConfigError(f"velocity {states.names[v]!r}: position {states.names[p]!r} is not measured")
        X[:, v] = np.gradient(Yf[:, measurement.measured.index(states.names[p])], dt)
    missing = [states.names[i] for i in range(len(states)) if np.isnan(X[:, i]).all()]
    if missing:
        raise ConfigError(f"states {missing} cannot be reconstructed from {measurement.measured}")
    return X


def rts_smooth(kf: LinearKalmanFilter, Y: ArrayLike, U: ArrayLike, x0: ArrayLike,
               P0: ArrayLike | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Forward KF then filterpy's RTS smoother on the linear (affine) model.

    Args:
        kf: The linear Kalman filter (its model, Q and R are used).
        Y: Measurements (T+1, ny).
        U: Inputs (T, nu); ``U[k]`` acts between samples k and k+1.
        x0: Prior mean (nx,).
        P0: Prior covariance.

    Returns:
        Smoothed means (T+1, nx) and covariances (T+1, nx, nx).
    """
    Y = as_array("Y", Y, (None, kf.ny))
    U = as_array("U", U, (Y.shape[0] - 1, kf.nu))
    kf.reset(np.asarray(x0, float), P0)
    Xs, Ps = [], []
    for k in range(Y.shape[0]):
        kf.update(Y[k], U[k - 1] if k else np.zeros(kf.nu))
        Xs.append(kf.x - 0.0)
        Ps.append(kf.P)
    Xs, Ps = np.array(Xs), np.array(Ps)
    # RTS on the centred model: x⁺ - c = Ad x + Bd u with c the affine offset. The smoother only
    # needs F and Q; remove the input and offset contributions by working on deviations.
    inner = kf.filterpy
    drift = np.vstack([np.zeros(kf.nx)] + [kf.Bd @ U[k] + kf.offset for k in range(U.shape[0])])
    # Shift to a driftless system z_k = x_k - d_k with d_{k+1} = Ad d_k + drift_{k+1}.
    d = np.zeros_like(Xs)
    for k in range(1, Xs.shape[0]):
        d[k] = kf.Ad @ d[k - 1] + drift[k]
    Zs, Pz, _, _ = inner.rts_smoother(Xs - d, Ps, Fs=[kf.Ad] * Xs.shape[0], Qs=[kf.Q] * Xs.shape[0])
    return Zs + d, Pz
