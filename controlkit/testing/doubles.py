"""Systems with closed-form answers, for tests of estimators, controllers and models."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..core.plant import Params, SymbolicPlant
from ..core.signals import Signal, SignalSpec

__all__ = ["DoubleIntegrator", "DoubleIntegratorParams", "ScalarLinear", "ScalarLinearParams"]


@dataclass(frozen=True, kw_only=True)
class ScalarLinearParams(Params):
    """ẋ = a x + b u."""

    a: float = -0.5  # [1/s]
    b: float = 1.0  # [1/s per input unit]


class ScalarLinear(SymbolicPlant):
    """Scalar linear system ẋ = a x + b u (its Euler map is x⁺ = (1 + a dt) x + b dt u)."""

    name = "scalar_linear"
    states = SignalSpec([Signal(name="x", unit="-")])
    inputs = SignalSpec([Signal(name="u", unit="-")])
    params_type = ScalarLinearParams

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Linear right-hand side a x + b u."""
        return self.params.a * x + self.params.b * u

    def equilibria(self):
        """The origin."""
        return {"origin": (np.zeros(1), np.zeros(1))}


@dataclass(frozen=True, kw_only=True)
class DoubleIntegratorParams(Params):
    """A unit mass pushed by a force."""

    mass: float = 1.0  # [kg]
    _positive = ("mass",)


class DoubleIntegrator(SymbolicPlant):
    """q̈ = u / m, state [q, q_dot]; exact ZOH map x⁺ = [[1, dt], [0, 1]] x + [dt²/2, dt]/m u."""

    name = "double_integrator"
    states = SignalSpec([Signal(name="q", unit="m"), Signal(name="q_dot", unit="m/s", derivative_of="q")])
    inputs = SignalSpec([Signal(name="u", unit="N")])
    params_type = DoubleIntegratorParams

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """[q̇, u/m]."""
        return ca.vertcat(x[1], u[0] / self.params.mass)

    def energy_expr(self, x: ca.SX) -> ca.SX:
        """Kinetic energy."""
        return 0.5 * self.params.mass * x[1] ** 2

    def equilibria(self):
        """At rest at the origin."""
        return {"origin": (np.zeros(2), np.zeros(1))}
