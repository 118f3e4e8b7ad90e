"""UR5 (CB-series) arm of MC-PILCO's MuJoCo scenario.

The MJCF is written by the project from the reference tables (compiled masses, centres of mass,
principal inertias and frames).

==== ========================= ======= =====
 i    state                     unit    angle
==== ========================= ======= =====
 0-5  q  (pan, lift, elbow, w1, w2, w3)  rad  yes
 6-11 q̇                         rad/s   no
==== ========================= ======= =====

Inputs: six torque actuators (``data.ctrl``), gear 101: ctrlrange ±2 on joints 1-3 (±202 N·m) and
±1 on the wrists (±101 N·m). Joint damping 65 / 45 N·m·s/rad, armature 0.01, contacts and
constraints disabled, Euler at 1 ms; control period 0.02 s (20 physics steps). The tool site ``ee``
sits 0.0823 m along wrist 3's y axis (the UR5 flange offset d6). Geometry is capsules only.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from controlkit.core import Constraints, GaussianState, SaturatingTrackingCost, Task, TrackingSuccess
from controlkit.core.errors import ConfigError

from .._mujoco import MujocoPlant

__all__ = ["ACTUATORS", "BODIES", "JOINTS", "Q0", "UR5", "make_xml", "reference_trajectory", "tracking_task"]

BODIES = {
    "base_link": {"pos": [0.0, 0.0, 1.0],
        "quat": [1.0, 0.0, 0.0, 0.0], "mass": 0.33636,
        "com": [-3.04147e-06, -0.000832447, 0.00757937],
        "inertia": [0.000830863, 0.000436732, 0.000423013],
        "iquat": [0.5002009556917011, 0.4998009557271335, -0.5010219556189761, 0.49897395580038995]},
    "shoulder_link": {"pos": [0.0, 0.0, 0.089159],
        "quat": [1.0, 0.0, 0.0, 0.0], "mass": 1.33195,
        "com": [-3.16834e-06, 0.00833437, 0.00186356],
        "inertia": [0.00295539, 0.00272729, 0.00246745],
        "iquat": [0.9791344594069323, -0.20321209534650164, -4.675572193764358e-05, 0.0007433173487622559]},
    "upper_arm_link": {"pos": [0.0, 0.13585, 0.0],
        "quat": [0.7071067811865475, 0.0, 0.7071067811865475, 0.0], "mass": 4.9595,
        "com": [1.05006e-09, 0.00453623, 0.212495],
        "inertia": [0.120831, 0.119791, 0.00779386],
        "iquat": [0.9999999999845939, -1.7998999999722704e-06, 5.048499999922222e-06, -1.4440199999777533e-06]},
    "forearm_link": {"pos": [0.0, -0.1197, 0.425],
        "quat": [1.0, 0.0, 0.0, 0.0], "mass": 2.4397,
        "com": [-6.4011e-07, 0.00288455, 0.205814],
        "inertia": [0.0476379, 0.0474507, 0.00208267],
        "iquat": [0.999491897714602, 0.031873896738108407, 3.503809641429246e-07, 3.3308696591274734e-05]},
    "wrist_1_link": {"pos": [0.0, 0.0, 0.39225],
        "quat": [0.7071067811865475, 0.0, 0.7071067811865475, 0.0], "mass": 0.44595,
        "com": [1.91311e-06, 0.0890005, -0.00510674],
        "inertia": [0.000529763, 0.000494187, 0.000349851],
        "iquat": [0.9999640621033211, 0.008473770526268206, 3.6051102238973646e-05, -0.0002615630162445158]},
    "wrist_2_link": {"pos": [0.0, 0.093, 0.0],
        "quat": [1.0, 0.0, 0.0, 0.0], "mass": 0.444758,
        "com": [-1.91219e-06, -0.00509383, 0.0904448],
        "inertia": [0.000527329, 0.000493077, 0.000347787],
        "iquat": [0.7069077276443235, 0.7073057274909831, -0.00016418993674130366, 0.00021329991782033053]},
    "wrist_3_link": {"pos": [0.0, 0.0, 0.09465],
        "quat": [1.0, 0.0, 0.0, 0.0], "mass": 0.128829,
        "com": [8.27932e-09, 0.0639244, 0.000225183],
        "inertia": [8.45498e-05, 5.41732e-05, 5.33607e-05],
        "iquat": [0.7071070005672131, 0.0006237810005003722, -0.0006360880005102444, 0.7071060005672123]},
}
JOINTS = {
    "shoulder_pan_joint": {"axis": [0.0, 0.0, 1.0], "damping": 65.0, "armature": 0.01},
    "shoulder_lift_joint": {"axis": [0.0, 1.0, 0.0], "damping": 65.0, "armature": 0.01},
    "elbow_joint": {"axis": [0.0, 1.0, 0.0], "damping": 65.0, "armature": 0.01},
    "wrist_1_joint": {"axis": [0.0, 1.0, 0.0], "damping": 45.0, "armature": 0.01},
    "wrist_2_joint": {"axis": [0.0, 0.0, 1.0], "damping": 45.0, "armature": 0.01},
    "wrist_3_joint": {"axis": [0.0, 1.0, 0.0], "damping": 45.0, "armature": 0.01},
}
ACTUATORS = {
    "shoulder_pan_T": {"gear": 101.0, "ctrlrange": [-2.0, 2.0]},
    "shoulder_lift_T": {"gear": 101.0, "ctrlrange": [-2.0, 2.0]},
    "forearm_T": {"gear": 101.0, "ctrlrange": [-2.0, 2.0]},
    "wrist_1_T": {"gear": 101.0, "ctrlrange": [-1.0, 1.0]},
    "wrist_2_T": {"gear": 101.0, "ctrlrange": [-1.0, 1.0]},
    "wrist_3_T": {"gear": 101.0, "ctrlrange": [-1.0, 1.0]},
}

# joint living in each moving link, in chain order
_CHAIN = [("shoulder_link", "shoulder_pan_joint"), ("upper_arm_link", "shoulder_lift_joint"),
          ("forearm_link", "elbow_joint"), ("wrist_1_link", "wrist_1_joint"), ("wrist_2_link", "wrist_2_joint"),
          ("wrist_3_link", "wrist_3_joint")]
# capsules for rendering only (contacts are disabled): (from, to, radius) in the link frame
_GEOMS = {
    "base_link": ((0, 0, 0), (0, 0, 0.05), 0.06),
    "shoulder_link": ((0, -0.06, 0), (0, 0.1, 0), 0.06),
    "upper_arm_link": ((0, 0, 0), (0, 0, 0.425), 0.05),
    "forearm_link": ((0, 0, 0), (0, 0, 0.392), 0.04),
    "wrist_1_link": ((0, 0, 0), (0, 0.09, 0), 0.035),
    "wrist_2_link": ((0, 0, 0), (0, 0, 0.09), 0.035),
    "wrist_3_link": ((0, 0, 0), (0, 0.08, 0), 0.03),
}
Q0 = np.array([0.0, -1.48, 1.85, -0.47, 1.48, 0.0])  # first row of MC-PILCO's target trajectory
EE_OFFSET = 0.0823


def _f(v) -> str:
    return " ".join(repr(float(a)) for a in v)


def make_xml() -> str:
    """The MJCF text of the UR5 model."""
    out = ['<mujoco model="ur5">', '  <compiler angle="radian" inertiafromgeom="false"/>',
           '  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81">',
           '    <flag constraint="disable" contact="disable"/>', "  </option>",
           '  <visual><global offwidth="640" offheight="480"/></visual>',
           '  <default><geom contype="0" conaffinity="0" rgba="0.6 0.65 0.7 1"/></default>',
           "  <worldbody>", '    <light pos="1 -1 3" dir="-0.3 0.3 -1"/>',
           '    <camera name="front" pos="1.5 -1.5 1.8" mode="targetbody" target="base_link"/>',
           '    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.85 0.85 0.85 1"/>',
           '    <geom name="pedestal" type="cylinder" fromto="0 0 0 0 0 1" size="0.05" rgba="0.3 0.3 0.3 1"/>']
    indent = "    "

    def body(name: str, joint: str | None) -> list[str]:
        b = BODIES[name]
        g = _GEOMS[name]
        lines = [f'{indent}<body name="{name}" pos="{_f(b["pos"])}" quat="{_f(b["quat"])}">',
                 f'{indent}  <inertial pos="{_f(b["com"])}" mass="{b["mass"]!r}" diaginertia="{_f(b["inertia"])}" '
                 f'quat="{_f(b["iquat"])}"/>']
        if joint is not None:
            j = JOINTS[joint]
            lines.append(f'{indent}  <joint name="{joint}" type="hinge" axis="{_f(j["axis"])}" limited="false" '
                         f'damping="{j["damping"]!r}" armature="{j["armature"]!r}"/>')
        lines.append(f'{indent}  <geom name="{name}_geom" type="capsule" fromto="{_f(g[0])} {_f(g[1])}" '
                     f'size="{g[2]}"/>')
        return lines

    opened = 0
    out += body("base_link", None)
    opened += 1
    for link, joint in _CHAIN:
        indent += "  "
        out += body(link, joint)
        opened += 1
    out.append(f'{indent}  <site name="ee" pos="0 {EE_OFFSET} 0" size="0.02" rgba="1 0.3 0.2 1"/>')
    for _ in range(opened):
        out.append(f"{indent}</body>")
        indent = indent[:-2]
    out.append("  </worldbody>")
    out.append("  <actuator>")
    for (name, a), (_, joint) in zip(ACTUATORS.items(), _CHAIN):
        out.append(f'    <general name="{name}" joint="{joint}" gear="{a["gear"]!r}" ctrllimited="true" '
                   f'ctrlrange="{_f(a["ctrlrange"])}"/>')
    out.append("  </actuator>")
    out.append("</mujoco>")
    return "\n".join(out)


class UR5(MujocoPlant):
    """UR5 arm: state [q(6), q̇(6)], torque controls, 20 Euler steps of 1 ms per control step."""

    name = "ur5"
    default_camera = "front"

    def __init__(self, n_substeps: int = 20) -> None:
        joints = [j for _, j in _CHAIN]
        super().__init__(make_xml(), n_substeps,
                         state_names=tuple(j.removesuffix("_joint") for j in joints)
                         + tuple(j.removesuffix("_joint") + "_dot" for j in joints))

    def equilibria(self):
        """None: gravity acts at every configuration except where torques hold the arm."""
        return {}


def _min_jerk(q_a: NDArray, q_b: NDArray, T: float, t: NDArray) -> tuple[NDArray, NDArray]:
    s = np.clip(t / T, 0.0, 1.0)[:, None]
    pos = q_a + (q_b - q_a) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    vel = (q_b - q_a) * (30 * s**2 - 60 * s**3 + 30 * s**4) / T
    return pos, vel


def reference_trajectory(*, dt: float = 0.02, duration: float = 4.0,
                         waypoints: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """Joint reference (T+1, 12) = [q, q̇]: minimum-jerk segments of equal length through waypoints.

    The default waypoints start and end at Q0 and pass two poses that move every joint by
    0.3-0.6 rad; positions and velocities are continuous, velocities are zero at each waypoint.
    """
    if waypoints is None:
        waypoints = np.array([Q0, Q0 + [0.6, -0.4, 0.5, 0.4, -0.5, 0.6], Q0 + [-0.5, 0.3, -0.4, -0.3, 0.4, -0.6], Q0])
    waypoints = np.asarray(waypoints, dtype=np.float64)
    if waypoints.ndim != 2 or waypoints.shape[1] != 6 or waypoints.shape[0] < 2:
        raise ConfigError(f"waypoints must have shape (K >= 2, 6), got {waypoints.shape}")
    n = round(duration / dt)
    t = np.arange(n + 1) * dt
    seg = duration / (waypoints.shape[0] - 1)
    out = np.empty((n + 1, 12))
    for k, tk in enumerate(t):
        i = min(int(tk // seg), waypoints.shape[0] - 2)
        p, v = _min_jerk(waypoints[i], waypoints[i + 1], seg, np.array([tk - i * seg]))
        out[k, :6], out[k, 6:] = p[0], v[0]
    return out



def tracking_task(*, dt: float = 0.02, duration: float = 4.0, success_tol: float = 0.1) -> Task:
    """MC-PILCO's UR5 tracking: follow `reference_trajectory` for 4 s at 0.02 s.

    The task's cost is MC-PILCO's saturating distance from the reference at each step
    (`SaturatingTrackingCost`, lengthscales 0.5 rad on the angles and 1 rad/s on the speeds; the
    same as `tracking_cost`); ``task.reference`` holds the reference (T+1, 12). Success: every joint
    within ``success_tol`` rad of the reference over the last second.
    """
    ref = reference_trajectory(dt=dt, duration=duration)
    joints = tuple(f"{j.removesuffix('_joint')}" for _, j in _CHAIN)
    return Task(
        name="ur5/tracking", dt=dt, duration=duration,
        initial_state=GaussianState(ref[0], std=1e-3),
        cost=SaturatingTrackingCost(12, 6, lengthscales=_TRACKING_LENGTHSCALES, reference=ref),
        target=ref[-1], reference=ref, success=TrackingSuccess(states=joints, tol=success_tol),
        constraints=Constraints(u_low=-np.ones(6), u_high=np.ones(6)),
        info={"measurement_noise_std": 1e-3, "u_max_mcpilco": 1.0},
    )


_TRACKING_LENGTHSCALES = [0.5] * 6 + [1.0] * 6


def tracking_cost(X: NDArray[np.float64], ref: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per-step saturating tracking cost (T+1,) of states X (T+1, 12) against ref (T+1, 12)."""
    ell = np.array(_TRACKING_LENGTHSCALES)
    return 1 - np.exp(-(((X - ref) / ell) ** 2).sum(-1))


def tracking_rmse(X: NDArray[np.float64], ref: NDArray[np.float64]) -> float:
    """Joint-position tracking RMSE [rad] over all joints and samples."""
    return float(math.sqrt(np.mean((X[:, :6] - ref[:, :6]) ** 2)))
