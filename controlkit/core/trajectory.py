"""Fixed-shape, time-first results of a closed-loop or open-loop run."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import ShapeError
from .io import save_npz

__all__ = ["Trajectory"]


@dataclass(frozen=True)
class Trajectory:
    """One run. Time is the first axis.

    Attributes:
        t: Times (T+1,) [s].
        x: True states (T+1, nx).
        u: Applied inputs (T, nu); ``u[k]`` is held over [t[k], t[k+1]).
        y: Measurements (T+1, ny), optional.
        x_hat: Estimates used by the controller (T+1, nx), optional.
        cost: Stage cost (T,), optional.
        compute_s: Wall-clock seconds of the controller call of each step (T,), optional.
        info: Per-step controller info, one array (T,) per key (solver status, iterations ...).
        state_names: Names of the state columns.
        input_names: Names of the input columns.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    y: NDArray[np.float64] | None = None
    x_hat: NDArray[np.float64] | None = None
    cost: NDArray[np.float64] | None = None
    compute_s: NDArray[np.float64] | None = None
    info: dict[str, NDArray[Any]] = field(default_factory=dict)
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("t", "x", "u", "y", "x_hat", "cost", "compute_s"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, np.asarray(v, dtype=np.float64))
        t, x, u = self.t, self.x, self.u
        if u.ndim != 2 or x.ndim != 2 or t.ndim != 1:
            raise ShapeError(f"expected t (T+1,), x (T+1, nx), u (T, nu); got t {t.shape}, x {x.shape}, u {u.shape}")
        T = u.shape[0]
        if x.shape[0] != T + 1 or t.shape != (T + 1,):
            raise ShapeError(f"inconsistent lengths: t {t.shape}, x {x.shape}, u {u.shape}; "
                             "expected t (T+1,), x (T+1, nx), u (T, nu)")
        if self.y is not None and (self.y.ndim != 2 or self.y.shape[0] != T + 1):
            raise ShapeError(f"y has shape {self.y.shape}, expected ({T + 1}, ny)")
        if self.x_hat is not None and self.x_hat.shape != x.shape:
            raise ShapeError(f"x_hat has shape {self.x_hat.shape}, expected {x.shape}")
        if self.cost is not None and self.cost.shape != (T,):
            raise ShapeError(f"cost has shape {self.cost.shape}, expected ({T},)")
        if self.compute_s is not None and self.compute_s.shape != (T,):
            raise ShapeError(f"compute_s has shape {self.compute_s.shape}, expected ({T},)")
        info = {str(k): np.asarray(v) for k, v in self.info.items()}
        for k, v in info.items():
            if v.shape != (T,):
                raise ShapeError(f"info[{k!r}] has shape {v.shape}, expected ({T},): one value per step")
        object.__setattr__(self, "info", info)
        if self.state_names and len(self.state_names) != x.shape[1]:
            raise ShapeError(f"{len(self.state_names)} state names for {x.shape[1]} state columns")
        if self.input_names and len(self.input_names) != u.shape[1]:
            raise ShapeError(f"{len(self.input_names)} input names for {u.shape[1]} input columns")

    @property
    def n_steps(self) -> int:
        """Number of steps T."""
        return self.u.shape[0]

    @property
    def total_cost(self) -> float:
        """Sum of stage costs (NaN if no cost was recorded)."""
        return float(np.sum(self.cost)) if self.cost is not None else float("nan")

    def state(self, name: str) -> NDArray[np.float64]:
        """Column of the state called ``name`` (T+1,)."""
        if name not in self.state_names:
            raise KeyError(f"unknown state {name!r}; expected one of {list(self.state_names)}")
        return self.x[:, self.state_names.index(name)]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an ``.npz`` atomically (temporary file, then rename)."""
        path = Path(path)
        arrays: dict[str, Any] = {"t": self.t, "x": self.x, "u": self.u,
                                  "state_names": np.array(self.state_names, dtype=str),
                                  "input_names": np.array(self.input_names, dtype=str)}
        for k in ("y", "x_hat", "cost", "compute_s"):
            if getattr(self, k) is not None:
                arrays[k] = getattr(self, k)
        for k, v in self.info.items():
            arrays[f"info.{k}"] = v
        arrays["meta"] = np.array(json.dumps(self.meta, default=str))
        return save_npz(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Trajectory:
        """Read a trajectory written by `save`."""
        with np.load(path, allow_pickle=False) as d:
            return cls(t=d["t"], x=d["x"], u=d["u"], y=d["y"] if "y" in d else None,
                       x_hat=d["x_hat"] if "x_hat" in d else None,
                       cost=d["cost"] if "cost" in d else None,
                       compute_s=d["compute_s"] if "compute_s" in d else None,
                       info={k.removeprefix("info."): d[k] for k in d.files if k.startswith("info.")},
                       meta=json.loads(str(d["meta"])) if "meta" in d else {},
                       state_names=tuple(str(s) for s in d["state_names"]),
                       input_names=tuple(str(s) for s in d["input_names"]))
