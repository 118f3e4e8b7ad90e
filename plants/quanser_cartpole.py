"""Quanser linear cart-pole (IP02 + SIP), short and long pole, as in quanser_robots 0.1.1.

==== ============ ====== =========== =====
 i    state        unit   bounds      angle
==== ============ ====== =========== =====
 0    x            m      ±0.407      no    (cart on the track)
 1    theta        rad    —           yes   (pole, 0 = hanging down, upright ±π)
 2    x_dot        m/s    —           no
 3    theta_dot    rad/s  —           no
==== ============ ====== =========== =====

Input: motor voltage ``V`` [V]; the action space says ±24 V but the reference simulator **does not
clip** it. ``pl`` is the half pole length (pivot to COM) and ``Jp = pl² mp / 3`` is taken about the
COM, as in the reference.

**Centrifugal sign.** With θ = 0 hanging down, Lagrange's equations give ``+mp pl sin θ θ̇²`` on
the cart's right-hand side; the reference simulator has ``-mp pl sin θ θ̇²``, so its model does not
conserve energy (dE/dt carries an extra ``-2 mp pl sin θ θ̇² ẋ``). The default model reproduces the
reference; ``QuanserCartPole(lagrange_consistent=True)`` (variants ``short-consistent``,
``long-consistent``) uses the physically consistent sign.

Reference simulator: one 0.002 s semi-implicit Euler step per control step (``CartpoleSwingShort``
etc., 500 Hz). The reference adds 1e-6·N(0, 1) V of action noise from numpy's global RNG; in
controlkit that is an explicit, seeded option of the simulator (``action_noise_std=1e-6``), off by
default. θ stays unwrapped in the plant state; the gym environment wraps it where the reference does.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from controlkit.core import (
    Constraints,
    CosineHeightReward,
    DiscretizationSpec,
    MixtureState,
    Params,
    RewardAsCost,
    Signal,
    SignalSpec,
    SymbolicPlant,
    Task,
    UniformState,
    swing_up_cost,
)

__all__ = [
    "QuanserCartPole",
    "QuanserCartPoleParams",
    "height_reward",
    "stabilize_task",
    "swing_up_task",
]

X_LIM = 0.814 / 2  # half track length [m]
SAFE_RANGE = 0.1  # [m]
STABILIZATION_TH = 0.25  # [rad]
V_ACTION = 24.0  # action-space bound [V], not enforced by the reference simulator


@dataclass(frozen=True, kw_only=True)
class QuanserCartPoleParams(Params):
    """Physical constants of the Quanser linear cart-pole (short pole by default), SI units."""

    g: float = 9.81  # [m/s^2]
    eta_m: float = 1.0  # motor efficiency
    eta_g: float = 1.0  # gearbox efficiency
    Kg: float = 3.71  # gear ratio
    Jm: float = 3.9e-7  # rotor inertia [kg m^2]
    r_mp: float = 6.35e-3  # motor pinion radius [m]
    Rm: float = 2.6  # armature resistance [Ohm]
    Kt: float = 0.00767  # torque constant [N m/A]
    Km: float = 0.00767  # back-EMF constant [V s/rad]
    mc: float = 0.37  # cart mass [kg]
    mp: float = 0.127  # pole mass [kg]
    pl: float = 0.3365 / 2  # half pole length, pivot to COM [m]
    Beq: float = 5.4  # cart viscous damping [N s/m]
    Bp: float = 0.0024  # pole viscous damping [N m s/rad]

    _positive = ("Kg", "r_mp", "Rm", "mc", "mp", "pl", "eta_m", "eta_g")
    _nonnegative = ("g", "Jm", "Kt", "Km", "Beq", "Bp")

    @classmethod
    def short(cls) -> QuanserCartPoleParams:
        """Short (medium) pole, 0.127 kg, 0.3365 m."""
        return cls()

    @classmethod
    def long(cls) -> QuanserCartPoleParams:
        """Long pole, 0.23 kg, 0.641 m."""
        return cls(mp=0.23, pl=0.641 / 2)

    @property
    def Jp(self) -> float:
        """Pole inertia pl² mp / 3 [kg m²] (about the COM, as in the reference)."""
        return self.pl**2 * self.mp / 3

    @property
    def Jeq(self) -> float:
        """Cart plus reflected rotor inertia mc + η_g Kg² Jm / r_mp² [kg]."""
        return self.mc + self.eta_g * self.Kg**2 * self.Jm / self.r_mp**2


class QuanserCartPole(SymbolicPlant):
    """Quanser linear cart-pole: state [x, θ, ẋ, θ̇], θ = 0 down, voltage input."""

    name = "quanser-cartpole"
    states = SignalSpec([
        Signal(name="x", unit="m", low=-X_LIM, high=X_LIM, description="cart position"),
        Signal(name="theta", unit="rad", is_angle=True, description="pole angle, 0 = hanging down"),
        Signal(name="x_dot", unit="m/s", derivative_of="x"),
        Signal(name="theta_dot", unit="rad/s", derivative_of="theta"),
    ])
    inputs = SignalSpec([Signal(name="V", unit="V", low=-V_ACTION, high=V_ACTION, description="motor voltage")])
    params_type = QuanserCartPoleParams
    variants = {"short": QuanserCartPoleParams.short, "long": QuanserCartPoleParams.long,
                "short-consistent": QuanserCartPoleParams.short, "long-consistent": QuanserCartPoleParams.long}

    def __init__(self, params: QuanserCartPoleParams | None = None, *, lagrange_consistent: bool = False) -> None:
        super().__init__(params)
        self.lagrange_consistent = bool(lagrange_consistent)
        if self.lagrange_consistent:
            self.casadi_suffix = "_consistent"

    @classmethod
    def from_variant(cls, variant: str | None = None, **param_changes: float) -> QuanserCartPole:
        """``short`` (default), ``long``, or either with ``-consistent`` (Lagrange-consistent sign)."""
        plant = super().from_variant(variant, **param_changes)
        if variant is not None and variant.endswith("-consistent"):
            return cls(plant.params, lagrange_consistent=True)
        return plant

    def motor_force(self, x_dot, V):
        """Cart force F [N] from the motor voltage, back-EMF included."""
        P = self.params
        return (P.eta_g * P.Kg * P.eta_m * P.Kt) / (P.Rm * P.r_mp) * (-P.Kg * P.Km * x_dot / P.r_mp + P.eta_m * V)

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Mass-matrix form of the reference, solved in closed form."""
        P = self.params
        _, th, x_d, th_d = x[0], x[1], x[2], x[3]
        F = self.motor_force(x_d, u[0])
        m11 = P.mp + P.Jeq
        m12 = P.mp * P.pl * ca.cos(th)
        m22 = P.Jp + P.mp * P.pl**2
        centrifugal = P.mp * P.pl * ca.sin(th) * th_d**2
        r1 = F - P.Beq * x_d + (centrifugal if self.lagrange_consistent else -centrifugal)
        r2 = -P.Bp * th_d - P.mp * P.pl * P.g * ca.sin(th)
        # Solve M [ẍ, θ̈] = r by the LU steps LAPACK's dgesv takes for a 2x2 system (the
        # reference calls np.linalg.solve): the same rounding keeps 20 s horizons within 1e-9.
        # M is symmetric positive definite, so no pivoting is needed for stability, and
        # m11 = mp + Jeq > mp·pl >= |m12| for physical parameters, so LAPACK pivots on m11 too.
        l21 = m12 * (1.0 / m11)
        u22 = m22 - l21 * m12
        th_dd = (r2 - l21 * r1) / u22
        x_dd = (r1 - m12 * th_dd) / m11
        return ca.vertcat(x_d, th_d, x_dd, th_dd)

    def energy_expr(self, x: ca.SX) -> ca.SX:
        """½ (mp + Jeq) ẋ² + mp pl cosθ ẋ θ̇ + ½ (Jp + mp pl²) θ̇² - mp pl g cos θ [J]."""
        P = self.params
        th, x_d, th_d = x[1], x[2], x[3]
        kinetic = (0.5 * (P.mp + P.Jeq) * x_d**2 + P.mp * P.pl * ca.cos(th) * x_d * th_d
                   + 0.5 * (P.Jp + P.mp * P.pl**2) * th_d**2)
        return kinetic - P.mp * P.pl * P.g * ca.cos(th)

    def equilibria(self):
        """Hanging and upright pole at the track centre, zero voltage."""
        return {"down": (np.zeros(4), np.zeros(1)), "up": (np.array([0.0, np.pi, 0.0, 0.0]), np.zeros(1))}

    def reference(self) -> DiscretizationSpec:
        """``Cartpole*-v0``: one 0.002 s semi-implicit Euler step, voltage not clipped."""
        return DiscretizationSpec(dt=0.002, scheme="semi-implicit-euler", substeps=1)


def height_reward() -> CosineHeightReward:
    """Reference reward ``1 - cos θ`` on the pre-step state (0 hanging, 2 upright)."""
    return CosineHeightReward(4, 1, angle_index=1)


def _task(name: str, stabilization: bool, dt: float, duration: float, cost: str = "reward",
          lengthscales: tuple[float, float] = (0.3, 3.0)) -> Task:
    reward = height_reward()
    c = swing_up_cost(cost, RewardAsCost(reward, offset=2.0, scale=2.0), position=0, angle=1,
                      lengthscales=lengthscales, what="Quanser cart-pole")
    if stabilization:
        x0 = MixtureState([UniformState([0, -np.pi, 0, 0], [0, -np.pi + 0.1, 0, 0]),
                           UniformState([0, np.pi - 0.1, 0, 0], [0, np.pi, 0, 0])])
    else:
        x0 = UniformState([0, -0.01 * np.pi, 0, 0], [0, 0.01 * np.pi, 0, 0])
    x_done = X_LIM - SAFE_RANGE
    return Task(
        name=name, dt=dt, duration=duration, initial_state=x0, reward=reward,
        cost=c, target=np.array([0.0, np.pi, 0.0, 0.0]),
        constraints=Constraints(u_low=np.array([-V_ACTION]), u_high=np.array([V_ACTION]),
                                x_low=np.array([-x_done, -np.inf, -np.inf, -np.inf]),
                                x_high=np.array([x_done, np.inf, np.inf, np.inf])),
        info={"stabilization": stabilization, "max_episode_steps": 10000,
              "stabilization_th": STABILIZATION_TH, "reference": "quanser_robots 0.1.1 Cartpole", "cost": cost},
    )


def swing_up_task(*, dt: float = 0.002, duration: float = 20.0, cost: str = "reward",
                  lengthscales: tuple[float, float] = (0.3, 3.0)) -> Task:
    """``CartpoleSwing*-v0``: 10000 steps of 0.002 s from θ ~ 0.01·U(-π, π), reward 1 - cos θ.

    Args:
        dt: Control period [s].
        duration: Episode length [s].
        cost: ``"reward"``: the reference reward as the cost ``(1 + cos θ)/2``; it has no cart term
            (the reference ends the episode instead when |x| > 0.307 m, which a model-based
            rollout does not see). ``"saturating"``: MC-PILCO's saturating cost
            ``1 - exp(-(x/ℓ_x)² - ((|θ| - π)/ℓ_θ)²)``, which keeps the cart on the 0.814 m track.
        lengthscales: (ℓ_x [m], ℓ_θ [rad]) of the saturating cost; ℓ_x = 0.3 m is about the
            reference's safe half-range.
    """
    return _task("quanser-cartpole/swing-up", False, dt, duration, cost, lengthscales)


def stabilize_task(*, dt: float = 0.002, duration: float = 20.0) -> Task:
    """``CartpoleStab*-v0``: start within 0.1 rad of upright, ends if |θ - ±π| > 0.25 or |x| > 0.307."""
    return _task("quanser-cartpole/stabilize", True, dt, duration)
