"""Errors and argument checks shared by the whole toolkit.

Every error derives from a builtin (``ValueError``, ``KeyError``, ``RuntimeError``) so that callers
can catch what they already know, and every message names the argument, what was expected and
what came (STYLE rule 20). One helper per recurring check keeps the messages uniform.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "ConfigError",
    "DivergenceError",
    "NonFiniteError",
    "ShapeError",
    "SolverError",
    "UnknownNameError",
    "as_array",
    "as_vector",
    "check_finite",
    "check_int",
    "check_nonnegative",
    "check_positive",
    "check_state_pairs",
]


class ShapeError(ValueError):
    """An array has the wrong shape."""


class ConfigError(ValueError):
    """A parameter or setting is out of its valid range."""


class NonFiniteError(ValueError):
    """An array that must be finite holds NaN or inf."""


class DivergenceError(RuntimeError):
    """A simulation produced a non-finite state."""


class SolverError(RuntimeError):
    """A numerical solver failed; the message names the solver and its status."""


class UnknownNameError(KeyError):
    """A name (state, input, plant, scheme, ...) is not one of the known names."""

    def __str__(self) -> str:  # KeyError would repr() the message and add quotes.
        return str(self.args[0]) if self.args else ""


def unknown_name(kind: str, name: object, known: Iterable[str]) -> UnknownNameError:
    """Build an `UnknownNameError` that lists the valid names."""
    known = list(known)
    return UnknownNameError(f"unknown {kind} {name!r}; expected one of {known}")


def check_finite(name: str, value: NDArray[Any]) -> None:
    """Raise `NonFiniteError` if ``value`` holds NaN or inf, naming where."""
    arr = np.asarray(value)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        first = tuple(int(i) for i in bad[0]) if bad.size else ()
        raise NonFiniteError(
            f"{name} must be finite, but holds {len(bad)} non-finite value(s) "
            f"(first at index {first}: {arr[first] if first else arr})"
        )


def as_array(
    name: str,
    value: ArrayLike,
    shape: Sequence[int | None],
    *,
    finite: bool = True,
    what: str = "",
) -> NDArray[np.float64]:
    """Convert to a float64 array and check its shape (``None`` matches any size).

    Args:
        name: Argument name, used in error messages.
        value: Anything ``np.asarray`` accepts.
        shape: Expected shape; ``None`` entries match any length.
        finite: Also reject NaN and inf.
        what: Optional description of the axes, e.g. ``"(T, nu) for Qube inputs ('V',)"``.

    Returns:
        The value as a new float64 array.

    Raises:
        ShapeError: wrong number of dimensions or wrong length along an axis.
        NonFiniteError: ``finite`` is set and the array holds NaN or inf.
        ValueError: the value is not numeric.
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None
    expected = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise ShapeError(
            f"{name} has shape {arr.shape}, expected {expected}" + (f" {what}" if what else "")
        )
    if finite:
        check_finite(name, arr)
    return arr


def as_vector(name: str, value: ArrayLike, n: int, *, finite: bool = True, what: str = "") -> NDArray[np.float64]:
    """Convert to a float64 vector of length ``n`` (scalars allowed when ``n == 1``)."""
    arr = np.array(value, dtype=np.float64) if np.isscalar(value) and n == 1 else value
    if np.ndim(arr) == 0 and n == 1:
        arr = np.reshape(arr, (1,))
    return as_array(name, arr, (n,), finite=finite, what=what)


def check_state_pairs(name: str, value: Any, what: str) -> tuple[tuple[str, float], ...]:
    """Require ``((state, v), ...)`` with distinct states and finite ``v > 0`` (``what`` names v).

    JSON's lists of lists are accepted; the tuple form is returned.
    """
    try:
        pairs = tuple((str(n), float(v)) for n, v in value)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"{name} must be (name, {what}) pairs, got {value!r}") from e
    names = [n for n, _ in pairs]
    if len(set(names)) != len(names):
        raise ConfigError(f"{name} names a state twice: {names}")
    for n, v in pairs:
        if not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{name}[{n!r}] must be a finite positive {what}, got {v}")
    return pairs


def check_positive(name: str, value: float) -> float:
    """Require a finite number > 0."""
    if not isinstance(value, (int, float, np.floating, np.integer)) or isinstance(value, bool):
        raise ConfigError(f"{name} must be a number > 0, got {type(value).__name__} {value!r}")
    if not np.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def check_nonnegative(name: str, value: float) -> float:
    """Require a finite number >= 0."""
    if not isinstance(value, (int, float, np.floating, np.integer)) or isinstance(value, bool):
        raise ConfigError(f"{name} must be a number >= 0, got {type(value).__name__} {value!r}")
    if not np.isfinite(value) or value < 0:
        raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def check_int(name: str, value: int, *, low: int | None = None) -> int:
    """Require an integer (not a bool), optionally >= ``low``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if low is not None and value < low:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value}")
    return int(value)
