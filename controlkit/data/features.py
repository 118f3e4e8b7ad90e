"""Model inputs and targets derived from the plant's declared signals (no index literals).

Features and targets work on numpy arrays and on torch tensors alike (the same slicing, with
``sin``/``cos`` taken from the array's own library), so the particle code uses them unchanged.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np

from ..core.errors import ConfigError, check_positive
from ..core.signals import SignalSpec

__all__ = ["AngleFeatures", "DeltaTarget", "NextStateTarget", "Target", "VelocityTarget"]


def _lib(a: Any):
    if isinstance(a, np.ndarray):
        return np
    import torch

    return torch


def _cat(lib, parts):
    return np.concatenate(parts, axis=-1) if lib is np else lib.cat(parts, dim=-1)


class AngleFeatures:
    """x, u -> [non-angle states, cos θ, sin θ for each angle, inputs]  (..., d).

    Args:
        states: The plant's state signals (angles flagged ``is_angle``).
        nu: Number of inputs.
        drop: States left out of the features, e.g. ``("p",)`` for a cart position the dynamics
            do not depend on (a translation-invariant plant); left in, a GP must extrapolate in
            it whenever a new trajectory visits new positions.
    """

    def __init__(self, states: SignalSpec, nu: int, drop: tuple[str, ...] = ()) -> None:
        self.states, self.nu = states, int(nu)
        self.drop = tuple(drop)
        dropped = set(states.indices(self.drop))
        self.angle_idx = [i for i in states.angles if i not in dropped]
        self.plain_idx = [i for i in range(len(states)) if i not in states.angles and i not in dropped]
        self.names = ([states.names[i] for i in self.plain_idx]
                      + [f"{f}_{states.names[i]}" for i in self.angle_idx for f in ("cos", "sin")]
                      + [f"u{j}" for j in range(self.nu)])

    @property
    def dim(self) -> int:
        """Feature dimension d."""
        return len(self.plain_idx) + 2 * len(self.angle_idx) + self.nu

    def __call__(self, x: Any, u: Any) -> Any:
        """Features (..., d) of states (..., nx) and inputs (..., nu)."""
        return _cat(_lib(x), [self.state_features(x), u])

    def state_features(self, x: Any) -> Any:
        """State part of the features (..., d - nu): non-angle states, then cos/sin of each angle."""
        lib = _lib(x)
        parts = [x[..., self.plain_idx]]
        for i in self.angle_idx:
            parts += [lib.cos(x[..., i : i + 1]), lib.sin(x[..., i : i + 1])]
        return _cat(lib, parts)

    def reflection(self) -> list[float]:
        """Signs (d,) of the features under the mirror map x -> -x, u -> -u.

        Non-angle states and inputs change sign, and so does sin θ; cos θ does not. For a plant whose
        angles are measured from a vertical (cart-pole, Furuta pendulum) this is its left-right mirror.
        """
        return [-1.0] * len(self.plain_idx) + [1.0, -1.0] * len(self.angle_idx) + [-1.0] * self.nu

    @property
    def state_dim(self) -> int:
        """Dimension of `state_features`."""
        return self.dim - self.nu

    def to_config(self) -> dict[str, Any]:
        """JSON description."""
        return {"kind": "angle_features", "nu": self.nu, "drop": list(self.drop)}


class Target(abc.ABC):
    """What the model learns, and how a prediction of it becomes the next state."""

    kind: str = ""

    def __init__(self, states: SignalSpec) -> None:
        self.states = states
        self.nx = len(states)

    @property
    @abc.abstractmethod
    def n_outputs(self) -> int:
        """Number of learned outputs (one GP each)."""

    @abc.abstractmethod
    def targets(self, x: Any, x_next: Any) -> Any:
        """Training targets (..., n_outputs) from states and next states (..., nx)."""

    @abc.abstractmethod
    def assemble(self, x: Any, y: Any) -> Any:
        """Next state (..., nx) from the state (..., nx) and an output value y (..., n_outputs)."""

    @abc.abstractmethod
    def assemble_var(self, var: Any) -> Any:
        """Next-state variances (..., nx) from output variances (..., n_outputs) (diagonal)."""

    def to_config(self) -> dict[str, Any]:
        """JSON description."""
        return {"kind": self.kind}


class VelocityTarget(Target):
    """MC-PILCO's speed-integration structure: one output per velocity, learning Δv over dt.

    Velocities: v⁺ = v + Δv. Positions: q⁺ = q + dt (v + v⁺)/2 (trapezoid rule). Every state
    must be a position with a declared velocity (``derivative_of``) or that velocity, or be named
    in ``delta``: a state without a velocity (the Ball Balancer's hidden plate angles) learnt as
    Δx = x⁺ - x, an output of its own.

    Args:
        states: The plant's state signals.
        dt: Sampling time [s].
        delta: Names of the states learnt as Δx.

    Attributes:
        pos_idx: Positions integrated from their velocities.
        vel_idx: The states of the outputs: the velocities (in ``pos_idx`` order), then the ``delta`` states.
    """

    kind = "velocity"

    def __init__(self, states: SignalSpec, dt: float, *, delta: tuple[str, ...] = ()) -> None:
        super().__init__(states)
        self.dt = check_positive("dt", dt)
        pairs = states.velocity_pairs()
        covered = {i for pv in pairs for i in pv}
        unknown = [n for n in delta if n not in states.names]
        if unknown:
            raise ConfigError(f"delta names states the plant does not have: {unknown}; states: {list(states.names)}")
        self.delta = tuple(delta)
        paired = [n for n in self.delta if states.names.index(n) in covered]
        if paired:
            raise ConfigError(f"delta states {paired} have a velocity pair: they are integrated from it")
        missing = [states.names[i] for i in range(len(states)) if i not in covered and states.names[i] not in delta]
        if missing:
            raise ConfigError(f"the speed-integration target needs every state to be a position with a "
                              f"velocity or a velocity; {missing} are neither (name them in delta= to learn "
                              f"their change, or use DeltaTarget)")
        self.pos_idx = [p for p, _ in pairs]
        self.vel_idx = [v for _, v in pairs] + [i for i in range(len(states)) if states.names[i] in self.delta]
        self._n_pairs = len(pairs)

    @property
    def n_outputs(self) -> int:
        """One output per velocity and per ``delta`` state."""
        return len(self.vel_idx)

    def targets(self, x, x_next):
        """Δv and the ``delta`` states' Δx (..., n_outputs)."""
        return x_next[..., self.vel_idx] - x[..., self.vel_idx]

    def assemble(self, x, y):
        """Velocity update, trapezoidal position update, x + Δx for the ``delta`` states.

        Linear in (x, y): x⁺ = x A + y B with v⁺ = v + y and q⁺ = q + dt v + (dt/2) y, written as two
        small matrix products (a few ops on the particle hot path instead of gathers and a concat).
        """
        A, B = self.maps(x)
        return x @ A + y @ B

    def maps(self, x):
        """``(A, B)`` of the linear assembly x⁺ = x A + y B, in ``x``'s library, dtype and device (cached)."""
        lib = _lib(x)
        key = (lib.__name__, getattr(x, "dtype", None), getattr(x, "device", None))
        cache = self.__dict__.setdefault("_map_cache", {})
        if key not in cache:
            A = np.eye(self.nx)
            B = np.zeros((self.n_outputs, self.nx))
            for j, (q, v) in enumerate(zip(self.pos_idx, self.vel_idx)):
                A[v, q] = self.dt
                B[j, v] = 1.0
                B[j, q] = self.dt / 2
            for j in range(self._n_pairs, self.n_outputs):
                B[j, self.vel_idx[j]] = 1.0
            if lib is not np:
                A, B = (lib.as_tensor(M, dtype=x.dtype, device=x.device) for M in (A, B))
            cache[key] = (A, B)
        return cache[key]

    def assemble_var(self, var):
        """Var(v⁺) = var, Var(q⁺) = (dt/2)² var, Var(x⁺) = var for ``delta`` (diagonal; no q-v covariance)."""
        return _cat(_lib(var), [(self.dt / 2) ** 2 * var[..., :self._n_pairs], var])[..., self._order()]

    def _order(self) -> list[int]:
        # positions, then the outputs' states -> plant order
        src = self.pos_idx + self.vel_idx
        return [src.index(i) for i in range(self.nx)]

    def to_config(self) -> dict[str, Any]:
        """JSON description."""
        return {"kind": self.kind, "dt": self.dt, **({"delta": list(self.delta)} if self.delta else {})}


class DeltaTarget(Target):
    """Learn Δx = x⁺ - x for every state."""

    kind = "delta"

    @property
    def n_outputs(self) -> int:
        """One output per state."""
        return self.nx

    def targets(self, x, x_next):
        """x⁺ - x."""
        return x_next - x

    def assemble(self, x, y):
        """X + Δx."""
        return x + y

    def assemble_var(self, var):
        """Unchanged."""
        return var


class NextStateTarget(Target):
    """Learn x⁺ directly."""

    kind = "next_state"

    @property
    def n_outputs(self) -> int:
        """One output per state."""
        return self.nx

    def targets(self, x, x_next):
        """x⁺."""
        return x_next

    def assemble(self, x, y):
        """Y."""
        return y

    def assemble_var(self, var):
        """Unchanged."""
        return var


def make_target(config: dict[str, Any], states: SignalSpec) -> Target:
    """Rebuild a target from `Target.to_config`."""
    kind = config["kind"]
    if kind == "velocity":
        return VelocityTarget(states, config["dt"], delta=tuple(config.get("delta", ())))
    if kind == "delta":
        return DeltaTarget(states)
    if kind == "next_state":
        return NextStateTarget(states)
    raise ConfigError(f"unknown target kind {kind!r}")
