"""Velocity estimation from measured positions with causal linear filters.

Three designs share one implementation (`DifferentiatingFilter`, a per-channel direct-form-II
transposed IIR filter from positions to velocities):

* `DifferentiatingFilter.finite_difference_lowpass`: backward differences, then a Butterworth
  low-pass (what MC-PILCO4PMS runs on the plant and inside every particle);
* `DifferentiatingFilter.first_order`: the Quanser Ball Balancer's ω s/(s + ω), ω = 50 rad/s, ZOH;
* `DifferentiatingFilter.second_order`: ω² s/(s² + 2ζω s + ω²), ω = 62.83 rad/s, ζ = 0.9, ZOH
  (the alternative in the Quanser cart-pole code).

Every filter is initialised so that a constant position gives zero velocity.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import signal

from ..core.errors import ConfigError, check_positive, unknown_name
from ..core.measurement import MeasurementModel
from .base import check_measurement, estimated_velocities

__all__ = ["DifferentiatingFilter"]

log = logging.getLogger(__name__)


class DifferentiatingFilter:
    """Positions measured -> full state with filtered velocities.

    Args:
        measurement: The measurement model; every velocity state must either be measured or be
            the ``derivative_of`` a measured position.
        dt: Sampling time [s].
        b: Numerator of the discrete filter from position to velocity (z⁻¹ powers).
        a: Denominator, ``a[0] != 0``.
        name: Label for logs and reprs.

    Raises:
        ConfigError: a state is neither measured nor a velocity of a measured position.
    """

    def __init__(self, measurement: MeasurementModel, dt: float, b: ArrayLike, a: ArrayLike, *,
                 name: str = "filter") -> None:
        self.dt = check_positive("dt", dt)
        b = np.atleast_1d(np.asarray(b, dtype=np.float64))
        a = np.atleast_1d(np.asarray(a, dtype=np.float64))
        if a[0] == 0:
            raise ConfigError("a[0] must be non-zero")
        n = max(len(a), len(b))
        self.b = np.pad(b, (0, n - len(b))) / a[0]
        self.a = np.pad(a, (0, n - len(a))) / a[0]
        if np.any(np.abs(np.roots(self.a)) >= 1):
            raise ConfigError(f"{name}: the filter is unstable (poles {np.roots(self.a)})")
        self.name = name
        self.measurement = measurement
        self._pairs = [(v, j) for _, v, j in estimated_velocities(measurement, name)]  # (velocity, column in y)
        self._vel = np.array([v for v, _ in self._pairs], dtype=int)
        self._src = np.array([j for _, j in self._pairs], dtype=int)
        self._z = np.zeros((n - 1, len(self._pairs)))
        self._x = np.zeros(len(measurement.states))
        self.n_skipped = 0

    # ------------------------------------------------------------------ designs
    @classmethod
    def finite_difference_lowpass(cls, measurement: MeasurementModel, dt: float, cutoff_hz: float,
                                  order: int = 1) -> DifferentiatingFilter:
        """Backward difference (p_k - p_{k-1})/dt followed by a Butterworth low-pass.

        Args:
            measurement: Measurement model.
            dt: Sampling time [s].
            cutoff_hz: Low-pass cut-off [Hz], below the Nyquist frequency 1/(2 dt).
            order: Butterworth order, 1 or 2.
        """
        check_positive("cutoff_hz", cutoff_hz)
        if order not in (1, 2):
            raise ConfigError(f"order must be 1 or 2, got {order}")
        nyq = 0.5 / dt
        if cutoff_hz >= nyq:
            raise ConfigError(f"cutoff_hz={cutoff_hz} must be below the Nyquist frequency {nyq:g} Hz")
        bl, al = signal.butter(order, cutoff_hz, fs=1.0 / dt)
        b = np.convolve(np.array([1.0, -1.0]) / dt, bl)
        f = cls(measurement, dt, b, al, name=f"fd+butter{order}({cutoff_hz:g} Hz)")
        f.lowpass = (bl, al)
        return f

    @classmethod
    def first_order(cls, measurement: MeasurementModel, dt: float, omega: float = 50.0) -> DifferentiatingFilter:
        """ω s/(s + ω) discretised by zero-order hold (the Ball Balancer's velocity filter)."""
        b, a, _ = signal.cont2discrete(([omega, 0.0], [1.0, omega]), dt, method="zoh")
        return cls(measurement, dt, np.ravel(b), a, name=f"first_order(ω={omega:g})")

    @classmethod
    def second_order(cls, measurement: MeasurementModel, dt: float, omega: float = 62.8318,
                     zeta: float = 0.9) -> DifferentiatingFilter:
        """ω² s/(s² + 2ζω s + ω²) discretised by zero-order hold."""
        b, a, _ = signal.cont2discrete(([omega**2, 0.0], [1.0, 2 * zeta * omega, omega**2]), dt, method="zoh")
        return cls(measurement, dt, np.ravel(b), a, name=f"second_order(ω={omega:g}, ζ={zeta:g})")

    @classmethod
    def make(cls, kind: str, measurement: MeasurementModel, dt: float, **kwargs: float) -> DifferentiatingFilter:
        """Build by name: ``"fd-lowpass"``, ``"first-order"`` or ``"second-order"``."""
        makers = {"fd-lowpass": cls.finite_difference_lowpass, "first-order": cls.first_order,
                  "second-order": cls.second_order}
        if kind not in makers:
            raise unknown_name("velocity filter", kind, makers)
        return makers[kind](measurement, dt, **kwargs)

    # ------------------------------------------------------------------ response
    def frequency_response(self, f_hz: ArrayLike) -> NDArray[np.complex128]:
        """Complex gain from position to velocity estimate at frequencies f [Hz]."""
        _, h = signal.freqz(self.b, self.a, worN=np.asarray(f_hz, dtype=float), fs=1.0 / self.dt)
        return h

    # ------------------------------------------------------------------ estimator contract
    def reset(self, x0: NDArray[np.float64], P0: NDArray[np.float64] | None = None) -> None:
        """Steady state at the positions of x0 (zero velocity output for a constant input)."""
        x0 = np.asarray(x0, dtype=np.float64)
        self._x = x0.copy()
        p0 = self.measurement.C @ x0
        zi = signal.lfilter_zi(self.b, self.a) if len(self.b) > 1 else np.zeros(0)
        self._z = np.outer(zi, p0[self._src]) if len(self._src) else np.zeros((len(self.b) - 1, 0))
        # lfilter_zi is the steady state for a unit step; a differentiator's DC gain is zero, so
        # the state scaled by the initial positions outputs exactly zero velocity.

    def update(self, y: NDArray[np.float64], u: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """New estimate: measured states from y, velocities from the filter."""
        y, ok = check_measurement(y, self.measurement.ny, self.measurement.measured)
        if not ok:
            self.n_skipped += 1
            log.warning("%s: non-finite measurement %s skipped (%d so far); holding the last estimate",
                        self.name, y.tolist(), self.n_skipped)
            return self._x.copy()
        p = y[self._src]
        v = self.b[0] * p + (self._z[0] if self._z.shape[0] else 0.0)
        for i in range(self._z.shape[0]):
            nxt = self._z[i + 1] if i + 1 < self._z.shape[0] else 0.0
            self._z[i] = self.b[i + 1] * p + nxt - self.a[i + 1] * v
        x = self._x.copy()
        x[list(self.measurement.indices)] = y
        x[self._vel] = v
        self._x = x
        return x.copy()

    def __repr__(self) -> str:
        return f"DifferentiatingFilter({self.name}, dt={self.dt})"
