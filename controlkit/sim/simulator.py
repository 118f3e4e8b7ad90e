"""Simulator: a plant, a discretisation, input effects and a measurement model, stepped in numpy."""

from __future__ import annotations

import contextlib
import io
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.contracts import PlantSimulator
from ..core.errors import DivergenceError, SolverError, as_array, check_nonnegative
from ..core.measurement import MeasurementModel
from ..core.plant import DiscretizationSpec, SymbolicPlant

__all__ = ["Simulator"]


class Simulator(PlantSimulator):
    """Steps a `SymbolicPlant` with a fixed discretisation (built once, reused).

    Args:
        plant: The plant.
        spec: How to discretise (`DiscretizationSpec`), or a control period ``dt`` [s] for RK4.
        measurement: Which states are measured and with what noise; default: all, noise-free.
        action_noise_std: Std of Gaussian noise added to the applied input on every step
            (the Quanser cart-pole simulator adds 1e-6 V); 0 disables it. Needs an ``rng``.
        **spec_kwargs: Passed to `DiscretizationSpec` when ``spec`` is a number.
    """

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec | float, *,
                 measurement: MeasurementModel | None = None, action_noise_std: float = 0.0,
                 **spec_kwargs: Any) -> None:
        if not isinstance(spec, DiscretizationSpec):
            spec = DiscretizationSpec(dt=spec, **spec_kwargs)
        self.plant = plant
        self.spec = spec
        self.measurement = measurement or MeasurementModel(plant.states)
        self.action_noise_std = check_nonnegative("action_noise_std", action_noise_std)
        self._F = plant.discretize(spec)
        #: CVODES can fail (step-size underflow, too many steps) and return the old state or raise
        #: with a long dump: every adaptive step is checked and a failure raises `SolverError`.
        self._adaptive = spec.scheme == "cvodes"
        self._ode = plant.ode() if self._adaptive else None

    def _adaptive_step(self, x: np.ndarray, u: np.ndarray, k: int | None = None) -> np.ndarray:
        msg = io.StringIO()
        with contextlib.redirect_stderr(msg):
            try:
                xn = np.asarray(self._F(x, u)).ravel()
            except RuntimeError as exc:
                raise self._failure(x, u, k, _first_solver_line(str(exc))) from None
        text = msg.getvalue()
        stuck = np.array_equal(xn, x) and np.any(np.asarray(self._ode(x, u)).ravel() != 0)
        if "Illegal value" in text or stuck:
            raise self._failure(x, u, k, text.strip().splitlines()[-1] if text.strip() else
                                "the integrator returned the initial state without taking a step")
        return xn

    def _failure(self, x: np.ndarray, u: np.ndarray, k: int | None, why: str) -> SolverError:
        at = "" if k is None else f" at step {k} (t = {k * self.dt:.6g} s)"
        return SolverError(f"{type(self.plant).__name__}: CVODES failed{at} from x={x.tolist()} with u={u.tolist()}: "
                           f"{why}; check the inputs' magnitude (bounds {self.plant.inputs.low.tolist()}, "
                           f"{self.plant.inputs.high.tolist()})")

    @classmethod
    def reference(cls, plant: SymbolicPlant, *, dt: float | None = None, **kwargs: Any) -> Simulator:
        """The plant's reference simulator (its own scheme, sub-steps and input map)."""
        spec = plant.reference()
        if dt is not None:
            spec = DiscretizationSpec(dt=dt, scheme=spec.scheme, substeps=spec.substeps,
                                      input_map=spec.input_map, input_map_name=spec.input_map_name,
                                      abstol=spec.abstol, reltol=spec.reltol)
        return cls(plant, spec, **kwargs)

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self.spec.dt

    def step(self, x: ArrayLike, u: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """x_next (nx,) from x (nx,) and a held input u (nu,).

        Raises:
            DivergenceError: the next state is not finite.
        """
        x = self.plant.check_state(x)
        u = self.plant.check_input(u)
        if self.action_noise_std > 0:
            if rng is None:
                raise ValueError("action_noise_std > 0 needs an rng (np.random.Generator)")
            u = u + self.action_noise_std * rng.standard_normal(self.plant.nu)
        xn = np.asarray(self._F(x, u)).ravel() if not self._adaptive else self._adaptive_step(x, u)
        if not np.all(np.isfinite(xn)):
            raise DivergenceError(
                f"{type(self.plant).__name__} diverged: step from x={x.tolist()} with u={u.tolist()} "
                f"gave {xn.tolist()} ({self.spec.scheme}, dt={self.dt}, substeps={self.spec.substeps}); "
                "try a smaller dt, more substeps or the cvodes scheme"
            )
        return xn

    def measure(self, x: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Measurement y (ny,) of state x."""
        return self.measurement.measure(x, rng)

    def simulate(self, x0: ArrayLike, U: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Open-loop states (T+1, nx) from x0 under inputs U (T, nu), zero-order hold."""
        x0 = self.plant.check_state(x0, "x0")
        U = as_array("U", U, (None, self.plant.nu), what=f"(T, nu) with inputs {self.plant.input_names}")
        if self.action_noise_std == 0 and U.shape[0] > 0 and self._adaptive:
            # all steps in one call; a failure anywhere is replayed step by step to name its step
            msg = io.StringIO()
            with contextlib.redirect_stderr(msg):
                try:
                    X = np.vstack([x0, np.asarray(self._F.mapaccum(U.shape[0])(x0, U.T)).T])
                except RuntimeError:
                    X = None
            stuck = [] if X is None else [k for k in np.flatnonzero(np.all(X[1:] == X[:-1], axis=1))
                                          if np.any(np.asarray(self._ode(X[k], U[k])).ravel() != 0)]
            if X is not None and not stuck and "Illegal value" not in msg.getvalue():
                if not np.all(np.isfinite(X)):
                    k = int(np.argmax(~np.all(np.isfinite(X), axis=1)))
                    raise DivergenceError(f"{type(self.plant).__name__} diverged at step {k} "
                                          f"(t = {k * self.dt:.6g} s); try a smaller dt")
                return X
            X = np.empty((U.shape[0] + 1, self.plant.nx))
            X[0] = x0
            for k in range(U.shape[0]):
                X[k + 1] = self._adaptive_step(X[k], U[k], k)
            raise SolverError(f"{type(self.plant).__name__}: CVODES failed in a run of {U.shape[0]} steps, "
                              "but not when stepped one by one")  # pragma: no cover - not seen
        if self.action_noise_std == 0 and U.shape[0] > 0:
            X = np.asarray(self._F.mapaccum(U.shape[0])(x0, U.T)).T
            X = np.vstack([x0, X])
            if not np.all(np.isfinite(X)):
                k = int(np.argmax(~np.all(np.isfinite(X), axis=1)))
                raise DivergenceError(f"{type(self.plant).__name__} diverged at step {k} "
                                      f"(t = {k * self.dt:.6g} s); try a smaller dt or more substeps")
            return X
        X = np.empty((U.shape[0] + 1, self.plant.nx))
        X[0] = x0
        for k in range(U.shape[0]):
            X[k + 1] = self.step(X[k], U[k], rng)
        return X


def _first_solver_line(text: str) -> str:
    """The informative part of a CasADi integrator error (the rest is call sites and a dump of inputs)."""
    import re

    m = re.search(r'returned "([A-Z_]+)"', text)
    if m:
        return f"CVode returned {m.group(1)}"
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith(("Error in Function", "Input ", "Function ", ".../")):
            return line
    return "integration failed"
