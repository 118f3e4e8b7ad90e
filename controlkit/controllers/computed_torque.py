"""Computed-torque (inverse dynamics + PD) tracking on a rigid-body model.

The model is any object with ``mass_matrix(q)``, ``bias(q, q̇)``, ``passive(q, q̇)`` and
``actuator_moment()`` (the MuJoCo plants provide them from MuJoCo itself); nothing here imports a
simulator. If it also has ``step_mass_matrix(q)`` (MuJoCo's Euler with implicit damping inverts
M + h·D), that matrix is used.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.errors import as_array
from .kind import ControllerKind

__all__ = ["COMPUTED_TORQUE", "PD", "ComputedTorque", "JointPD"]


class ComputedTorque:
    r"""τ = M(q)(q̈_r + Kd (q̇_r - q̇) + Kp (q_r - q)) + c(q, q̇) - passive(q, q̇), u = B⁺ τ (clipped).

    Args:
        model: Rigid-body model (see module docstring).
        reference: (T+1, 2 nq) reference [q_r, q̇_r] sampled every ``dt``.
        dt: Sampling time [s] (also used to differentiate q̇_r for q̈_r).
        kp: Proportional gains (nq,) [1/s²].
        kd: Derivative gains (nq,) [1/s].
        u_low: Lower control bounds (nu,).
        u_high: Upper control bounds (nu,).
    """

    def __init__(self, model: Any, reference: ArrayLike, dt: float, kp: ArrayLike, kd: ArrayLike, *,
                 u_low: ArrayLike | None = None, u_high: ArrayLike | None = None) -> None:
        self.model = model
        self.ref = as_array("reference", reference, (None, None))
        self.nq = self.ref.shape[1] // 2
        self.dt = float(dt)
        self.qdd = np.gradient(self.ref[:, self.nq :], self.dt, axis=0)
        self.kp = np.broadcast_to(np.asarray(kp, float), (self.nq,))
        self.kd = np.broadcast_to(np.asarray(kd, float), (self.nq,))
        self.B_pinv = np.linalg.pinv(model.actuator_moment())
        self.u_low = None if u_low is None else np.asarray(u_low, float)
        self.u_high = None if u_high is None else np.asarray(u_high, float)

    def reset(self, *, seed: int | None = None) -> None:
        """Stateless."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Controls (nu,)."""
        k = min(round(t / self.dt), self.ref.shape[0] - 1)
        q, qd = x_hat[: self.nq], x_hat[self.nq :]
        qr, qdr = self.ref[k, : self.nq], self.ref[k, self.nq :]
        a = self.qdd[k] + self.kd * (qdr - qd) + self.kp * (qr - q)
        M = self.model.step_mass_matrix(q) if hasattr(self.model, "step_mass_matrix") else self.model.mass_matrix(q)
        tau = M @ a + self.model.bias(q, qd) - self.model.passive(q, qd)
        u = self.B_pinv @ tau
        if self.u_low is not None:
            u = np.clip(u, self.u_low, self.u_high)
        return u


class JointPD:
    """u = Kp (q_r - q) + Kd (q̇_r - q̇) in control units, clipped (MC-PILCO's exploration PD)."""

    def __init__(self, reference: ArrayLike, dt: float, kp: ArrayLike, kd: ArrayLike, *,
                 u_low: ArrayLike, u_high: ArrayLike) -> None:
        self.ref = as_array("reference", reference, (None, None))
        self.nq = self.ref.shape[1] // 2
        self.dt, self.kp, self.kd = float(dt), np.asarray(kp, float), np.asarray(kd, float)
        self.u_low, self.u_high = np.asarray(u_low, float), np.asarray(u_high, float)

    def reset(self, *, seed: int | None = None) -> None:
        """Stateless."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Controls (nu,)."""
        k = min(round(t / self.dt), self.ref.shape[0] - 1)
        e = self.ref[k, : self.nq] - x_hat[: self.nq]
        de = self.ref[k, self.nq :] - x_hat[self.nq :]
        return np.clip(self.kp * e + self.kd * de, self.u_low, self.u_high)


# ---------------------------------------------------------------------------------------- the kinds
_RIGID = ("mass_matrix", "bias", "passive", "actuator_moment")


def _tracking_check(needs_model: bool):
    def check(plant, sim, task, s) -> str | None:
        if task.reference is None:
            return "needs a tracking task (Task.reference)"
        if task.reference.shape[1] % 2 or task.reference.shape[1] // 2 != sim.nu:
            return f"needs one actuator per joint: reference has {task.reference.shape[1]} states, {sim.nu} inputs"
        if needs_model and not all(hasattr(plant, a) for a in _RIGID):
            return f"needs a rigid-body model ({', '.join(_RIGID)}); {type(plant).__name__} has none"
        return None
    return check


def _computed_torque(plant, sim, task, rng, *, kp, kd):
    lo, hi = task.constraints.u_low, task.constraints.u_high
    return ComputedTorque(plant, task.reference, task.dt, kp, kd,
                          u_low=lo if lo is not None else plant.inputs.low,
                          u_high=hi if hi is not None else plant.inputs.high)


def _pd(plant, sim, task, rng, *, kp, kd):
    lo = task.constraints.u_low if task.constraints.u_low is not None else plant.inputs.low
    hi = task.constraints.u_high if task.constraints.u_high is not None else plant.inputs.high
    return JointPD(task.reference, task.dt, kp, kd, u_low=lo, u_high=hi)


#: The ``computed-torque`` kind: inverse dynamics of the plant's own model + PD on the reference.
COMPUTED_TORQUE = ControllerKind("computed-torque", _computed_torque, {"kp": 900.0, "kd": 60.0}, _tracking_check(True),
                                 description="inverse dynamics of the plant's own model + PD on the reference")
#: The ``pd`` kind: joint PD on the reference.
PD = ControllerKind("pd", _pd, {"kp": 1.0, "kd": 0.01}, _tracking_check(False),
                    description="joint PD on the reference (MC-PILCO's poorly tuned exploration PD)")
