"""The model-based controller kinds: how each is derived from a scenario's plant and task.

Each kind is a ``make(plant, sim, task, rng, **settings)`` factory and a ``check(plant, sim, task,
settings) -> reason | None``; `controlkit.controllers.registry` names them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..core.errors import SolverError

__all__ = ["cost_weights"]


# ---------------------------------------------------------------------------------------- zero
def _zero(plant, sim, task, rng):
    from .base import ZeroInput

    return ZeroInput(sim.nu)


# ---------------------------------------------------------------------------------------- LQR
def _equilibrium(plant: Any, task: Any) -> tuple[str, np.ndarray, np.ndarray] | None:
    eqs = getattr(plant, "equilibria", lambda: {})() or {}
    if task.target is None or not eqs:
        return None
    angles = set(plant.states.angles)

    def dist(x: np.ndarray) -> float:
        e = np.asarray(x, float) - task.target
        for i in angles:
            e[i] = np.arctan2(np.sin(e[i]), np.cos(e[i]))
        return float(np.linalg.norm(e))

    name, (x, u) = min(eqs.items(), key=lambda kv: dist(kv[1][0]))
    if dist(x) > 1e-6:
        return None
    return name, np.asarray(x, float), np.asarray(u, float)


def _lqr_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant

    if not isinstance(plant, SymbolicPlant):
        return f"lqr needs a CasADi plant to linearise; {type(plant).__name__} is not one"
    if _equilibrium(plant, task) is None:
        return (f"lqr needs an equilibrium of {plant.name} at the task's target {task.target}; "
                f"the plant has {sorted(getattr(plant, 'equilibria', dict)() or {})}")
    if task.cost is None and (s["q"] is None or s["r"] is None):
        return "lqr takes its weights from the task's cost; the task has none (give q and r)"
    return None


def cost_weights(task: Any, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hessians (Q (nx, nx), R (nu, nu)) of the task's stage cost at (x, u), projected onto PSD matrices."""
    import casadi as ca

    cost = task.cost.at(0)
    xs, us = ca.SX.sym("x", x.size), ca.SX.sym("u", u.size)
    lsym = cost.casadi(xs, us)
    H = ca.Function("h", [xs, us], [ca.hessian(lsym, xs)[0], ca.hessian(lsym, us)[0]])
    Q, R = (np.asarray(m, dtype=np.float64) for m in H(x, u))

    def psd(M: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh((M + M.T) / 2)
        return (V * np.clip(w, 0.0, None)) @ V.T

    return psd(Q), psd(R)


def _lqr(plant, sim, task, rng, *, q, r, q_floor, design_scheme, design_substeps):
    from ..core.plant import DiscretizationSpec
    from .lqr import LQR

    _, x_eq, u_eq = _equilibrium(plant, task)
    Q, R = cost_weights(task, x_eq, u_eq) if task.cost is not None else (None, None)
    if q is not None:
        Q = np.diag(np.broadcast_to(np.asarray(q, float), (plant.nx,)))
    if r is not None:
        R = np.diag(np.broadcast_to(np.asarray(r, float), (plant.nu,)))
    elif np.linalg.eigvalsh(R).min() <= 1e-12 * max(1.0, np.abs(Q).max()):
        R = 0.1 * np.eye(plant.nu) * max(np.abs(np.diag(Q)).max(), 1e-12)  # the cost has no input term
    # a cost Hessian is only semi-definite (the Quanser reward has no cart term): a floor on Q keeps
    # every marginal mode (the cart position) detectable, so the Riccati equation has a solution
    Q = Q + q_floor * max(float(np.abs(np.diag(Q)).max()), 1e-12) * np.eye(plant.nx)
    spec = DiscretizationSpec(dt=task.dt, scheme=design_scheme, substeps=design_substeps)
    try:
        return LQR.from_plant(plant, x_eq, u_eq, Q, R, spec)
    except SolverError as exc:
        raise SolverError(f"{exc}; the lqr kind adds q_floor = {q_floor:g} x max(diag Q) to every state's weight: "
                          "a larger q_floor (e.g. 1e-3) weighs the states the cost leaves out") from None


# ---------------------------------------------------------------------------------------- tracking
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
    from .computed_torque import ComputedTorque

    lo, hi = task.constraints.u_low, task.constraints.u_high
    return ComputedTorque(plant, task.reference, task.dt, kp, kd,
                          u_low=lo if lo is not None else plant.inputs.low,
                          u_high=hi if hi is not None else plant.inputs.high)


def _pd(plant, sim, task, rng, *, kp, kd):
    from .computed_torque import JointPD

    lo = task.constraints.u_low if task.constraints.u_low is not None else plant.inputs.low
    hi = task.constraints.u_high if task.constraints.u_high is not None else plant.inputs.high
    return JointPD(task.reference, task.dt, kp, kd, u_low=lo, u_high=hi)


# ---------------------------------------------------------------------------------------- NMPC
def _nmpc_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant

    if not isinstance(plant, SymbolicPlant):
        return f"nmpc needs a CasADi plant as its prediction model; {type(plant).__name__} is not one"
    if task.cost is None:
        return "nmpc minimises the task's cost; the task has none"
    if getattr(task.cost, "time_varying", False):
        return "nmpc here takes regulation tasks (a time-invariant cost)"
    return None


def _nmpc(plant, sim, task, rng, *, solver, horizon, substeps, terminal_weight, max_iter, compile, convexify_margin,
          qp_solver, hessian_floor):
    from .mpc import NMPC, NMPCConfig, OCPConfig

    return NMPC(plant, task, NMPCConfig(solver=solver, max_iter=max_iter, compile=compile,
                                        convexify_margin=convexify_margin, qp_solver=qp_solver,
                                        hessian_floor=hessian_floor,
                                        ocp=OCPConfig(horizon=horizon, substeps=substeps,
                                                      terminal_weight=terminal_weight)))


# ---------------------------------------------------------------------------------------- sampling MPC
def _box(plant, task):
    lo = task.constraints.u_low if task.constraints.u_low is not None else getattr(plant.inputs, "low", None)
    hi = task.constraints.u_high if task.constraints.u_high is not None else getattr(plant.inputs, "high", None)
    return lo, hi


def _sampling_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant
    from .sampling import OPTIMIZERS

    if not isinstance(plant, SymbolicPlant):
        return f"sampling-mpc predicts with a CasADi plant; {type(plant).__name__} is not one"
    if task.cost is None:
        return "sampling-mpc minimises the task's cost; the task has none"
    lo, hi = _box(plant, task)
    if lo is None or hi is None or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return "sampling-mpc samples inside the input box; the task and the plant give no finite bounds"
    if s["optimizer"] not in OPTIMIZERS:
        return f"unknown optimizer {s['optimizer']!r}; expected one of {sorted(OPTIMIZERS)}"
    return None


def _sampling(plant, sim, task, rng, *, optimizer, horizon, knots, budget, options, predict_scheme,
              predict_substeps, terminal_weight):
    from ..core.plant import DiscretizationSpec
    from .sampling import PlantPredictor, SamplingMPC, make_optimizer

    lo, hi = _box(plant, task)
    pred = PlantPredictor(plant, DiscretizationSpec(dt=task.dt, scheme=predict_scheme, substeps=predict_substeps))
    opt = make_optimizer(optimizer, knots or horizon, lo, hi, budget=budget, **dict(options or {}))
    return SamplingMPC(pred, task, opt, horizon=horizon, terminal_weight=terminal_weight,
                       seed=int(rng.integers(2**31)))


# ---------------------------------------------------------------------------------------- energy + LQR
def _pendulum_indices(plant) -> tuple[int, int, int] | str:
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
    idx = _pendulum_indices(plant)
    if isinstance(idx, str):
        return "energy-lqr " + idx
    if task.constraints.u_high is None or not np.all(np.isfinite(task.constraints.u_high)):
        return "energy-lqr pumps at the input bound; the task gives none"
    up = dict(plant.equilibria())["up"][0]
    # the LQR is weighted by Bryson's rule, not by the cost: only the upright equilibrium is checked
    return _lqr_check(plant, sim, _upright_task(task, up), {"q": 1.0, "r": 1.0})


def _upright_task(task, up):
    import dataclasses

    return dataclasses.replace(task, target=np.asarray(up, float))


def _energy(plant, sim, task, rng, *, k_energy, k_base, k_base_velocity, catch_angle, release_angle, kick, q, r):
    from .energy import EnergySwingUp

    base, base_velocity, angle = _pendulum_indices(plant)
    up = dict(plant.equilibria())["up"][0]
    u_max = float(np.min(np.abs(task.constraints.u_high)))
    if q is None:  # Bryson's rule: 0.3 (m or rad) on positions and angles, 1 per second on velocities
        vel = {v for _, v in plant.states.velocity_pairs()}
        q = [1.0 if i in vel else 1 / 0.3**2 for i in range(plant.nx)]
    if r is None:  # ... and half the input bound
        r = 1 / (0.5 * u_max) ** 2
    lqr = _lqr(plant, sim, _upright_task(task, up), rng, q=q, r=r, q_floor=1e-6, design_scheme="rk4",
               design_substeps=4)
    return EnergySwingUp(plant, lqr, base=base, base_velocity=base_velocity, angle=angle,
                         u_max=u_max, k_energy=k_energy, k_base=k_base,
                         k_base_velocity=k_base_velocity, catch_angle=catch_angle, release_angle=release_angle,
                         kick=kick)
