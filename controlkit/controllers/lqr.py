"""Discrete LQR on the plant's discretised linearisation (python-control)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.errors import SolverError, as_array
from ..core.plant import DiscretizationSpec, SymbolicPlant
from .kind import ControllerKind

__all__ = ["KIND", "LQR", "cost_weights", "lqr_for_task"]


class LQR:
    r"""State feedback :math:`u = u_{eq} - K\,(x - x_{eq})` with angle errors wrapped to (-π, π].

    Args:
        K: Gain (nu, nx).
        x_eq: Operating state (nx,).
        u_eq: Operating input (nu,).
        angle_indices: States whose error is wrapped.
        u_low: Optional lower input bound (nu,).
        u_high: Optional upper input bound (nu,).
    """

    def __init__(self, K: ArrayLike, x_eq: ArrayLike, u_eq: ArrayLike, *,
                 angle_indices: Sequence[int] = (), u_low: ArrayLike | None = None,
                 u_high: ArrayLike | None = None) -> None:
        self.K = np.atleast_2d(np.asarray(K, dtype=np.float64))
        nu, nx = self.K.shape
        self.x_eq = as_array("x_eq", x_eq, (nx,))
        self.u_eq = as_array("u_eq", u_eq, (nu,))
        self.angle_indices = tuple(angle_indices)
        self.u_low = None if u_low is None else np.asarray(u_low, float)
        self.u_high = None if u_high is None else np.asarray(u_high, float)

    @classmethod
    def from_plant(cls, plant: SymbolicPlant, x_eq: ArrayLike, u_eq: ArrayLike, Q: ArrayLike,
                   R: ArrayLike, spec: DiscretizationSpec | float, *, clip: bool = True) -> LQR:
        """Design by ``control.dlqr`` on (Ad, Bd) of the discrete map ``spec`` at (x_eq, u_eq).

        Raises:
            ShapeError: Q is not (nx, nx) or R not (nu, nu).
            SolverError: the Riccati equation has no stabilising solution (names the reason).
        """
        import control  # lazily: python-control imports matplotlib at import time

        Q = as_array("Q", Q, (plant.nx, plant.nx), what=f"(nx, nx) for the states {list(plant.state_names)}")
        R = as_array("R", R, (plant.nu, plant.nu), what=f"(nu, nu) for the inputs {list(plant.input_names)}")
        Ad, Bd = plant.linearize_discrete(x_eq, u_eq, spec)
        try:
            K, _, E = control.dlqr(Ad, Bd, Q, R)
        except Exception as exc:  # slycot / scipy raise various types
            raise SolverError(f"dlqr failed for {type(plant).__name__} at x_eq={np.asarray(x_eq, float).tolist()}: "
                              f"{exc or type(exc).__name__} (is every unstable or marginal mode weighted in Q?)"
                              ) from exc
        ctrl = cls(K, x_eq, u_eq, angle_indices=plant.states.angles,
                   u_low=plant.inputs.low if clip else None, u_high=plant.inputs.high if clip else None)
        ctrl.closed_loop_poles = np.asarray(E)
        return ctrl

    def reset(self, *, seed: int | None = None) -> None:
        """Stateless."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input (nu,) for the state estimate (nx,)."""
        e = np.asarray(x_hat, dtype=np.float64) - self.x_eq
        for i in self.angle_indices:
            e[i] = np.arctan2(np.sin(e[i]), np.cos(e[i]))
        u = self.u_eq - self.K @ e
        if self.u_low is not None:
            u = np.clip(u, self.u_low, self.u_high)
        return u


# ---------------------------------------------------------------------------------------- the lqr kind
def equilibrium_at_target(plant: Any, task: Any) -> tuple[str, np.ndarray, np.ndarray] | None:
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


def lqr_check(plant, sim, task, s) -> str | None:
    if not isinstance(plant, SymbolicPlant):
        return f"lqr needs a CasADi plant to linearise; {type(plant).__name__} is not one"
    if equilibrium_at_target(plant, task) is None:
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


def lqr_for_task(plant, sim, task, rng, *, q, r, q_floor, design_scheme, design_substeps):
    """The ``lqr`` kind's controller: LQR at the target equilibrium, weights from the task's cost."""
    _, x_eq, u_eq = equilibrium_at_target(plant, task)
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


#: The ``lqr`` kind: discrete LQR at the target equilibrium, Q and R the task cost's Hessians there.
KIND = ControllerKind("lqr", lqr_for_task, {"q": None, "r": None, "q_floor": 1e-6, "design_scheme": "rk4",
                                           "design_substeps": 4}, lqr_check,
                      description="discrete LQR at the target equilibrium, weights from the task cost's Hessian")
