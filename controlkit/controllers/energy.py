"""Energy-based swing-up switching to LQR near upright, for a pendulum on an actuated base.

After Åström and Furuta, "Swinging up a pendulum by energy control", Automatica 2000, on any
CasADi plant that gives its mechanical energy.

The pendulum's energy is the plant's own mechanical energy with the base at rest,
``E_p(x) = E(x with the base velocity set to 0)`` (the pole's energy in the base frame: for a
cart-pole ½ J θ̇² - m g l cos θ). Pumping: the input that raises ``E_p`` fastest, from the model,
``s(x) = ∂Ė_p/∂u = ∇E_p(x) · ∂f/∂u`` (symbolic), and

    u = u_max · clip(k_E · (E_up - E_p) / (E_up - E_down) · sign(s) - k_x · q - k_v · q̇, -1, 1),

where q is the base coordinate (the cart position or the arm angle) kept near 0 by the last two
terms. From rest at the bottom (s = 0) the first input is a kick. Within ``catch_angle`` of
upright the controller hands over to an `LQR` (designed at the upright equilibrium) and keeps it
until the angle error exceeds ``release_angle``.

Measured: it swings up and holds both cart-poles at 50 Hz; on the Qube at 50 Hz it does not
(the light pendulum's energy swings with every arm stroke faster than a 0.02 s bang-bang pump
can follow).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ..core.errors import ConfigError, as_vector, check_int, check_positive
from .kind import ControllerKind
from .lqr import lqr_check, lqr_for_task

__all__ = ["KIND", "EnergySwingUp"]


class EnergySwingUp:
    """Swing-up by energy pumping, balance by LQR.

    Args:
        plant: A CasADi plant with ``energy_expr``, one input, one angle state and equilibria
            ``"down"`` and ``"up"``.
        lqr: The balancing controller (called in its own coordinates: the state as measured).
        base: Index of the base coordinate (the cart position / arm angle).
        base_velocity: Index of its velocity.
        angle: Index of the pendulum angle.
        u_max: Input bound.
        k_energy: Energy gain k_E (on the normalised energy error).
        k_base, k_base_velocity: Centring gains on the base (fractions of u_max per unit).
        catch_angle, release_angle: Switching thresholds to and from the LQR [rad].
        kick: First input at rest at the bottom (fraction of u_max).
    """

    def __init__(self, plant: Any, lqr: Any, *, base: int, base_velocity: int, angle: int, u_max: float,
                 k_energy: float = 3.0, k_base: float = 0.5, k_base_velocity: float = 0.2,
                 catch_angle: float = 0.35, release_angle: float = 0.7, kick: float = 0.5) -> None:
        if plant.nu != 1:
            raise ConfigError(f"energy swing-up takes one input; {plant.name} has {plant.nu}")
        eqs = plant.equilibria()
        if not {"down", "up"} <= set(eqs):
            raise ConfigError(f"energy swing-up needs the 'down' and 'up' equilibria; {plant.name} has {sorted(eqs)}")
        for n, i in (("base", base), ("base_velocity", base_velocity), ("angle", angle)):
            if check_int(n, i, low=0) >= plant.nx:
                raise ConfigError(f"{n}={i} is not a state index of {plant.name} (nx = {plant.nx})")
        if len({base, base_velocity, angle}) != 3:
            raise ConfigError(f"base, base_velocity and angle must be three different states, got "
                              f"{(base, base_velocity, angle)}")
        x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u", 1)
        at_rest = ca.vertcat(*[0 if i == base_velocity else x[i] for i in range(plant.nx)])
        Ep = plant.energy_expr(at_rest)
        if Ep is None:
            raise ConfigError(f"{plant.name} defines no mechanical energy")
        Edot = ca.dot(ca.gradient(Ep, x), plant.xdot(x, u))
        s = ca.jacobian(Edot, u)
        self._f = ca.Function("energy_pump", [x, u], [Ep, s])
        self._fdot = ca.Function("energy_rate", [x, u], [Edot])
        self.x_up = np.asarray(eqs["up"][0], float)
        self.E_up = float(self._f(self.x_up, 0.0)[0])
        self.E_down = float(self._f(np.asarray(eqs["down"][0], float), 0.0)[0])
        if not self.E_up > self.E_down:
            raise ConfigError(f"{plant.name}: upright energy {self.E_up} is not above the hanging one {self.E_down}")
        self.lqr, self.nx = lqr, plant.nx
        self.base, self.base_velocity, self.angle = int(base), int(base_velocity), int(angle)
        self.u_max = check_positive("u_max", u_max)
        self.k_energy, self.k_base, self.k_base_velocity = float(k_energy), float(k_base), float(k_base_velocity)
        self.catch_angle, self.release_angle, self.kick = float(catch_angle), float(release_angle), float(kick)
        self.step_info: dict[str, Any] = {}
        self.reset()

    def reset(self, *, seed: int | None = None) -> None:
        """Start in the swing-up mode."""
        self._balancing = False
        if hasattr(self.lqr, "reset"):
            self.lqr.reset(seed=seed)

    def _angle_error(self, x: NDArray[np.float64]) -> float:
        d = x[self.angle] - self.x_up[self.angle]
        return float(abs(np.arctan2(np.sin(d), np.cos(d))))

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Energy pumping far from upright, the LQR near it."""
        x = as_vector("x_hat", x_hat, self.nx)
        err = self._angle_error(x)
        if self._balancing and err > self.release_angle:
            self._balancing = False
        elif not self._balancing and err < self.catch_angle:
            self._balancing = True
        Ep, s = (float(v) for v in self._f(x, 0.0))
        self.step_info = {"balancing": self._balancing, "energy_error": (self.E_up - Ep) / (self.E_up - self.E_down)}
        if self._balancing:
            return np.clip(np.asarray(self.lqr(t, x), float).reshape(1), -self.u_max, self.u_max)
        e = self.step_info["energy_error"]
        pump = self.k_energy * e * np.sign(s) if abs(s) > 1e-9 else self.kick
        v = pump - self.k_base * x[self.base] - self.k_base_velocity * x[self.base_velocity]
        return np.array([self.u_max * np.clip(v, -1.0, 1.0)])


# ---------------------------------------------------------------------------------------- the energy-lqr kind
def pendulum_indices(plant) -> tuple[int, int, int] | str:
    """(base, base velocity, pendulum angle) from the equilibria and the velocity pairs, or why not."""
    eqs = getattr(plant, "equilibria", lambda: {})() or {}
    if not {"down", "up"} <= set(eqs):
        return f"needs 'down' and 'up' equilibria; {plant.name} has {sorted(eqs)}"
    differ = np.flatnonzero(~np.isclose(np.asarray(eqs["up"][0], float), np.asarray(eqs["down"][0], float)))
    pairs = dict(plant.states.velocity_pairs())
    if differ.size != 1 or int(differ[0]) not in pairs or len(pairs) != 2:
        return "needs one pendulum angle (the only state where 'up' and 'down' differ) and one actuated base"
    angle = int(differ[0])
    base = next(i for i in pairs if i != angle)
    return base, pairs[base], angle


def _energy_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant

    if not isinstance(plant, SymbolicPlant) or not hasattr(plant, "energy_expr"):
        return f"energy-lqr needs a CasADi plant with its mechanical energy; {type(plant).__name__} is not one"
    if plant.nu != 1:
        return f"energy-lqr takes one input; {plant.name} has {plant.nu}"
    idx = pendulum_indices(plant)
    if isinstance(idx, str):
        return "energy-lqr " + idx
    if task.constraints.u_high is None or not np.all(np.isfinite(task.constraints.u_high)):
        return "energy-lqr pumps at the input bound; the task gives none"
    up = dict(plant.equilibria())["up"][0]
    # the LQR is weighted by Bryson's rule, not by the cost: only the upright equilibrium is checked
    return lqr_check(plant, sim, _upright_task(task, up), {"q": 1.0, "r": 1.0})


def _upright_task(task, up):
    import dataclasses

    return dataclasses.replace(task, target=np.asarray(up, float))


def _energy(plant, sim, task, rng, *, k_energy, k_base, k_base_velocity, catch_angle, release_angle, kick, q, r):
    base, base_velocity, angle = pendulum_indices(plant)
    up = dict(plant.equilibria())["up"][0]
    u_max = float(np.min(np.abs(task.constraints.u_high)))
    if q is None:  # Bryson's rule: 0.3 (m or rad) on positions and angles, 1 per second on velocities
        vel = {v for _, v in plant.states.velocity_pairs()}
        q = [1.0 if i in vel else 1 / 0.3**2 for i in range(plant.nx)]
    if r is None:  # ... and half the input bound
        r = 1 / (0.5 * u_max) ** 2
    lqr = lqr_for_task(plant, sim, _upright_task(task, up), rng, q=q, r=r, q_floor=1e-6, design_scheme="rk4",
               design_substeps=4)
    return EnergySwingUp(plant, lqr, base=base, base_velocity=base_velocity, angle=angle,
                         u_max=u_max, k_energy=k_energy, k_base=k_base,
                         k_base_velocity=k_base_velocity, catch_angle=catch_angle, release_angle=release_angle,
                         kick=kick)


#: The ``energy-lqr`` kind: energy pumping handing over to an LQR (Bryson's rule) near upright.
KIND = ControllerKind(
    "energy-lqr", _energy,
    {"k_energy": 6.0, "k_base": 0.2, "k_base_velocity": 0.2, "catch_angle": 0.5, "release_angle": 1.2,
     "kick": 0.5, "q": None, "r": None}, _energy_check,
    description="energy-pumping swing-up (Åström-Furuta) handing over to LQR near upright")
