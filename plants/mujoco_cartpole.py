"""The MuJoCo cart-pole of MC-PILCO's MuJoCo scenario, written from the reference tables.

==== ============ ====== ============ =====
 i    state        unit   bounds       angle
==== ============ ====== ============ =====
 0    x            m      ±5 (limit)   no
 1    theta        rad    ±17.45       yes   (θ = 0 pole **up**)
 2    x_dot        m/s    —            no
 3    theta_dot    rad/s  —            no
==== ============ ====== ============ =====

Input: motor control ``slide`` (force = 100·ctrl N), ctrlrange ±10; MC-PILCO uses |u| ≤ 2.5.
Physics: RK4 at 0.01 s, joint damping 1 on both joints, no contacts; control period 0.05 s
(5 physics steps). Compiled masses: cart 10.472 kg, pole 5.0186 kg with its COM at
(0.0005, 0, 0.3) in the pole frame (slightly off the pole axis, so θ = 0 is not exactly balanced).

`MujocoCartPoleODE` is the same system as a CasADi model whose parameters are read from the compiled
MuJoCo model (an independent check of MuJoCo's dynamics, and a model for MPC / LQR).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from controlkit.core import (
    Constraints,
    DiscretizationSpec,
    GaussianState,
    Params,
    SaturatingCost,
    Signal,
    SignalSpec,
    SymbolicPlant,
    Task,
)

from ._mujoco import MujocoPlant, mujoco

__all__ = ["XML", "MujocoCartPole", "MujocoCartPoleODE", "MujocoCartPoleParams", "swing_up_task"]

XML = """
<mujoco model="cartpole_swingup">
  <compiler angle="radian" inertiafromgeom="auto"/>
  <option timestep="0.01" integrator="RK4" gravity="0 0 -9.81"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <visual><global offwidth="640" offheight="480"/></visual>
  <worldbody>
    <light pos="0 -2 4" dir="0 0.4 -1"/>
    <camera name="side" pos="0 -4.5 0.1" xyaxes="1 0 0 0 0 1"/>
    <geom name="floor" type="plane" size="6 2 0.1" pos="0 0 -0.8" rgba="0.85 0.85 0.85 1"/>
    <geom name="rail" type="capsule" fromto="-5 0 0 5 0 0" size="0.02" rgba="0.3 0.3 0.3 1"/>
    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-5 5" damping="1"/>
      <inertial pos="0 0 0" mass="10.47197551196598"
                diaginertia="0.12671090369478838 0.12671090369478838 0.04817108735504351"
                quat="0.7071067811865476 0 0.7071067811865476 0"/>
      <geom name="cart" type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.1" rgba="0.8 0.5 0.2 1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0" limited="true"
               range="-17.453292519943297 17.453292519943297" damping="1"/>
        <inertial pos="0.0005 0 0.3" mass="5.018591641363306"
                  diaginertia="0.1887497668730885 0.1887497668730885 0.0059064963098460705"
                  quat="0.0008333324652792869 0 -0.9999996527784408 0"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0.001 0 0.6" size="0.049" rgba="0.2 0.5 0.8 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="100" ctrllimited="true" ctrlrange="-10 10"/>
  </actuator>
</mujoco>
"""


class MujocoCartPole(MujocoPlant):
    """MuJoCo cart-pole, state [x, θ, ẋ, θ̇] (θ = 0 up), 5 RK4 steps of 0.01 s per control step."""

    name = "mujoco-cartpole"
    default_camera = "side"

    def __init__(self, n_substeps: int = 5) -> None:
        super().__init__(XML, n_substeps, state_names=("x", "theta", "x_dot", "theta_dot"))

    def equilibria(self):
        """Upright (COM above the pivot: θ = -φ0) and hanging, zero control."""
        phi0 = MujocoCartPoleParams.from_model(self.model).com_angle
        return {"up": (np.array([0.0, -phi0, 0.0, 0.0]), np.zeros(1)),
                "down": (np.array([0.0, math.pi - phi0, 0.0, 0.0]), np.zeros(1))}


@dataclass(frozen=True, kw_only=True)
class MujocoCartPoleParams(Params):
    """Cart-pole constants as MuJoCo compiles them (SI units)."""

    cart_mass: float = 10.47197551196598  # [kg]
    pole_mass: float = 5.018591641363306  # [kg]
    com_distance: float = math.hypot(0.0005, 0.3)  # pivot to pole COM [m]
    com_angle: float = math.atan2(0.0005, 0.3)  # angle of the COM off the pole axis [rad]
    pole_inertia: float = 0.1887497668730885  # about the COM, for rotation about the hinge axis [kg m^2]
    slider_damping: float = 1.0  # [N s/m]
    hinge_damping: float = 1.0  # [N m s/rad]
    gear: float = 100.0  # [N per unit control]
    slider_armature: float = 0.0  # [kg]
    hinge_armature: float = 0.0  # [kg m^2]
    gravity: float = 9.81  # [m/s^2]

    _positive = ("cart_mass", "pole_mass", "com_distance")
    _nonnegative = ("pole_inertia", "slider_damping", "hinge_damping", "slider_armature", "hinge_armature", "gravity")

    @classmethod
    def from_model(cls, model) -> MujocoCartPoleParams:
        """Read the constants from a compiled MuJoCo model of this cart-pole."""
        cart = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "cart")
        pole = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pole")
        ipos = model.body_ipos[pole]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, model.body_iquat[pole])
        R = R.reshape(3, 3)
        I_body = R @ np.diag(model.body_inertia[pole]) @ R.T
        sl = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "slider")
        hi = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "hinge")
        return cls(cart_mass=float(model.body_mass[cart]), pole_mass=float(model.body_mass[pole]),
                   com_distance=float(math.hypot(ipos[0], ipos[2])), com_angle=float(math.atan2(ipos[0], ipos[2])),
                   pole_inertia=float(I_body[1, 1]), slider_damping=float(model.dof_damping[model.jnt_dofadr[sl]]),
                   hinge_damping=float(model.dof_damping[model.jnt_dofadr[hi]]), gear=float(model.actuator_gear[0, 0]),
                   slider_armature=float(model.dof_armature[model.jnt_dofadr[sl]]),
                   hinge_armature=float(model.dof_armature[model.jnt_dofadr[hi]]),
                   gravity=float(-model.opt.gravity[2]))


class MujocoCartPoleODE(SymbolicPlant):
    """The MuJoCo cart-pole as CasADi physics: state [x, θ, ẋ, θ̇], θ = 0 up, input = ctrl."""

    name = "mujoco-cartpole-ode"
    states = SignalSpec([
        Signal(name="x", unit="m", low=-5.0, high=5.0),
        Signal(name="theta", unit="rad", is_angle=True, description="0 = pole up"),
        Signal(name="x_dot", unit="m/s", derivative_of="x"),
        Signal(name="theta_dot", unit="rad/s", derivative_of="theta"),
    ])
    inputs = SignalSpec([Signal(name="slide", unit="-", low=-10.0, high=10.0, description="force = gear·ctrl")])
    params_type = MujocoCartPoleParams

    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Lagrange equations with the COM at (x + r sin(θ+φ0), r cos(θ+φ0))."""
        P = self.params
        th, xd, thd = x[1], x[2], x[3]
        m, r = P.pole_mass, P.com_distance
        a = th + P.com_angle
        m11 = P.cart_mass + m + P.slider_armature
        m12 = m * r * ca.cos(a)
        m22 = P.pole_inertia + m * r**2 + P.hinge_armature
        f1 = P.gear * u[0] - P.slider_damping * xd + m * r * ca.sin(a) * thd**2
        f2 = m * P.gravity * r * ca.sin(a) - P.hinge_damping * thd
        det = m11 * m22 - m12**2
        return ca.vertcat(xd, thd, (m22 * f1 - m12 * f2) / det, (m11 * f2 - m12 * f1) / det)

    def energy_expr(self, x: ca.SX) -> ca.SX:
        """Kinetic + potential energy [J] (potential zero at the pivot height)."""
        P = self.params
        th, xd, thd = x[1], x[2], x[3]
        m, r = P.pole_mass, P.com_distance
        a = th + P.com_angle
        kin = 0.5 * (P.cart_mass + m + P.slider_armature) * xd**2 + m * r * ca.cos(a) * xd * thd \
            + 0.5 * (P.pole_inertia + m * r**2 + P.hinge_armature) * thd**2
        return kin + m * P.gravity * r * ca.cos(a)

    def equilibria(self):
        """COM above / below the pivot, zero control."""
        phi0 = self.params.com_angle
        return {"up": (np.array([0.0, -phi0, 0.0, 0.0]), np.zeros(1)),
                "down": (np.array([0.0, math.pi - phi0, 0.0, 0.0]), np.zeros(1))}

    def reference(self) -> DiscretizationSpec:
        """0.05 s with 5 RK4 sub-steps of 0.01 s, as MuJoCo steps it."""
        return DiscretizationSpec(dt=0.05, scheme="rk4", substeps=5)


def swing_up_task(*, dt: float = 0.05, duration: float = 3.0, u_max: float = 2.5) -> Task:
    """MC-PILCO's MuJoCo swing-up: from hanging (θ = π), cost target |θ| = 0, p = 0, lengthscales [3, 1]."""
    return Task(
        name="mujoco-cartpole/swing-up", dt=dt, duration=duration,
        initial_state=GaussianState(np.array([0.0, math.pi, 0.0, 0.0]), std=1e-2),
        cost=SaturatingCost(4, 1, lengthscales=[1.0, 3.0, np.inf, np.inf], target=[0.0, 0.0, 0.0, 0.0],
                            abs_indices=[1]),
        target=np.zeros(4),
        constraints=Constraints(u_low=np.array([-u_max]), u_high=np.array([u_max])),
        info={"reference": "MC-PILCO test_mcpilco_cartpole_mujoco.py", "measurement_noise_std": 0.01},
    )
