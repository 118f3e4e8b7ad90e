"""The registered scenarios (``controlkit.scenarios`` entry points): each plant's standard experiments.

Every scenario names its plant and task by their registry keys and carries its success rule; the
MC-PILCO rule (fixed before any measurement) is the pole within 10° of upright, and where there is
a cart |cart| < 0.1 m, at every sample of the last second.
"""

from __future__ import annotations

import dataclasses
import math

from controlkit.core import RegulationSuccess, Scenario, SuccessCriterion

__all__ = [
    "ball_balancer_stabilize",
    "ball_balancer_stabilize_50hz",
    "mcpilco_cartpole_balance",
    "mcpilco_cartpole_balance_kalman",
    "mcpilco_cartpole_swing_up",
    "mcpilco_cartpole_swing_up_bimodal",
    "mcpilco_cartpole_swing_up_pms",
    "mujoco_cartpole_swing_up",
    "quanser_cartpole_balance",
    "quanser_cartpole_swing_up",
    "quanser_cartpole_swing_up_saturating",
    "qube_balance",
    "qube_swing_up",
    "qube_swing_up_saturating",
    "ur5_tracking",
]

_CART = SuccessCriterion(angle="theta", use_abs=True, position="p")
#: the ball within 1 cm of the plate centre (both axes) over the last second
_BALL_CENTRED = RegulationSuccess(states=("x", "y"), tol=0.01)


def mcpilco_cartpole_balance() -> Scenario:
    """MC-PILCO cart-pole from θ ~ N(π, 0.1²) rad, 3 s at 0.05 s, CVODES, noise-free full state."""
    return Scenario(name="mcpilco-cartpole/balance", plant="mcpilco-cartpole", task="mcpilco-cartpole/balance",
                    success=_CART, description="MC-PILCO cart-pole, balance from 0.1 rad (std) off upright")


def mcpilco_cartpole_balance_kalman() -> Scenario:
    """The balance scenario with positions only (noise 3e-3) and a kinematic Kalman filter for the speeds."""
    return Scenario(name="mcpilco-cartpole/balance-kalman", plant="mcpilco-cartpole",
                    task="mcpilco-cartpole/balance", measured=("p", "theta"), noise_std=3e-3,
                    estimator="kalman", estimator_settings={"accel_std": [10.0, 30.0]}, success=_CART,
                    description="balance, positions measured with 3e-3 noise, velocities from a Kalman filter")


def mcpilco_cartpole_swing_up() -> Scenario:
    """MC-PILCO Scenario 1: swing-up from hanging, 3 s at 0.05 s, measurement noise 0.01."""
    return Scenario(name="mcpilco-cartpole/swing-up", plant="mcpilco-cartpole", task="mcpilco-cartpole/swing-up",
                    noise_std=0.01, success=_CART, description="MC-PILCO cart-pole swing-up (Scenario 1)")


def mcpilco_cartpole_swing_up_bimodal() -> Scenario:
    """Swing-up with the cart starting near p = -1 or +1; success with |p| < 1.1 m."""
    return Scenario(name="mcpilco-cartpole/swing-up-bimodal", plant="mcpilco-cartpole",
                    task="mcpilco-cartpole/swing-up-bimodal", noise_std=0.01,
                    success=dataclasses.replace(_CART, position_tol=1.1),
                    description="MC-PILCO cart-pole swing-up from p = ±1")


def mcpilco_cartpole_swing_up_pms() -> Scenario:
    """MC-PILCO4PMS setting: positions only (noise 3e-3) at 1/30 s, CVODES; speeds by FD + Butterworth."""
    return Scenario(name="mcpilco-cartpole/swing-up-pms", plant="mcpilco-cartpole", task="mcpilco-cartpole/swing-up",
                    task_kwargs={"dt": 1 / 30}, scheme="cvodes", measured=("p", "theta"), noise_std=3e-3,
                    estimator="fd-lowpass", estimator_settings={"cutoff_hz": 7.5}, success=_CART,
                    description="swing-up, positions measured at 1/30 s with 3e-3 noise")


def qube_balance() -> Scenario:
    """Qube from α ~ N(π, 0.1²) rad, 3 s at 0.01 s, the Qube-100 simulator (sub-steps, limiter)."""
    return Scenario(name="qube/balance", plant="qube", task="qube/balance", success=SuccessCriterion(angle="alpha"),
                    description="Qube-Servo 2, balance from 0.1 rad (std) off upright")


def qube_swing_up() -> Scenario:
    """Qube swing-up at 0.02 s for 3 s (the MC-PILCO setting), noise 1e-3."""
    return Scenario(name="qube/swing-up", plant="qube", task="qube/swing-up", dt=0.02, substeps=4,
                    task_kwargs={"duration": 3.0}, noise_std=1e-3, success=SuccessCriterion(angle="alpha"),
                    description="Qube-Servo 2 swing-up, 0.02 s control, 3 s")


def qube_swing_up_saturating() -> Scenario:
    """The Qube swing-up with MC-PILCO's saturating cost instead of the Qube-100 reward's."""
    return qube_swing_up().replace(name="qube/swing-up-saturating",
                                   task_kwargs={"duration": 3.0, "cost": "saturating"},
                                   description="Qube-Servo 2 swing-up, saturating cost, 0.02 s control, 3 s")


def quanser_cartpole_swing_up() -> Scenario:
    """Quanser cart-pole swing-up at 0.02 s (10 semi-implicit Euler sub-steps) for 4 s, noise 1e-3."""
    return Scenario(name="quanser-cartpole/swing-up", plant="quanser-cartpole", task="quanser-cartpole/swing-up",
                    dt=0.02, scheme="semi-implicit-euler", substeps=10, task_kwargs={"duration": 4.0},
                    noise_std=1e-3, success=SuccessCriterion(angle="theta", position="x"),
                    description="Quanser cart-pole (short pole) swing-up, 0.02 s control, 4 s")


def quanser_cartpole_swing_up_saturating() -> Scenario:
    """The Quanser swing-up with MC-PILCO's saturating cost (keeps the cart on the track), 3 s."""
    return quanser_cartpole_swing_up().replace(
        name="quanser-cartpole/swing-up-saturating", task_kwargs={"duration": 3.0, "cost": "saturating"},
        description="Quanser cart-pole swing-up, saturating cost (l_x = 0.3 m), 0.02 s control, 3 s")


def quanser_cartpole_balance() -> Scenario:
    """Quanser linear cart-pole stabilisation from within 0.1 rad of upright, 0.01 s control, 5 s."""
    return Scenario(name="quanser-cartpole/balance", plant="quanser-cartpole", task="quanser-cartpole/stabilize",
                    dt=0.01, substeps=5, task_kwargs={"duration": 5.0},
                    success=SuccessCriterion(angle="theta", position="x"),
                    description="Quanser cart-pole (short pole), stabilise from 0.1 rad off upright")


def ball_balancer_stabilize() -> Scenario:
    """Quanser 2-DoF Ball Balancer: bring the ball to the plate centre (reference task)."""
    return Scenario(name="ball-balancer/stabilize", plant="ball-balancer", task="ball-balancer/stabilize",
                    success=_BALL_CENTRED, description="Quanser Ball Balancer, ball to the centre")


def ball_balancer_stabilize_50hz() -> Scenario:
    """The Ball Balancer task at 50 Hz control: each input held for five of the reference's 0.004 s steps."""
    return Scenario(name="ball-balancer/stabilize-50hz", plant="ball-balancer", task="ball-balancer/stabilize",
                    dt=0.02, substeps=5, task_kwargs={"dt": 0.02}, success=_BALL_CENTRED,
                    description="Quanser Ball Balancer, ball to the centre, 50 Hz control (the reference "
                                "integration, inputs held for 0.02 s)")


def mujoco_cartpole_swing_up() -> Scenario:
    """The MuJoCo cart-pole swing-up (upright at θ = 0), stepped by MuJoCo."""
    return Scenario(name="mujoco-cartpole/swing-up", plant="mujoco-cartpole", task="mujoco-cartpole/swing-up",
                    noise_std=0.01, success=SuccessCriterion(angle="theta", upright=0.0, position="x"),
                    description="MuJoCo cart-pole swing-up")


def ur5_tracking() -> Scenario:
    """UR5 joint-space tracking of a 4 s minimum-jerk reference at 0.02 s, stepped by MuJoCo."""
    return Scenario(name="ur5/tracking", plant="ur5", task="ur5/tracking",
                    description=f"UR5 tracking, success: every joint within 0.1 rad ({math.degrees(0.1):.1f}°) "
                                "of the reference over the last second")
