"""Tasks: everything about a control problem that is not physics (dm_control's Physics/Task split)."""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .costs import StageFunction
from .errors import ConfigError, ShapeError, as_array, as_vector, check_positive
from .success import SuccessRule
from .timegrid import n_steps

__all__ = [
    "Constraints",
    "FixedState",
    "GaussianState",
    "InitialStateDistribution",
    "MixtureState",
    "Task",
    "UniformState",
]


class InitialStateDistribution(abc.ABC):
    """Distribution of the initial state. ``sample(rng)`` -> (nx,); ``sample(rng, n)`` -> (n, nx)."""

    dim: int

    @abc.abstractmethod
    def _draw(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """Return (n, dim) samples."""

    @property
    @abc.abstractmethod
    def mean(self) -> NDArray[np.float64]:
        """Mean state (dim,)."""

    def sample(self, rng: np.random.Generator, n: int | None = None) -> NDArray[np.float64]:
        """Draw one state (dim,) or ``n`` states (n, dim) using ``rng``."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}; "
                            "use np.random.default_rng(seed)")
        if n is None:
            return self._draw(rng, 1)[0]
        if n < 1:
            raise ConfigError(f"n must be >= 1, got {n}")
        return self._draw(rng, int(n))


class FixedState(InitialStateDistribution):
    """Always the same state x0 (nx,)."""

    def __init__(self, x0: ArrayLike) -> None:
        self.x0 = as_array("x0", x0, (None,))
        self.dim = self.x0.size

    @property
    def mean(self) -> NDArray[np.float64]:
        """The fixed state."""
        return self.x0.copy()

    def _draw(self, rng, n):
        return np.tile(self.x0, (n, 1))


class GaussianState(InitialStateDistribution):
    """Gaussian N(mean, cov); ``std`` (scalar or (nx,)) gives a diagonal covariance."""

    def __init__(self, mean: ArrayLike, *, cov: ArrayLike | None = None, std: ArrayLike | None = None) -> None:
        self._mean = as_array("mean", mean, (None,))
        self.dim = self._mean.size
        if (cov is None) == (std is None):
            raise ConfigError("give exactly one of cov (nx, nx) or std (scalar or (nx,))")
        if std is not None:
            s = np.broadcast_to(np.asarray(std, dtype=np.float64), (self.dim,))
            if np.any(s < 0):
                raise ConfigError(f"std must be >= 0, got {s}")
            cov = np.diag(s**2)
        self.cov = as_array("cov", cov, (self.dim, self.dim))
        if not np.allclose(self.cov, self.cov.T) or np.linalg.eigvalsh(self.cov).min() < -1e-12:
            raise ConfigError("cov must be symmetric positive semi-definite")
        w, V = np.linalg.eigh(self.cov)
        self._L = V * np.sqrt(np.clip(w, 0.0, None))

    @property
    def mean(self) -> NDArray[np.float64]:
        """Mean (nx,)."""
        return self._mean.copy()

    def _draw(self, rng, n):
        return self._mean + rng.standard_normal((n, self.dim)) @ self._L.T


class UniformState(InitialStateDistribution):
    """Independent uniform states in the box [low, high]."""

    def __init__(self, low: ArrayLike, high: ArrayLike) -> None:
        self.low = as_array("low", low, (None,))
        self.high = as_array("high", high, (self.low.size,))
        if np.any(self.high < self.low):
            raise ConfigError(f"high must be >= low, got low {self.low}, high {self.high}")
        self.dim = self.low.size

    @property
    def mean(self) -> NDArray[np.float64]:
        """Box centre (nx,)."""
        return (self.low + self.high) / 2

    def _draw(self, rng, n):
        return rng.uniform(self.low, self.high, size=(n, self.dim))


class MixtureState(InitialStateDistribution):
    """Mixture of distributions with weights (e.g. the bimodal cart position at p = ±1)."""

    def __init__(self, components: Sequence[InitialStateDistribution], weights: ArrayLike | None = None) -> None:
        if len(components) < 1:
            raise ConfigError("a mixture needs at least one component")
        dims = {c.dim for c in components}
        if len(dims) != 1:
            raise ShapeError(f"mixture components have different dimensions {sorted(dims)}")
        self.components = tuple(components)
        self.dim = dims.pop()
        w = np.full(len(components), 1.0 / len(components)) if weights is None else \
            as_vector("weights", weights, len(components))
        if np.any(w < 0) or not np.isclose(w.sum(), 1.0):
            raise ConfigError(f"weights must be >= 0 and sum to 1, got {w}")
        self.weights = w

    @property
    def mean(self) -> NDArray[np.float64]:
        """Weighted mean (nx,)."""
        return sum(w * c.mean for w, c in zip(self.weights, self.components))

    def _draw(self, rng, n):
        k = rng.choice(len(self.components), size=n, p=self.weights)
        out = np.empty((n, self.dim))
        for j, c in enumerate(self.components):
            m = k == j
            if m.any():
                out[m] = c._draw(rng, int(m.sum()))
        return out


@dataclass(frozen=True, kw_only=True)
class Constraints:
    """Box constraints. Arrays of shape (nu,) / (nx,); ``None`` for no constraint."""

    u_low: NDArray[np.float64] | None = None
    u_high: NDArray[np.float64] | None = None
    x_low: NDArray[np.float64] | None = None
    x_high: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        for lo, hi, what in ((self.u_low, self.u_high, "u"), (self.x_low, self.x_high, "x")):
            if (lo is None) != (hi is None):
                raise ConfigError(f"give both {what}_low and {what}_high, or neither")
            if lo is not None:
                lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
                if lo_a.shape != hi_a.shape or np.any(hi_a < lo_a):
                    raise ConfigError(f"{what}_high must be >= {what}_low with equal shapes")
                object.__setattr__(self, f"{what}_low", lo_a)
                object.__setattr__(self, f"{what}_high", hi_a)

    def finite_input_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """(u_low, u_high) when both are given and finite (what a sampler or an RL action space needs), else None."""
        if self.u_low is None or not (np.all(np.isfinite(self.u_low)) and np.all(np.isfinite(self.u_high))):
            return None
        return self.u_low, self.u_high

    def state_ok(self, x: NDArray[np.float64]) -> bool:
        """X inside the state box (inclusive, as gym's ``Box.contains``)."""
        if self.x_low is None:
            return True
        return bool(np.all(x >= self.x_low) and np.all(x <= self.x_high))


@dataclass(frozen=True, kw_only=True)
class Task:
    """A control problem on a plant: timing, initial states, objective, target, constraints.

    Attributes:
        name: Identifier, e.g. ``"qube/swing-up"`` (the registry key).
        dt: Control period [s].
        duration: Episode length [s]; ``n_steps`` = duration / dt, checked.
        initial_state: Distribution of x0.
        cost: Stage cost to minimise (``StageFunction`` with kind ``"cost"``), optional.
        reward: Reference stage reward (what the original simulator returns), optional.
        target: Target state (nx,), optional.
        reference: Time-varying reference states (T+1, nx) for tracking tasks, optional.
        success: The rule that says whether a run reached its target (`SuccessCriterion`,
            `TrackingSuccess`), optional; `controlkit.metrics` reads it.
        constraints: Input and state boxes.
        info: Free-form JSON-ready metadata (reference names, episode lengths).
    """

    name: str
    dt: float
    duration: float
    initial_state: InitialStateDistribution
    cost: StageFunction | None = None
    reward: StageFunction | None = None
    target: NDArray[np.float64] | None = None
    reference: NDArray[np.float64] | None = None
    success: SuccessRule | None = None
    constraints: Constraints = field(default_factory=Constraints)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_positive("dt", self.dt)
        n_steps(self.duration, self.dt)
        if self.target is not None:
            object.__setattr__(self, "target", as_vector("target", self.target, self.initial_state.dim))
        if self.reference is not None:
            ref = as_array("reference", self.reference, (None, self.initial_state.dim))
            if ref.shape[0] < self.n_steps + 1:
                raise ShapeError(f"reference has {ref.shape[0]} rows, the task needs {self.n_steps + 1} (T+1)")
            object.__setattr__(self, "reference", ref)
        if self.cost is not None and self.cost.nx != self.initial_state.dim:
            raise ShapeError(f"cost expects nx={self.cost.nx}, initial state has {self.initial_state.dim}")
        if self.cost is not None and self.cost.time_varying and self.cost.n_steps < self.n_steps:
            raise ShapeError(f"the time-varying cost covers {self.cost.n_steps} steps, the task has {self.n_steps}")

    @property
    def n_steps(self) -> int:
        """Number of control steps in the episode."""
        return n_steps(self.duration, self.dt)

    @property
    def nx(self) -> int:
        """State dimension."""
        return self.initial_state.dim
