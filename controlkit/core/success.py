"""Success rules: did a run reach and hold its target? Pure functions of states and times.

A rule has a per-sample ``condition`` (which samples are "at the target") and a final ``window``:
a run succeeds when the condition holds at every sample of its last ``window`` seconds. The same
rule is applied to plant rollouts (`Trajectory`) and to model particles (X of shape (T+1, P, nx)),
and gives the time to success (the first time after which the condition holds to the end).

* `SuccessCriterion`: a pendulum angle within a tolerance of upright and, optionally, a position
  within a tolerance of 0 (the MC-PILCO success rule, fixed before any measurement: the last second,
  10°, |cart| < 0.1 m).
* `TrackingSuccess`: every tracked state within a tolerance of the task's reference.
* `RegulationSuccess`: every named state within a tolerance of a set point (the Ball Balancer's
  ball at the plate centre).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError, ShapeError, unknown_name
from .trajectory import Trajectory

__all__ = ["RegulationSuccess", "SuccessCriterion", "SuccessRule", "TrackingSuccess"]


class SuccessRule(Protocol):
    """What `metrics` and the learners need of a success rule."""

    window: float

    def condition(self, t: NDArray[np.float64], X: NDArray[np.float64], names: Sequence[str],
                  reference: NDArray[np.float64] | None = None) -> NDArray[np.bool_]:
        """Per-sample condition (T+1, P) of particles X (T+1, P, nx)."""
        ...

    def __call__(self, traj: Trajectory, reference: NDArray[np.float64] | None = None) -> bool:
        """Whether the run succeeded."""
        ...


def _check(t: NDArray, X: NDArray, names: Sequence[str]) -> tuple[NDArray, NDArray]:
    t, X = np.asarray(t, dtype=np.float64), np.asarray(X, dtype=np.float64)
    if X.ndim != 3 or t.shape != (X.shape[0],) or X.shape[2] != len(names):
        raise ShapeError(f"X must be (T+1, P, {len(names)}) with t (T+1,), got X {X.shape}, t {t.shape}")
    return t, X


class _WindowRule:
    """Shared logic: success = condition at every sample of the final window."""

    window: float

    def condition(self, t, X, names, reference=None):  # pragma: no cover - overridden
        raise NotImplementedError

    def _ok(self, t: NDArray, X: NDArray, names: Sequence[str], reference: NDArray | None = None) -> NDArray:
        t, X = _check(t, X, names)
        last = t >= t[-1] - self.window - 1e-9
        return np.all(self.condition(t, X, names, reference)[last], axis=0)

    def __call__(self, traj: Trajectory, reference: NDArray[np.float64] | None = None) -> bool:
        """Whether the rollout succeeded (``reference``: the task's, for tracking rules)."""
        return bool(self._ok(traj.t, traj.x[:, None, :], traj.state_names, reference)[0])

    def fraction(self, t: NDArray, X: NDArray, state_names: Sequence[str],
                 reference: NDArray | None = None) -> float:
        """Fraction of the particles X (T+1, P, nx) at times t (T+1,) that meet the rule."""
        return float(self._ok(t, X, state_names, reference).mean())

    def time_to_success(self, traj: Trajectory, reference: NDArray[np.float64] | None = None) -> float:
        """First time [s] from which the condition holds to the end; NaN if the run did not succeed."""
        if not self(traj, reference):
            return math.nan
        cond = self.condition(traj.t, traj.x[:, None, :], traj.state_names, reference)[:, 0]
        bad = np.flatnonzero(~cond)
        return float(traj.t[0] if bad.size == 0 else traj.t[bad[-1] + 1])


@dataclass(frozen=True, kw_only=True)
class SuccessCriterion(_WindowRule):
    """Pole within ``angle_tol_deg`` of upright (and the cart near 0) over the last ``window`` s.

    Attributes:
        angle: Name of the pendulum angle.
        upright: Upright angle (π for θ = 0 down).
        use_abs: Compare |θ| with ``upright`` (unwrapped θ of the MC-PILCO cart-pole).
        angle_tol_deg: Tolerance [deg].
        position: Name of the cart position (None: no position condition).
        position_tol: Tolerance [m].
        window: Final window [s].
    """

    angle: str
    upright: float = math.pi
    use_abs: bool = False
    angle_tol_deg: float = 10.0
    position: str | None = None
    position_tol: float = 0.1
    window: float = 1.0

    def __post_init__(self) -> None:
        if not (self.angle_tol_deg > 0 and self.position_tol > 0 and self.window >= 0):
            raise ConfigError(f"tolerances must be > 0 and the window >= 0, got {self}")

    def condition(self, t, X, names, reference=None) -> NDArray[np.bool_]:
        """Angle (and position) within tolerance at each sample (T+1, P)."""
        names = list(names)
        t, X = _check(t, X, names)
        for n in (self.angle, self.position):
            if n is not None and n not in names:
                raise unknown_name("state", n, names)
        th = X[:, :, names.index(self.angle)]
        err = np.abs(np.abs(th) - self.upright) if self.use_abs else np.abs(
            np.arctan2(np.sin(th - self.upright), np.cos(th - self.upright)))
        ok = err < np.deg2rad(self.angle_tol_deg)
        if self.position is not None:
            ok &= np.abs(X[:, :, names.index(self.position)]) < self.position_tol
        return ok


@dataclass(frozen=True, kw_only=True)
class TrackingSuccess(_WindowRule):
    """Every state in ``states`` within ``tol`` of the reference over the last ``window`` s.

    Attributes:
        states: Names of the tracked states.
        tol: Tolerance, in the states' units.
        window: Final window [s].
    """

    states: tuple[str, ...]
    tol: float
    window: float = 1.0

    def __post_init__(self) -> None:
        if not self.states or not self.tol > 0 or self.window < 0:
            raise ConfigError(f"TrackingSuccess needs states, tol > 0 and window >= 0, got {self}")

    def condition(self, t, X, names, reference=None) -> NDArray[np.bool_]:
        """All tracked states within ``tol`` of ``reference`` (T+1, nx) at each sample (T+1, P)."""
        names = list(names)
        t, X = _check(t, X, names)
        if reference is None:
            raise ConfigError("TrackingSuccess needs the task's reference (Task.reference)")
        ref = np.asarray(reference, dtype=np.float64)
        if ref.ndim != 2 or ref.shape[1] != X.shape[2] or ref.shape[0] < X.shape[0]:
            raise ShapeError(f"reference must be (>= {X.shape[0]}, {X.shape[2]}), got {ref.shape}")
        for n in self.states:
            if n not in names:
                raise unknown_name("state", n, names)
        idx = [names.index(n) for n in self.states]
        err = X[:, :, idx] - ref[: X.shape[0], None, idx]
        return np.all(np.abs(err) < self.tol, axis=-1)


@dataclass(frozen=True, kw_only=True)
class RegulationSuccess(_WindowRule):
    """Every state in ``states`` within ``tol`` of its set point over the last ``window`` s.

    Attributes:
        states: Names of the regulated states.
        tol: Tolerance, in the states' units.
        setpoint: One value per state (default: 0 for each).
        window: Final window [s].
    """

    states: tuple[str, ...]
    tol: float
    setpoint: tuple[float, ...] | None = None
    window: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", tuple(self.states))
        if not self.states or not self.tol > 0 or self.window < 0:
            raise ConfigError(f"RegulationSuccess needs states, tol > 0 and window >= 0, got {self}")
        if self.setpoint is not None:
            object.__setattr__(self, "setpoint", tuple(float(v) for v in self.setpoint))
            if len(self.setpoint) != len(self.states):
                raise ConfigError(f"RegulationSuccess: {len(self.setpoint)} set points for {len(self.states)} states")
            if not all(math.isfinite(v) for v in self.setpoint):
                raise ConfigError(f"RegulationSuccess: set points must be finite, got {self.setpoint}")

    def condition(self, t, X, names, reference=None) -> NDArray[np.bool_]:
        """All regulated states within ``tol`` of their set points at each sample (T+1, P)."""
        names = list(names)
        t, X = _check(t, X, names)
        for n in self.states:
            if n not in names:
                raise unknown_name("state", n, names)
        idx = [names.index(n) for n in self.states]
        sp = np.zeros(len(idx)) if self.setpoint is None else np.asarray(self.setpoint)
        return np.all(np.abs(X[:, :, idx] - sp) < self.tol, axis=-1)

