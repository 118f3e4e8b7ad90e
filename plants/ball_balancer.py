"""Quanser 2-DoF Ball Balancer, as in quanser_robots 0.1.1 (``BallBalancerSim-v0``).

==== ============ ====== =========== =====
 i    state        unit   bounds      angle
==== ============ ====== =========== =====
 0    theta_x      rad    ±π/4        yes   (servo x)
 1    theta_y      rad    ±π/4        yes   (servo y)
 2    x            m      ±0.15       no    (ball)
 3    y            m      ±0.15       no
 4    theta_x_dot  rad/s  ±4π         no
 5    theta_y_dot  rad/s  ±4π         no
 6    x_dot        m/s    ±0.5        no
 7    y_dot        m/s    ±0.5        no
 8    plate_a      rad    —           yes   (hidden plate angle about y, starts at 0)
 9    plate_b      rad    —           yes   (hidden plate angle about x, starts at 0)
==== ============ ====== =========== =====

Inputs: servo voltages ``V_x``, ``V_y`` [V], ±5. The plate angles are extra internal states of the
reference simulator (integrated by forward Euler with the pre-step rates); the first eight states
are what the reference calls the state.

Reference simulator: one 0.004 s semi-implicit Euler step per control step (velocities first,
positions with the new velocities, plate angles with the old rates), after clipping the voltage to
±5 V and applying the asymmetric dead zone (`clip_and_dead_zone`). Its observation carries
velocities from the filter 50 s/(s+50) (`VelocityFilter`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from controlkit.core import (
    Constraints,
    DiscretizationSpec,
    ExpQuadraticReward,
    InitialStateDistribution,
    Params,
    RewardAsCost,
    Signal,
    SignalSpec,
    SymbolicPlant,
    Task,
)
from controlkit.core.errors import unknown_name

__all__ = [
    "BallBalancer",
    "BallBalancerParams",
    "BallOnRing",
    "VelocityFilter",
    "clip_and_dead_zone",
    "stabilize_reward",
    "stabilize_task",
]

V_MAX = 5.0
STATE_HIGH = np.array([np.pi / 4, np.pi / 4, 0.15, 0.15, 4 * np.pi, 4 * np.pi, 0.5, 0.5])


@dataclass(frozen=True, kw_only=True)
class BallBalancerParams(Params):
    """Physical constants of the 2-DoF Ball Balancer (quanser_robots values), SI units."""

    g: float = 9.81  # [m/s^2]
    m_ball: float = 0.003  # [kg]
    r_ball: float = 0.019625  # [m]
    l_plate: float = 0.275  # [m], square plate side
    r_arm: float = 0.0254  # [m]
    K_g: float = 70.0  # gear ratio
    eta_g: float = 0.9  # gearbox efficiency
    eta_m: float = 0.69  # motor efficiency
    J_l: float = 5.2822e-5  # load inertia [kg m^2]
    J_m: float = 4.6063e-7  # motor armature inertia [kg m^2]
    k_m: float = 0.0077  # motor constant [N m/A = V s/rad]
    R_m: float = 2.6  # armature resistance [Ohm]
    B_eq: float = 0.015  # viscous damping at the load [N m s/rad]
    c_frict: float = 0.05  # ball viscous friction [N s/m]
    V_thold_x_pos: float = 0.365  # dead-zone upper edge, x servo [V]
    V_thold_x_neg: float = -0.145  # dead-zone lower edge, x servo [V]
    V_thold_y_pos: float = 0.325  # [V]
    V_thold_y_neg: float = -0.125  # [V]

    _positive = ("m_ball", "r_ball", "l_plate", "r_arm", "K_g", "eta_g", "eta_m", "R_m")
    _nonnegative = ("g", "J_l", "J_m", "k_m", "B_eq", "c_frict")

    def __post_init__(self) -> None:
        super().__post_init__()
        from controlkit.core import ConfigError

        for ax in ("x", "y"):
            if getattr(self, f"V_thold_{ax}_neg") > getattr(self, f"V_thold_{ax}_pos"):
                raise ConfigError(f"V_thold_{ax}_neg must be <= V_thold_{ax}_pos")

    @property
    def J_ball(self) -> float:
        """Ball inertia 2/5 m r² [kg m²]."""
        return 2 / 5 * self.m_ball * self.r_ball**2

    @property
    def J_eq(self) -> float:
        """Equivalent servo inertia η_g K_g² J_m + J_l [kg m²]."""
        return self.eta_g * self.K_g**2 * self.J_m + self.J_l

    @property
    def c_kin(self) -> float:
        """Kinematic ratio 2 r_arm / l_plate."""
        return 2 * self.r_arm / self.l_plate

    @property
    def A_m(self) -> float:
        """Voltage-to-torque gain η_g K_g η_m k_m / R_m [N m/V]."""
        return self.eta_g * self.K_g * self.eta_m * self.k_m / self.R_m

    @property
    def B_eq_v(self) -> float:
        """Total viscous damping incl. back-EMF [N m s/rad]."""
        return (self.eta_g * self.K_g**2 * self.eta_m * self.k_m**2 + self.B_eq * self.R_m) / self.R_m

    @property
    def zeta(self) -> float:
        """M r² + J_ball [kg m²]."""
        return self.m_ball * self.r_ball**2 + self.J_ball


def clip_and_dead_zone(params: BallBalancerParams):
    """Input map of the reference: clip to ±5 V, then zero voltages inside the dead zone."""

    def imap(x: ca.SX, u: ca.SX) -> ca.SX:
        out = []
        for j, ax in enumerate(("x", "y")):
            v = ca.fmin(ca.fmax(u[j], -V_MAX), V_MAX)
            lo, hi = getattr(params, f"V_thold_{ax}_neg"), getattr(params, f"V_thold_{ax}_pos")
            out.append(ca.if_else(ca.logic_and(v >= lo, v <= hi), 0.0, v))
        return ca.vertcat(*out)

    return imap


class BallBalancer(SymbolicPlant):
    """2-DoF ball balancer: state [θx, θy, x, y, θ̇x, θ̇y, ẋ, ẏ, a, b], voltage inputs.

    Args:
        params: Physical parameters.
        simplified: Use the reference's simplified ball dynamics ẍ = c_kin m g r² sin θx / ζ
            (``BallBalancerSimSimpleDyn-v0``) instead of the full model.
    """

    name = "ball-balancer"
    states = SignalSpec([
        Signal(name="theta_x", unit="rad", low=-np.pi / 4, high=np.pi / 4, is_angle=True),
        Signal(name="theta_y", unit="rad", low=-np.pi / 4, high=np.pi / 4, is_angle=True),
        Signal(name="x", unit="m", low=-0.15, high=0.15, description="ball position"),
        Signal(name="y", unit="m", low=-0.15, high=0.15, description="ball position"),
        Signal(name="theta_x_dot", unit="rad/s", low=-4 * np.pi, high=4 * np.pi, derivative_of="theta_x"),
        Signal(name="theta_y_dot", unit="rad/s", low=-4 * np.pi, high=4 * np.pi, derivative_of="theta_y"),
        Signal(name="x_dot", unit="m/s", low=-0.5, high=0.5, derivative_of="x"),
        Signal(name="y_dot", unit="m/s", low=-0.5, high=0.5, derivative_of="y"),
        Signal(name="plate_a", unit="rad", is_angle=True, description="hidden plate angle (x direction)"),
        Signal(name="plate_b", unit="rad", is_angle=True, description="hidden plate angle (y direction)"),
    ])
    inputs = SignalSpec([
        Signal(name="V_x", unit="V", low=-V_MAX, high=V_MAX),
        Signal(name="V_y", unit="V", low=-V_MAX, high=V_MAX),
    ])
    params_type = BallBalancerParams
    variants = {"full": BallBalancerParams, "simplified": BallBalancerParams}
    n_reference_states = 8

    def __init__(self, params: BallBalancerParams | None = None, *, simplified: bool = False) -> None:
        super().__init__(params)
        self.simplified = bool(simplified)
        if self.simplified:
            self.casadi_suffix = "_simplified"

    @classmethod
    def from_variant(cls, variant: str | None = None, **param_changes: float) -> BallBalancer:
        """``"full"`` (default) or ``"simplified"`` ball dynamics."""
        if variant not in (None, "full", "simplified"):
            raise unknown_name("BallBalancer variant", variant, ["full", "simplified"])
        params = BallBalancerParams()
        if param_changes:
            params = params.replace(**param_changes)
        return cls(params, simplified=variant == "simplified")

    def complete_state(self, x0) -> NDArray[np.float64]:
        """Accept the 8 reference states (plate angles then start at 0) or all 10."""
        arr = np.atleast_1d(np.asarray(x0, dtype=np.float64))
        if arr.shape == (self.n_reference_states,):
            arr = np.concatenate([arr, np.zeros(2)])
        return self.check_state(arr, "x0")

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Servo, plate-kinematics and ball equations of the reference."""
        P = self.params
        th_x, th_y, px, py, thx_d, thy_d, px_d, py_d, a, b = (x[i] for i in range(10))
        r, m, g, ck = P.r_ball, P.m_ball, P.g, P.c_kin
        thx_dd = (P.A_m * u[0] - P.B_eq_v * thx_d) / P.J_eq
        thy_dd = (P.A_m * u[1] - P.B_eq_v * thy_d) / P.J_eq
        a_d = ck * thx_d * ca.cos(th_x) / ca.cos(a)
        b_d = -ck * thy_d * ca.cos(-th_y) / ca.cos(b)
        if self.simplified:
            px_dd = ck * m * g * r**2 * ca.sin(th_x) / P.zeta
            py_dd = ck * m * g * r**2 * ca.sin(th_y) / P.zeta
        else:
            a_dd = (ck * (thx_dd * ca.cos(th_x) - thx_d**2 * ca.sin(th_x)) + a_d**2 * ca.sin(a)) / ca.cos(a)
            b_dd = (ck * (-thy_dd * ca.cos(-th_y) - thy_d**2 * ca.sin(-th_y)) + b_d**2 * ca.sin(b)) / ca.cos(b)
            px_dd = (-P.c_frict * px_d * r**2 - P.J_ball * r * a_dd + m * px * a_d**2 * r**2
                     + ck * m * g * r**2 * ca.sin(th_x)) / P.zeta
            py_dd = (-P.c_frict * py_d * r**2 - P.J_ball * r * b_dd + m * py * b_d**2 * r**2
                     + ck * m * g * r**2 * ca.sin(th_y)) / P.zeta
        return ca.vertcat(thx_d, thy_d, px_d, py_d, thx_dd, thy_dd, px_dd, py_dd, a_d, b_d)

    def equilibria(self):
        """Level plate, ball at the centre, zero voltage."""
        return {"center": (np.zeros(10), np.zeros(2))}

    def reference(self) -> DiscretizationSpec:
        """``BallBalancerSim-v0``: one 0.004 s semi-implicit Euler step, clip + dead zone."""
        return DiscretizationSpec(dt=0.004, scheme="semi-implicit-euler", substeps=1,
                                  input_map=clip_and_dead_zone(self.params),
                                  input_map_name="ball_balancer_clip_dead_zone" + repr(
                                      (self.params.V_thold_x_neg, self.params.V_thold_x_pos,
                                       self.params.V_thold_y_neg, self.params.V_thold_y_pos)))

    def effective_input(self, u) -> NDArray[np.float64]:
        """The voltage the reference applies (clip, dead zone) for a command u (2,)."""
        x, us = ca.SX.sym("x", 10), ca.SX.sym("u", 2)
        f = ca.Function("bb_input_map", [x, us], [clip_and_dead_zone(self.params)(x, us)])
        return np.asarray(f(np.zeros(10), self.check_input(u))).ravel()


class VelocityFilter:
    """Reference velocity filter H(s) = ω s/(s + ω) (ω = 50 rad/s), ZOH-discretised.

    ``v_k = e^{-ω dt} v_{k-1} + ω (p_k - p_{k-1})``, initialised so that a constant input gives
    zero velocity (``lfilter_zi`` in the reference). Works on vectors of positions.

    Args:
        dt: Sampling time [s].
        n: Number of channels.
        omega: Corner frequency [rad/s].
    """

    def __init__(self, dt: float, n: int, omega: float = 50.0) -> None:
        self.a1 = math.exp(-omega * dt)
        self.omega = omega
        self.n = n
        self._p_prev = np.zeros(n)
        self._v = np.zeros(n)

    def reset(self, p0: NDArray[np.float64]) -> NDArray[np.float64]:
        """Start at positions p0 (n,) with zero velocity."""
        self._p_prev = np.asarray(p0, dtype=np.float64).copy()
        self._v = np.zeros(self.n)
        return self._v.copy()

    def __call__(self, p: NDArray[np.float64]) -> NDArray[np.float64]:
        """Filtered velocity (n,) after the new positions p (n,)."""
        p = np.asarray(p, dtype=np.float64)
        self._v = self.a1 * self._v + self.omega * (p - self._p_prev)
        self._p_prev = p.copy()
        return self._v.copy()


class BallOnRing(InitialStateDistribution):
    """Reference reset: ball at radius U[0.7, 0.8]·l/2, angle U[0, 2π), velocity U[-0.025, 0.025]²."""

    def __init__(self, l_plate: float = 0.275, nx: int = 10) -> None:
        self.l_plate = l_plate
        self.dim = nx

    @property
    def mean(self) -> NDArray[np.float64]:
        """Zero (the ring is centred)."""
        return np.zeros(self.dim)

    def _draw(self, rng, n):
        out = np.zeros((n, self.dim))
        r = rng.uniform(0.7, 0.8, n).astype(np.float32) * self.l_plate / 2
        phi = rng.uniform(0.0, 2 * np.pi, n).astype(np.float32)
        out[:, 2] = r * np.cos(phi)
        out[:, 3] = r * np.sin(phi)
        out[:, 6:8] = rng.uniform(-0.025, 0.025, (n, 2)).astype(np.float32)
        return out


def stabilize_reward(dt: float = 0.004) -> ExpQuadraticReward:
    """Reference reward ``exp(-c_max (eᵀQe + uᵀRu))`` on the (filtered) observation, e = -obs.

    c_max = -ln(1e-4) / (hᵀQh + a_maxᵀR a_max) with h the float32 state bounds, so r ∈ (0, 1].
    Evaluated on a 10-state vector whose plate angles get zero weight.
    """
    Q = np.array([1e-2, 1e-2, 1.0, 1.0, 1e-4, 1e-4, 1e-2, 1e-2])
    R = np.array([1e-4, 1e-4])
    h = STATE_HIGH.astype(np.float32).astype(np.float64)
    a_max = np.array([V_MAX, V_MAX])
    c_max = -np.log(1e-4) / (h @ (Q * h) + a_max @ (R * a_max))
    return ExpQuadraticReward(np.concatenate([c_max * Q, [0.0, 0.0]]), c_max * R, scale=1.0)


def stabilize_task(*, dt: float = 0.004, duration: float = 4.0) -> Task:
    """``BallBalancerSim-v0``: 1000 steps of 0.004 s from the ring reset, reference reward."""
    reward = stabilize_reward(dt)
    return Task(
        name="ball-balancer/stabilize", dt=dt, duration=duration, initial_state=BallOnRing(),
        reward=reward, cost=RewardAsCost(reward, offset=1.0), target=np.zeros(10),
        constraints=Constraints(u_low=-V_MAX * np.ones(2), u_high=V_MAX * np.ones(2),
                                x_low=np.concatenate([-STATE_HIGH, [-np.inf, -np.inf]]),
                                x_high=np.concatenate([STATE_HIGH, [np.inf, np.inf]])),
        info={"reference": "BallBalancerSim-v0 (quanser_robots 0.1.1)", "max_episode_steps": 1000},
    )
