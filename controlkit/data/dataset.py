"""Transition datasets: (x_k, u_k, x_{k+1}) triples collected from trajectories."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.errors import ShapeError, as_array
from ..core.io import save_npz
from ..core.trajectory import Trajectory

__all__ = ["TransitionDataset"]


class TransitionDataset:
    """Transitions X (N, nx), U (N, nu), X_next (N, nx), with the trial index of each row.

    Args:
        X: States.
        U: Inputs held over each transition.
        X_next: Next states.
        trial: Trial index per row (N,), default 0.
    """

    def __init__(self, X: ArrayLike, U: ArrayLike, X_next: ArrayLike, trial: ArrayLike | None = None) -> None:
        self.X = as_array("X", X, (None, None))
        self.U = as_array("U", U, (self.X.shape[0], None))
        self.X_next = as_array("X_next", X_next, self.X.shape)
        self.trial = np.zeros(self.X.shape[0], dtype=int) if trial is None else np.asarray(trial, dtype=int)
        if self.trial.shape != (self.X.shape[0],):
            raise ShapeError(f"trial has shape {self.trial.shape}, expected ({self.X.shape[0]},)")

    @classmethod
    def from_trajectories(cls, trajs: Iterable[Trajectory], *, use: str = "x") -> TransitionDataset:
        """Stack the transitions of several trajectories (``use="y"`` or ``"x_hat"`` for measured data)."""
        Xs, Us, Xn, tr = [], [], [], []
        for i, t in enumerate(trajs):
            S = getattr(t, use)
            if S is None or S.shape[1] != t.x.shape[1]:
                raise ShapeError(f"trajectory {i} has no full-state {use!r} record")
            Xs.append(S[:-1])
            Xn.append(S[1:])
            Us.append(t.u)
            tr.append(np.full(t.n_steps, i))
        if not Xs:
            raise ValueError("no trajectories given")
        return cls(np.vstack(Xs), np.vstack(Us), np.vstack(Xn), np.concatenate(tr))

    def __len__(self) -> int:
        return self.X.shape[0]

    def append(self, other: TransitionDataset) -> TransitionDataset:
        """A new dataset with ``other``'s rows after this one's (trial indices shifted)."""
        shift = int(self.trial.max()) + 1 if len(self) else 0
        return TransitionDataset(np.vstack([self.X, other.X]), np.vstack([self.U, other.U]),
                                 np.vstack([self.X_next, other.X_next]),
                                 np.concatenate([self.trial, other.trial + shift]))

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Atomic ``.npz`` write."""
        return save_npz(path, X=self.X, U=self.U, X_next=self.X_next, trial=self.trial)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TransitionDataset:
        """Read a dataset written by `save`."""
        with np.load(path, allow_pickle=False) as d:
            return cls(d["X"], d["U"], d["X_next"], d["trial"])

    def arrays(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(X, U, X_next)."""
        return self.X, self.U, self.X_next
