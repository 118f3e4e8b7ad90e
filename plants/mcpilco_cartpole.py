"""The MC-PILCO cart-pole (ODE model of the MC-PILCO guide and paper).

==== ============ ====== ============ =====
 i    state        unit   bounds       angle
==== ============ ====== ============ =====
 0    p            m      (-inf, inf)  no
 1    p_dot        m/s    (-inf, inf)  no
 2    theta        rad    (-inf, inf)  yes
 3    theta_dot    rad/s  (-inf, inf)  no
==== ============ ====== ============ =====

Input: horizontal force on the cart ``u`` [N], |u| <= 10 in the swing-up task.
Convention: θ = 0 is the pole **hanging down** (stable); the swing-up target is |θ| = π and θ is
not wrapped. The pole is a uniform rod of full length ``pole_length`` (COM at l/2, inertia about
the pivot m l²/3); the cart has viscous friction ``friction``.

The reference simulator integrates the ODE over each 0.05 s sample with the input held (ZOH) by
an adaptive integrator (LSODA at rtol = atol = 1.49e-8 in the original); here the reference scheme
is CVODES at rtol = atol = 1e-10.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from controlkit.core import (
    Constraints,
    DiscretizationSpec,
    GaussianState,
    MixtureState,
    Params,
    SaturatingCost,
    Signal,
    SignalSpec,
    SymbolicPlant,
    Task,
)

__all__ = ["MCPilcoCartPole", "MCPilcoCartPoleParams", "bimodal_swing_up_task", "swing_up_task"]


@dataclass(frozen=True, kw_only=True)
class MCPilcoCartPoleParams(Params):
    """Physical constants of the MC-PILCO cart-pole, SI units."""

    cart_mass: float = 0.5  # m1 [kg]
    pole_mass: float = 0.5  # m2 [kg]
    pole_length: float = 0.5  # l [m], full length of the uniform rod
    friction: float = 0.1  # b [N s/m], viscous friction of the cart
    gravity: float = 9.81  # g [m/s^2]

    _positive = ("cart_mass", "pole_mass", "pole_length")
    _nonnegative = ("friction", "gravity")


class MCPilcoCartPole(SymbolicPlant):
    """Cart-pole of MC-PILCO: state [p, ṗ, θ, θ̇], θ = 0 down, force input [N]."""

    name = "mcpilco-cartpole"
    states = SignalSpec([
        Signal(name="p", unit="m", description="cart position"),
        Signal(name="p_dot", unit="m/s", derivative_of="p", description="cart velocity"),
        Signal(name="theta", unit="rad", is_angle=True, description="pole angle, 0 = hanging down"),
        Signal(name="theta_dot", unit="rad/s", derivative_of="theta", description="pole angular velocity"),
    ])
    inputs = SignalSpec([Signal(name="u", unit="N", low=-10.0, high=10.0, description="force on the cart")])
    params_type = MCPilcoCartPoleParams

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Equations of motion (MC-PILCO ``ode_systems.cartpole``)."""
        P = self.params
        m1, m2, l, b, g = P.cart_mass, P.pole_mass, P.pole_length, P.friction, P.gravity
        p_dot, th, th_dot, F = x[1], x[2], x[3], u[0]
        s, c = ca.sin(th), ca.cos(th)
        den = 4 * (m1 + m2) - 3 * m2 * c**2
        p_dd = (2 * m2 * l * th_dot**2 * s + 3 * m2 * g * s * c + 4 * F - 4 * b * p_dot) / den
        th_dd = (-3 * m2 * l * th_dot**2 * s * c - 6 * (m1 + m2) * g * s - 6 * (F - b * p_dot) * c) / (l * den)
        return ca.vertcat(p_dot, p_dd, th_dot, th_dd)

    def energy_expr(self, x: ca.SX) -> ca.SX:
        """Kinetic + potential energy [J]; potential zero at the pivot height."""
        P = self.params
        m1, m2, l, g = P.cart_mass, P.pole_mass, P.pole_length, P.gravity
        p_dot, th, th_dot = x[1], x[2], x[3]
        vx = p_dot + l / 2 * ca.cos(th) * th_dot  # COM velocity, θ = 0 down: COM at (p + l/2 sinθ, -l/2 cosθ)
        vy = l / 2 * ca.sin(th) * th_dot
        kinetic = 0.5 * m1 * p_dot**2 + 0.5 * m2 * (vx**2 + vy**2) + 0.5 * (m2 * l**2 / 12) * th_dot**2
        return kinetic - m2 * g * l / 2 * ca.cos(th)

    def equilibria(self):
        """Hanging (stable) and upright (unstable) equilibria with u = 0."""
        return {"down": (np.zeros(4), np.zeros(1)), "up": (np.array([0.0, 0.0, np.pi, 0.0]), np.zeros(1))}

    def reference(self) -> DiscretizationSpec:
        """0.05 s ZOH steps through CVODES at tight tolerances (the original used odeint/LSODA)."""
        return DiscretizationSpec(dt=0.05, scheme="cvodes", abstol=1e-10, reltol=1e-10)


def _swing_up_cost() -> SaturatingCost:
    # c = 1 - exp(-((|θ| - π)/3)² - (p/1)²)
    return SaturatingCost(4, 1, lengthscales=[1.0, np.inf, 3.0, np.inf], target=[0.0, 0.0, np.pi, 0.0],
                          abs_indices=[2])


def swing_up_task(*, dt: float = 0.05, duration: float = 3.0, u_max: float = 10.0) -> Task:
    """MC-PILCO's Scenario 1: 3 s at 0.05 s, x0 ~ N(0, 1e-4 I), MC-PILCO saturating cost."""
    return Task(
        name="mcpilco-cartpole/swing-up", dt=dt, duration=duration,
        initial_state=GaussianState(np.zeros(4), std=1e-2),
        cost=_swing_up_cost(), target=np.array([0.0, 0.0, np.pi, 0.0]),
        constraints=Constraints(u_low=np.array([-u_max]), u_high=np.array([u_max])),
        info={"measurement_noise_std": 0.01, "reference": "MC-PILCO test_mcpilco_cartpole.py"},
    )


def balance_task(*, dt: float = 0.05, duration: float = 3.0, u_max: float = 10.0,
                 angle_std: float = 0.1) -> Task:
    """Balance from near upright: θ ~ N(π, angle_std²), the other states N(0, 0.02²); the swing-up cost."""
    up = np.array([0.0, 0.0, np.pi, 0.0])
    return Task(
        name="mcpilco-cartpole/balance", dt=dt, duration=duration,
        initial_state=GaussianState(up, std=[0.02, 0.02, angle_std, 0.02]),
        cost=_swing_up_cost(), target=up,
        constraints=Constraints(u_low=np.array([-u_max]), u_high=np.array([u_max])),
    )


def bimodal_swing_up_task(*, dt: float = 0.05, duration: float = 3.0, u_max: float = 10.0) -> Task:
    """Swing-up with the cart starting near p = -1 or p = +1 (MC-PILCO's bimodal scenario)."""
    comps = [GaussianState(np.array([s, 0.0, 0.0, 0.0]), std=1e-2) for s in (-1.0, 1.0)]
    return Task(
        name="mcpilco-cartpole/swing-up-bimodal", dt=dt, duration=duration,
        initial_state=MixtureState(comps), cost=_swing_up_cost(),
        target=np.array([0.0, 0.0, np.pi, 0.0]),
        constraints=Constraints(u_low=np.array([-u_max]), u_high=np.array([u_max])),
    )
