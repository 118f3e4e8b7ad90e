"""Quanser Qube-Servo 2 rotary (Furuta) pendulum, as in quanser_robots 0.1.1 (``Qube-100-v0``).

==== ============ ====== ================== =====
 i    state        unit   bounds (state box) angle
==== ============ ====== ================== =====
 0    theta        rad    ±2.0               yes   (rotary arm)
 1    alpha        rad    ±4π                yes   (pendulum, 0 = hanging down, CCW +)
 2    theta_dot    rad/s  ±30                no
 3    alpha_dot    rad/s  ±40                no
==== ============ ====== ================== =====

Input: motor voltage ``V`` [V], ±5. The arm inertia ``Jr = Mr Lr²/12`` is about the arm's centre
of mass with no parallel-axis term: a quirk of the reference model that is kept on purpose.
The motor torque is ``km (V - km θ̇)/Rm`` (back-EMF included).

Reference simulator: control period 0.01 s, two semi-implicit Euler sub-steps of 0.005 s, and the
action limiter re-evaluated on every sub-step (`action_limiter`). The original keeps a float32 state;
controlkit's reference is the same scheme in float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from controlkit.core import (
    Constraints,
    DiscretizationSpec,
    ExpQuadraticReward,
    GaussianState,
    Params,
    RewardAsCost,
    Signal,
    SignalSpec,
    SymbolicPlant,
    Task,
    swing_up_cost,
)

__all__ = ["Qube", "QubeParams", "action_limiter", "round_to_float32", "swing_up_reward", "swing_up_task"]

#: Limiter constants of the reference: soft walls at |θ| > 1.5 rad with stiffness 20 V/rad.
TH_LIM_MIN = 1.5
TH_LIM_MAX = (2.0 + 1.5) / 2
LIMITER_STIFFNESS = 5.0 / (TH_LIM_MAX - TH_LIM_MIN)
V_MAX = 5.0


@dataclass(frozen=True, kw_only=True)
class QubeParams(Params):
    """Physical constants of the Qube-Servo 2 (quanser_robots values), SI units."""

    g: float = 9.81  # [m/s^2]
    Rm: float = 8.4  # motor resistance [Ohm]
    km: float = 0.042  # back-EMF and torque constant [V s/rad]
    Mr: float = 0.095  # rotary arm mass [kg]
    Lr: float = 0.085  # rotary arm length [m]
    Dr: float = 5e-6  # arm viscous damping [N m s/rad]
    Mp: float = 0.024  # pendulum mass [kg]
    Lp: float = 0.129  # pendulum length [m]
    Dp: float = 1e-6  # pendulum viscous damping [N m s/rad]

    _positive = ("Rm", "Mr", "Lr", "Mp", "Lp")
    _nonnegative = ("g", "km", "Dr", "Dp")

    @property
    def Jr(self) -> float:
        """Arm inertia about its COM [kg m²] (no parallel-axis term, as in the reference)."""
        return self.Mr * self.Lr**2 / 12

    @property
    def Jp(self) -> float:
        """Pendulum inertia about its COM [kg m²]."""
        return self.Mp * self.Lp**2 / 12

    @property
    def c(self) -> tuple[float, float, float, float, float]:
        """Lumped constants (c0, c1, c2, c3, c4) of the reference equations."""
        c0 = self.Jr + self.Mp * self.Lr**2
        c1 = self.Mp * self.Lp**2 / 4
        c2 = self.Mp * self.Lp * self.Lr / 2
        c3 = self.Jp + c1
        c4 = self.Mp * self.Lp * self.g / 2
        return c0, c1, c2, c3, c4


def round_to_float32(v: ca.SX) -> ca.SX:
    """``v`` rounded to the nearest float32 value (ties to even), as a CasADi expression.

    Exact for normal float32 magnitudes (|v| in 1.2e-38 .. 3.4e38; the limiter's voltages are at most
    5 V). Its derivative is zero almost everywhere: rounding is piecewise constant.
    """
    a = ca.fabs(v)
    e = ca.floor(ca.log(a) / np.log(2.0))
    e = ca.if_else(2.0**e > a, e - 1, ca.if_else(2.0 ** (e + 1) <= a, e + 1, e))  # log2 off by one at 2^k
    y = v / 2.0 ** (e - 23)  # 24 significant bits left of the point
    r = ca.if_else(y - ca.floor(y) == 0.5, 2 * ca.floor(y / 2 + 0.5), ca.floor(y + 0.5))  # ties to even
    return ca.if_else(a == 0, v, r * 2.0 ** (e - 23))


def action_limiter(x: ca.SX, u: ca.SX) -> ca.SX:
    """The reference ActionLimiter: soft walls near |θ| = 1.5-1.75 rad, then clip to ±5 V.

    When the arm is beyond ±1.5 rad and moving outwards, a non-zero wall voltage
    ``k (relu(θ-1.75) - relu(θ-1.5) - relu(-θ-1.75) + relu(-θ-1.5))`` replaces the command.
    The reference clips that voltage with ``np.clip(force, low, high)`` against the float32 bounds
    of its action space, which under the NumPy 1.x casting rules of its time returns a float32:
    the wall voltage is rounded to float32 (`round_to_float32`), a commanded voltage is not.
    Without the rounding the trajectories part by 1e-8 at the first limited sub-step and the
    switching walls amplify it. The rounding has zero derivative, so inside the wall the applied
    voltage's derivative with respect to θ is zero in this map.
    """
    th, th_dot = x[0], x[2]

    def relu(v):
        return ca.fmax(v, 0)

    outward = ca.logic_or(ca.logic_and(th > TH_LIM_MIN, th_dot > 0), ca.logic_and(th < -TH_LIM_MIN, th_dot < 0))
    force = LIMITER_STIFFNESS * (relu(th - TH_LIM_MAX) - relu(th - TH_LIM_MIN) - relu(-th - TH_LIM_MAX)
                                 + relu(-th - TH_LIM_MIN))
    v = ca.if_else(ca.logic_and(outward, force != 0), round_to_float32(force), u[0])
    return ca.fmin(ca.fmax(v, -V_MAX), V_MAX)


class Qube(SymbolicPlant):
    """Furuta pendulum: state [θ, α, θ̇, α̇], α = 0 down, voltage input."""

    name = "qube"
    states = SignalSpec([
        Signal(name="theta", unit="rad", low=-2.0, high=2.0, is_angle=True, description="rotary arm angle"),
        Signal(name="alpha", unit="rad", low=-4 * np.pi, high=4 * np.pi, is_angle=True,
               description="pendulum angle, 0 = hanging down"),
        Signal(name="theta_dot", unit="rad/s", low=-30.0, high=30.0, derivative_of="theta"),
        Signal(name="alpha_dot", unit="rad/s", low=-40.0, high=40.0, derivative_of="alpha"),
    ])
    inputs = SignalSpec([Signal(name="V", unit="V", low=-V_MAX, high=V_MAX, description="motor voltage")])
    params_type = QubeParams

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Equations of motion of the reference (symmetric mass matrix, closed-form inverse)."""
        P = self.params
        c0, c1, c2, c3, c4 = P.c
        _, al, th_d, al_d = x[0], x[1], x[2], x[3]
        tau = P.km * (u[0] - P.km * th_d) / P.Rm
        a = c0 + c1 * ca.sin(al) ** 2
        b = c2 * ca.cos(al)
        c = c3
        d = a * c - b**2
        r_th = tau - P.Dr * th_d - (c1 * ca.sin(2 * al) * th_d * al_d - c2 * ca.sin(al) * al_d**2)
        r_al = -P.Dp * al_d - (-0.5 * c1 * ca.sin(2 * al) * th_d**2 + c4 * ca.sin(al))
        th_dd = (c * r_th - b * r_al) / d
        al_dd = (a * r_al - b * r_th) / d
        return ca.vertcat(th_d, al_d, th_dd, al_dd)

    def energy_expr(self, x: ca.SX) -> ca.SX:
        """E = ½ q̇ᵀ M(α) q̇ - c4 cos α [J] (zero potential at the pivot height)."""
        c0, c1, c2, c3, c4 = self.params.c
        al, th_d, al_d = x[1], x[2], x[3]
        kinetic = 0.5 * ((c0 + c1 * ca.sin(al) ** 2) * th_d**2 + 2 * c2 * ca.cos(al) * th_d * al_d + c3 * al_d**2)
        return kinetic - c4 * ca.cos(al)

    def equilibria(self):
        """Hanging and upright pendulum, arm at 0, zero voltage."""
        return {"down": (np.zeros(4), np.zeros(1)), "up": (np.array([0.0, np.pi, 0.0, 0.0]), np.zeros(1))}

    def reference(self) -> DiscretizationSpec:
        """``Qube-100-v0``: 0.01 s, 2 semi-implicit Euler sub-steps, limiter on every sub-step."""
        return DiscretizationSpec(dt=0.01, scheme="semi-implicit-euler", substeps=2,
                                  input_map=action_limiter, input_map_name="qube_action_limiter")


def swing_up_reward(dt_ctrl: float = 0.01) -> ExpQuadraticReward:
    """Qube-100 reward ``exp(-(α_mod² + 5e-3 α̇² + 0.1 θ² + 2e-2 θ̇² + 3e-3 V²)) · dt_ctrl``.

    Evaluated on the pre-step state and the commanded (unclipped) voltage; α_mod = α mod 2π − π.
    """
    return ExpQuadraticReward([1e-1, 1.0, 2e-2, 5e-3], [3e-3], scale=dt_ctrl, mod_indices=[1])


def swing_up_task(*, dt: float = 0.01, duration: float = 6.0, cost: str = "reward",
                  lengthscales: tuple[float, float] = (10**0.5, 3.0)) -> Task:
    """``Qube-100-v0`` swing-up: 600 steps of 0.01 s, x0 ~ N(0, 0.01² I), Qube-100 reward.

    Args:
        dt: Control period [s].
        duration: Episode length [s].
        cost: ``"reward"``: the Qube-100 reward turned into ``1 - r/dt`` (in [0, 1], zero when
            upright and still). ``"saturating"``: MC-PILCO's saturating cost
            ``1 - exp(-(θ/ℓ_θ)² - ((|α| - π)/ℓ_α)²)`` (`SaturatingCost`), the form the MC-PILCO
            cart-pole uses. The reward's weight 1 on α² is a lengthscale of 1 rad: from hanging
            (|α_mod| = π) the cost is 1 - 5e-5 and its gradient ~3e-4, flat where every swing-up
            starts; ℓ_α = 3 rad keeps a slope there. ℓ_θ = √10 rad is the reward's own arm weight
            (0.1 θ²). The task's ``reward`` stays Qube-100's.
        lengthscales: (ℓ_θ, ℓ_α) of the saturating cost [rad]. (With ℓ_θ = 1 rad, tried first, a
            full run's optimisation settled on not swinging; BENCHMARKS.md.)
    """
    reward = swing_up_reward(dt)
    c = swing_up_cost(cost, RewardAsCost(reward, offset=dt, scale=dt), position=0, angle=1,
                      lengthscales=lengthscales, what="Qube swing-up")
    return Task(
        name="qube/swing-up", dt=dt, duration=duration,
        initial_state=GaussianState(np.zeros(4), std=0.01),
        cost=c, reward=reward,
        target=np.array([0.0, np.pi, 0.0, 0.0]),
        constraints=Constraints(u_low=np.array([-V_MAX]), u_high=np.array([V_MAX]),
                                x_low=Qube.states.low, x_high=Qube.states.high),
        info={"reference": "Qube-100-v0 (quanser_robots 0.1.1)", "max_episode_steps": 600, "cost": cost},
    )


def balance_task(*, dt: float = 0.01, duration: float = 3.0, angle_std: float = 0.1) -> Task:
    """Balance from near upright: α ~ N(π, angle_std²), the other states N(0, 0.02²); Qube-100 reward and cost."""
    reward = swing_up_reward(dt)
    up = np.array([0.0, np.pi, 0.0, 0.0])
    return Task(
        name="qube/balance", dt=dt, duration=duration,
        initial_state=GaussianState(up, std=[0.02, angle_std, 0.02, 0.02]),
        cost=RewardAsCost(reward, offset=dt, scale=dt), reward=reward, target=up,
        constraints=Constraints(u_low=np.array([-V_MAX]), u_high=np.array([V_MAX]),
                                x_low=Qube.states.low, x_high=Qube.states.high),
    )
