"""The symbolic plant contract: continuous-time CasADi physics, written once.

A subclass declares its signals and a parameter dataclass, and writes ``xdot(x, u)`` with CasADi
operations. Everything else (named functions, discretisation with several schemes, Jacobians and
linearisation, batched evaluation, energy) is provided here, once.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import (
    ConfigError,
    ShapeError,
    as_array,
    as_vector,
    check_int,
    check_positive,
    unknown_name,
)
from .signals import SignalSpec

__all__ = ["SCHEMES", "DiscretizationSpec", "Params", "PlantSignals", "SymbolicPlant"]

Scheme = Literal["rk4", "cvodes", "semi-implicit-euler", "euler"]
SCHEMES: tuple[str, ...] = ("rk4", "cvodes", "semi-implicit-euler", "euler")
#: Most sub-steps per control step (each one costs an evaluation at every step).
MAX_SUBSTEPS = 100_000
#: Up to this many sub-steps are unrolled into one expression; more are one sub-step folded n times.
UNROLL_LIMIT = 64

#: An input map ``(x, u) -> u_applied`` written in CasADi (limiters, clipping, dead zones).
InputMap = Callable[[ca.SX, ca.SX], ca.SX]


@dataclass(frozen=True, kw_only=True)
class Params:
    """Base of the frozen physical-parameter dataclasses.

    Subclasses list their fields with SI units in comments and put derived quantities in
    properties. ``_positive`` and ``_nonnegative`` name the fields that are checked.
    """

    _positive: ClassVar[tuple[str, ...]] = ()
    _nonnegative: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise ConfigError(
                    f"{type(self).__name__}.{f.name} must be a number, got {type(v).__name__} {v!r}"
                )
            if not np.isfinite(v):
                raise ConfigError(f"{type(self).__name__}.{f.name} must be finite, got {v!r}")
        for name in self._positive:
            if getattr(self, name) <= 0:
                raise ConfigError(
                    f"{type(self).__name__}.{name} must be > 0, got {getattr(self, name)!r}"
                )
        for name in self._nonnegative:
            if getattr(self, name) < 0:
                raise ConfigError(
                    f"{type(self).__name__}.{name} must be >= 0, got {getattr(self, name)!r}"
                )

    def to_dict(self) -> dict[str, float]:
        """Field values (not derived properties)."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def replace(self, **changes: float) -> Params:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise unknown_name(
                f"{type(self).__name__} field", sorted(unknown)[0], [f.name for f in dataclasses.fields(self)]
            )
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True, kw_only=True)
class DiscretizationSpec:
    """How to turn the continuous plant into a discrete map over one control period.

    Attributes:
        dt: Control period [s].
        scheme: ``"rk4"`` (classic Runge-Kutta, ``substeps`` per period), ``"cvodes"``
            (CasADi's adaptive BDF integrator over the period with the input held),
            ``"semi-implicit-euler"`` (velocities first, then positions with the new velocities,
            other states forward Euler; the scheme of the Quanser simulators) or ``"euler"``.
        substeps: Fixed-step sub-steps per period (ignored by ``cvodes``).
        input_map: Optional CasADi map ``(x, u) -> u_applied`` evaluated on every sub-step
            (e.g. the Qube's action limiter); for ``cvodes`` it is applied inside the ODE.
        abstol: ``cvodes`` absolute tolerance.
        reltol: ``cvodes`` relative tolerance.
    """

    dt: float
    scheme: Scheme = "rk4"
    substeps: int = 1
    input_map: InputMap | None = field(default=None, compare=False)
    input_map_name: str = ""
    abstol: float = 1e-10
    reltol: float = 1e-10

    def __post_init__(self) -> None:
        check_positive("dt", self.dt)
        if self.scheme not in SCHEMES:
            raise unknown_name("integration scheme", self.scheme, SCHEMES)
        check_int("substeps", self.substeps, low=1)
        if self.substeps > MAX_SUBSTEPS:
            raise ConfigError(f"substeps must be <= {MAX_SUBSTEPS}, got {self.substeps}; use a smaller dt or the "
                              "adaptive cvodes scheme")
        check_positive("abstol", self.abstol)
        check_positive("reltol", self.reltol)

    @property
    def key(self) -> tuple[Any, ...]:
        """Cache key."""
        return (self.dt, self.scheme, self.substeps, self.input_map_name if self.input_map else "",
                self.abstol, self.reltol)


class PlantSignals:
    """Sizes, names and argument checks derived from ``states`` / ``inputs`` (shared by every plant kind)."""

    states: SignalSpec
    inputs: SignalSpec
    #: How inputs are called in error messages ("inputs", "actuators", ...).
    input_kind: ClassVar[str] = "inputs"

    #: Appended to ``name`` in CasADi function names, to tell variants apart (``"_consistent"``).
    casadi_suffix: str = ""

    @property
    def _fname(self) -> str:
        """``name`` + ``casadi_suffix`` as a valid CasADi function name (``-`` becomes ``_``)."""
        return (self.name + self.casadi_suffix).replace("-", "_").replace("/", "_")

    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @property
    def state_names(self) -> tuple[str, ...]:
        """State names in order."""
        return self.states.names

    @property
    def input_names(self) -> tuple[str, ...]:
        """Input names in order."""
        return self.inputs.names

    def check_state(self, x: ArrayLike, name: str = "x") -> NDArray[np.float64]:
        """Validate one state vector, shape (nx,)."""
        return as_vector(name, x, self.nx, what=f"for {type(self).__name__} with states {self.state_names}")

    def check_input(self, u: ArrayLike, name: str = "u") -> NDArray[np.float64]:
        """Validate one input vector, shape (nu,)."""
        return as_vector(name, u, self.nu,
                         what=f"for {type(self).__name__} with {self.input_kind} {self.input_names}")

    def complete_state(self, x0: ArrayLike) -> NDArray[np.float64]:
        """Turn a user-given initial state into a full state (plants with hidden states override)."""
        return self.check_state(x0, "x0")


class SymbolicPlant(PlantSignals, abc.ABC):
    """Base class of plants whose physics is a CasADi expression ``xdot = f(x, u)``.

    Subclasses set the class attributes ``name``, ``states``, ``inputs``, ``params_type`` and
    implement `xdot`; they may implement `energy_expr`, `equilibria` and `reference`.

    Args:
        params: Physical parameters (an instance of ``params_type``); defaults to the nominal ones.
    """

    name: ClassVar[str] = "plant"
    states: ClassVar[SignalSpec]
    inputs: ClassVar[SignalSpec]
    params_type: ClassVar[type[Params]]
    variants: ClassVar[Mapping[str, Callable[[], Params]]] = {}

    def __init__(self, params: Params | None = None) -> None:
        if params is None:
            params = self.params_type()
        if not isinstance(params, self.params_type):
            raise TypeError(
                f"params must be a {self.params_type.__name__}, got {type(params).__name__}"
            )
        self.params = params
        self._cache: dict[Any, ca.Function] = {}

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def from_variant(cls, variant: str | None = None, **param_changes: float) -> SymbolicPlant:
        """Build the plant for a named parameter variant (e.g. ``"long"``), or the default."""
        if variant is None:
            params = cls.params_type()
        elif variant in cls.variants:
            params = cls.variants[variant]()
        else:
            raise unknown_name(f"{cls.__name__} variant", variant, list(cls.variants) or ["(none)"])
        if param_changes:
            params = params.replace(**param_changes)
        return cls(params)

    # ------------------------------------------------------------------ what subclasses write
    @abc.abstractmethod
    def xdot(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Continuous-time dynamics dx/dt = f(x, u) with CasADi operations only.

        Called once per derived function (ode, discretisations, Jacobians), with symbolic
        ``x`` of shape (nx, 1) and ``u`` of shape (nu, 1).
        """

    def energy_expr(self, x: ca.SX) -> ca.SX | None:
        """Total mechanical energy E(x) [J], or ``None`` if the plant does not define one."""
        return None

    def equilibria(self) -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
        """Named equilibria ``{name: (x_eq, u_eq)}`` with f(x_eq, u_eq) = 0."""
        return {}

    def reference(self) -> DiscretizationSpec:
        """The discretisation that reproduces this plant's reference simulator."""
        raise NotImplementedError(f"{type(self).__name__} declares no reference simulator")

    # ------------------------------------------------------------------ symbolic functions
    def _sym(self) -> tuple[ca.SX, ca.SX]:
        return ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)

    def ode(self) -> ca.Function:
        """The continuous dynamics as a named CasADi function (inputs ``x``, ``u``; output ``xdot``)."""
        if "ode" not in self._cache:
            x, u = self._sym()
            f = self.xdot(x, u)
            if f.shape != (self.nx, 1):
                raise ShapeError(f"{type(self).__name__}.xdot returned shape {f.shape}, expected ({self.nx}, 1)")
            self._cache["ode"] = ca.Function(f"{self._fname}_ode", [x, u], [f], ["x", "u"], ["xdot"])
        return self._cache["ode"]

    def jacobians(self) -> ca.Function:
        """Named function ``(A, B) = jac(x, u)`` with A = ∂f/∂x (nx, nx), B = ∂f/∂u (nx, nu)."""
        if "jac" not in self._cache:
            x, u = self._sym()
            f = self.xdot(x, u)
            self._cache["jac"] = ca.Function(
                f"{self._fname}_jac", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)],
                ["x", "u"], ["A", "B"],
            )
        return self._cache["jac"]

    def energy_function(self) -> ca.Function:
        """Named function ``E = energy(x)``; raises if the plant defines no energy."""
        if "energy" not in self._cache:
            x, _ = self._sym()
            e = self.energy_expr(x)
            if e is None:
                raise NotImplementedError(f"{type(self).__name__} defines no mechanical energy")
            self._cache["energy"] = ca.Function(f"{self._fname}_energy", [x], [e], ["x"], ["E"])
        return self._cache["energy"]

    def discretize(
        self,
        dt: float | DiscretizationSpec,
        *,
        scheme: Scheme = "rk4",
        substeps: int = 1,
        input_map: InputMap | None = None,
        input_map_name: str = "input_map",
        abstol: float = 1e-10,
        reltol: float = 1e-10,
    ) -> ca.Function:
        """Discrete map ``x_next = F(x, u)`` over one period with the input held (ZOH).

        Args:
            dt: Control period [s] (> 0), or a complete `DiscretizationSpec`.
            scheme: One of `SCHEMES`.
            substeps: Fixed-step sub-steps per period, >= 1.
            input_map: CasADi map ``(x, u) -> u_applied`` applied on every sub-step.
            input_map_name: Name of the input map, part of the cache key.
            abstol: Absolute tolerance of ``cvodes``.
            reltol: Relative tolerance of ``cvodes``.

        Returns:
            A CasADi function with inputs ``x`` (nx,), ``u`` (nu,) and output ``x_next`` (nx,).
            Built once per setting and cached on the plant.
        """
        spec = dt if isinstance(dt, DiscretizationSpec) else DiscretizationSpec(
            dt=dt, scheme=scheme, substeps=substeps, input_map=input_map,
            input_map_name=input_map_name if input_map is not None else "",
            abstol=abstol, reltol=reltol,
        )
        key = ("disc", *spec.key)
        if key not in self._cache:
            self._cache[key] = self._build_discrete(spec)
        return self._cache[key]

    def _build_discrete(self, spec: DiscretizationSpec) -> ca.Function:
        x, u = self._sym()
        imap = spec.input_map

        def applied(xk: ca.SX) -> ca.SX:
            return imap(xk, u) if imap is not None else u

        name = f"{self._fname}_{spec.scheme.replace('-', '_')}"
        if spec.scheme == "cvodes":
            f = self.xdot(x, applied(x))
            opts = {"abstol": spec.abstol, "reltol": spec.reltol, "max_num_steps": 100000}
            integ = ca.integrator(f"{name}_integrator", "cvodes", {"x": x, "p": u, "ode": f}, 0.0, spec.dt, opts)
            xs, us = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu)
            xn = integ(x0=xs, p=us)["xf"]
            return ca.Function(name, [xs, us], [xn], ["x", "u"], ["x_next"])

        h = spec.dt / spec.substeps
        ode = self.ode()
        xk = x
        pairs = self.states.velocity_pairs()
        vel_idx = [v for _, v in pairs]
        pos_idx = [p for p, _ in pairs]
        paired = set(vel_idx) | set(pos_idx)
        others = [i for i in range(self.nx) if i not in paired]
        if spec.scheme == "semi-implicit-euler" and not pairs:
            raise ConfigError(
                f"semi-implicit-euler needs velocity states declared with derivative_of; "
                f"{type(self).__name__} declares none"
            )
        n_unrolled = spec.substeps
        if spec.substeps > UNROLL_LIMIT:  # one sub-step folded n times: constant graph size, same arithmetic
            n_unrolled = 1
        for _ in range(n_unrolled):
            uk = applied(xk)
            if spec.scheme == "rk4":
                k1 = ode(xk, uk)
                k2 = ode(xk + h / 2 * k1, uk)
                k3 = ode(xk + h / 2 * k2, uk)
                k4 = ode(xk + h * k3, uk)
                xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            elif spec.scheme == "euler":
                xk = xk + h * ode(xk, uk)
            else:  # semi-implicit Euler: all derivatives from the pre-step state
                fk = ode(xk, uk)
                new = [None] * self.nx
                for _, v in pairs:
                    new[v] = xk[v] + h * fk[v]
                for p, v in pairs:
                    new[p] = xk[p] + h * new[v]
                for i in others:
                    new[i] = xk[i] + h * fk[i]
                xk = ca.vertcat(*new)
        if n_unrolled != spec.substeps:
            one = ca.Function(f"{name}_substep", [x, u], [xk])
            xs, us = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu)
            xn = one.fold(spec.substeps)(xs, ca.repmat(us, 1, spec.substeps))
            return ca.Function(name, [xs, us], [xn], ["x", "u"], ["x_next"])
        return ca.Function(name, [x, u], [xk], ["x", "u"], ["x_next"])

    def discrete_jacobians(self, spec: DiscretizationSpec) -> ca.Function:
        """Named function ``(Ad, Bd) = jac(x, u)`` of the discrete map given by ``spec``."""
        key = ("djac", *spec.key)
        if key not in self._cache:
            F = self.discretize(spec)
            xs, us = ca.MX.sym("x", self.nx), ca.MX.sym("u", self.nu)
            xn = F(xs, us)
            self._cache[key] = ca.Function(
                f"{F.name()}_jac", [xs, us], [ca.jacobian(xn, xs), ca.jacobian(xn, us)],
                ["x", "u"], ["Ad", "Bd"],
            )
        return self._cache[key]

    # ------------------------------------------------------------------ numeric conveniences
    def f(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """Evaluate xdot at one point: x (nx,), u (nu,) -> (nx,)."""
        return np.asarray(self.ode()(self.check_state(x), self.check_input(u))).ravel()

    def f_batch(self, X: ArrayLike, U: ArrayLike) -> NDArray[np.float64]:
        """Evaluate xdot on a batch: X (N, nx), U (N, nu) -> (N, nx), through CasADi ``map``."""
        X = as_array("X", X, (None, self.nx))
        U = as_array("U", U, (X.shape[0], self.nu))
        F = self.ode().map(X.shape[0])
        return np.asarray(F(X.T, U.T)).T.reshape(X.shape)

    def step(self, x: ArrayLike, u: ArrayLike, spec: DiscretizationSpec | float, **kwargs: Any) -> NDArray[np.float64]:
        """One discrete step: x (nx,), u (nu,) -> x_next (nx,)."""
        F = self.discretize(spec, **kwargs)
        return np.asarray(F(self.check_state(x), self.check_input(u))).ravel()

    def step_batch(
        self, X: ArrayLike, U: ArrayLike, spec: DiscretizationSpec | float, **kwargs: Any
    ) -> NDArray[np.float64]:
        """One discrete step for a batch: X (N, nx), U (N, nu) -> (N, nx), through ``map``."""
        X = as_array("X", X, (None, self.nx))
        U = as_array("U", U, (X.shape[0], self.nu))
        F = self.discretize(spec, **kwargs).map(X.shape[0])
        return np.asarray(F(X.T, U.T)).T.reshape(X.shape)

    def linearize_discrete_batch(
        self, X: ArrayLike, U: ArrayLike, spec: DiscretizationSpec
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The discrete map and its Jacobians at N points, through ``map``.

        X (N, nx), U (N, nu) -> x⁺ (N, nx), Ad (N, nx, nx), Bd (N, nx, nu) of `discretize` and
        `discrete_jacobians`.
        """
        X = as_array("X", X, (None, self.nx), finite=False)
        U = as_array("U", U, (X.shape[0], self.nu), finite=False)
        N, nx = X.shape
        xn = np.asarray(self.discretize(spec).map(N)(X.T, U.T)).T
        Ad, Bd = self.discrete_jacobians(spec).map(N)(X.T, U.T)
        return (xn, np.asarray(Ad).reshape(nx, N, nx).transpose(1, 0, 2),
                np.asarray(Bd).reshape(nx, N, self.nu).transpose(1, 0, 2))

    def linearize(self, x: ArrayLike, u: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Continuous-time A (nx, nx), B (nx, nu) at (x, u), from exact CasADi Jacobians."""
        A, B = self.jacobians()(self.check_state(x), self.check_input(u))
        return np.asarray(A), np.asarray(B)

    def linearize_discrete(
        self, x: ArrayLike, u: ArrayLike, spec: DiscretizationSpec | float, **kwargs: Any
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Discrete-time Ad (nx, nx), Bd (nx, nu) of the map ``spec`` at (x, u)."""
        if not isinstance(spec, DiscretizationSpec):
            spec = DiscretizationSpec(dt=spec, **kwargs)
        Ad, Bd = self.discrete_jacobians(spec)(self.check_state(x), self.check_input(u))
        return np.asarray(Ad), np.asarray(Bd)

    def energy(self, x: ArrayLike) -> NDArray[np.float64] | float:
        """Mechanical energy [J] of one state (nx,) -> float, or of a batch (N, nx) -> (N,)."""
        arr = np.asarray(x, dtype=np.float64)
        E = self.energy_function()
        if arr.ndim == 1:
            return float(E(self.check_state(arr)))
        arr = as_array("x", arr, (None, self.nx))
        return np.asarray(E.map(arr.shape[0])(arr.T)).ravel()

    def describe(self) -> dict[str, Any]:
        """JSON-ready description: states, inputs, parameters, equilibria, reference scheme."""
        d: dict[str, Any] = {
            "plant": self.name,
            "class": type(self).__name__,
            "states": [s.to_dict() for s in self.states],
            "inputs": [s.to_dict(with_angle=False) for s in self.inputs],
            "params": self.params.to_dict(),
            "variants": list(self.variants),
            "equilibria": {k: {"x": v[0].tolist(), "u": v[1].tolist()} for k, v in self.equilibria().items()},
        }
        try:
            ref = self.reference()
            d["reference"] = {"dt": ref.dt, "scheme": ref.scheme, "substeps": ref.substeps,
                              "input_map": ref.input_map_name or None}
        except NotImplementedError:
            pass
        return d

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.params!r})"
