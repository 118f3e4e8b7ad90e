"""Named signals: states, inputs and outputs with units, bounds and angle flags.

State names are declared once, on the plant; every index elsewhere is derived from them
(STYLE rule 4).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError, unknown_name

__all__ = ["Signal", "SignalSpec", "signals_from_json", "signals_to_json"]


@dataclass(frozen=True, kw_only=True)
class Signal:
    """One named scalar signal.

    Attributes:
        name: Identifier, unique within its `SignalSpec`.
        unit: SI unit, e.g. ``"rad/s"``.
        low: Lower bound (``-inf`` if none). For states this is the nominal operating range.
        high: Upper bound (``inf`` if none).
        is_angle: The signal is an angle in radians (features use its sine and cosine).
        derivative_of: For a velocity state, the name of the position state it differentiates;
            the semi-implicit Euler scheme updates that position with the new velocity.
        description: Free text for ``describe``.
    """

    name: str
    unit: str
    low: float = -np.inf
    high: float = np.inf
    is_angle: bool = False
    derivative_of: str | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not self.name or not self.name.isidentifier():
            raise ConfigError(f"signal name must be a Python identifier, got {self.name!r}")
        if not (self.low <= self.high):
            raise ConfigError(f"signal {self.name!r}: low={self.low} must be <= high={self.high}")

    def to_dict(self, *, with_angle: bool = True) -> dict[str, object]:
        """JSON-ready description (infinite bounds as ``None``)."""
        d: dict[str, object] = {
            "name": self.name,
            "unit": self.unit,
            "low": None if not np.isfinite(self.low) else float(self.low),
            "high": None if not np.isfinite(self.high) else float(self.high),
        }
        if with_angle:
            d["angle"] = self.is_angle
        if self.derivative_of is not None:
            d["derivative_of"] = self.derivative_of
        if self.description:
            d["description"] = self.description
        return d


class SignalSpec(Sequence[Signal]):
    """An ordered, immutable tuple of `Signal` with lookups by name."""

    def __init__(self, signals: Iterable[Signal]) -> None:
        self._signals = tuple(signals)
        names = [s.name for s in self._signals]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"duplicate signal names {sorted(dup)}")
        self._index = {n: i for i, n in enumerate(names)}
        for s in self._signals:
            if s.derivative_of is not None and s.derivative_of not in self._index:
                raise ConfigError(
                    f"signal {s.name!r} is declared the derivative of {s.derivative_of!r}, "
                    f"which is not one of {names}"
                )

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, str):
            return self._signals[self.index(i)]
        return self._signals[i]

    def __len__(self) -> int:
        return len(self._signals)

    def __iter__(self) -> Iterator[Signal]:
        return iter(self._signals)

    def __repr__(self) -> str:
        return f"SignalSpec({list(self.names)})"

    @property
    def names(self) -> tuple[str, ...]:
        """Signal names in order."""
        return tuple(s.name for s in self._signals)

    @property
    def units(self) -> tuple[str, ...]:
        """Units in order."""
        return tuple(s.unit for s in self._signals)

    def index(self, name: str) -> int:  # type: ignore[override]
        """Position of the signal called ``name``."""
        try:
            return self._index[name]
        except KeyError:
            raise unknown_name("signal", name, self.names) from None

    def indices(self, names: Iterable[str]) -> tuple[int, ...]:
        """Positions of several signals."""
        return tuple(self.index(n) for n in names)

    @property
    def angles(self) -> tuple[int, ...]:
        """Indices of the signals flagged as angles."""
        return tuple(i for i, s in enumerate(self._signals) if s.is_angle)

    @property
    def low(self) -> NDArray[np.float64]:
        """Lower bounds, shape (n,)."""
        return np.array([s.low for s in self._signals], dtype=np.float64)

    @property
    def high(self) -> NDArray[np.float64]:
        """Upper bounds, shape (n,)."""
        return np.array([s.high for s in self._signals], dtype=np.float64)

    def velocity_pairs(self) -> tuple[tuple[int, int], ...]:
        """(position index, velocity index) for every velocity declared ``derivative_of``."""
        return tuple(
            (self._index[s.derivative_of], i)
            for i, s in enumerate(self._signals)
            if s.derivative_of is not None
        )


def signals_to_json(spec: SignalSpec) -> list[dict[str, Any]]:
    """JSON-ready form of ``spec`` (infinite bounds as null), as saved models and run directories store it."""
    return [{"name": s.name, "unit": s.unit, "low": s.low if np.isfinite(s.low) else None,
             "high": s.high if np.isfinite(s.high) else None, "is_angle": s.is_angle,
             "derivative_of": s.derivative_of} for s in spec]


def signals_from_json(items: list[dict[str, Any]]) -> SignalSpec:
    """Inverse of `signals_to_json`."""
    return SignalSpec([Signal(name=d["name"], unit=d["unit"], low=-np.inf if d["low"] is None else d["low"],
                              high=np.inf if d["high"] is None else d["high"], is_angle=d["is_angle"],
                              derivative_of=d["derivative_of"]) for d in items])
