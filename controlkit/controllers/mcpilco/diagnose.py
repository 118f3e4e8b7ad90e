"""Why an MC-PILCO trial failed, read off its run directory: saturation, model error, particle fit.

For each finished trial of a run (`trial_XX/`), from the files the trainer wrote:

* ``saturation``: the fraction of the rollout's steps on which some input is within 1 % of its
  bound (a policy pinned at the bounds has little left to control with);
* ``model_error`` / ``model_error_state``: the one-step error of the trial's dynamics model (the one
  the policy was optimised on, fitted before the rollout) on the transitions the plant then made,
  per state the RMS error over the RMS one-step change of that state; its largest value and that
  state's name (the model is wrong where the plant went);
* ``inside``: the fraction of the rollout's samples inside the envelope (minimum to maximum) of
  the particle snapshot, every state at once; ``left_at_s``: the first time the plant leaves it
  (NaN if it never does): the time from which the optimisation was predicting another motion.

A run with a physics prior is read without the model error (its prior would have to be rebuilt).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ...core.errors import ShapeError
from ...core.trajectory import Trajectory
from .rundir import read_summary, run_directory

__all__ = ["diagnose_run", "one_step_error", "particle_envelope", "saturation"]


def saturation(u: np.ndarray, u_max: np.ndarray, *, within: float = 0.01) -> float:
    """Fraction of the rows of ``u`` (T, nu) with some |u_j| ≥ (1 - within) u_max_j."""
    u = np.asarray(u, dtype=np.float64)
    if u.ndim != 2:
        raise ShapeError(f"u must be (T, nu), got shape {u.shape}")
    u_max = np.asarray(u_max, dtype=np.float64).reshape(-1)
    if u_max.shape != (u.shape[1],) or not np.all(np.isfinite(u_max) & (u_max > 0)):
        raise ShapeError(f"u_max must be {u.shape[1]} finite bounds > 0, got {u_max.tolist()}")
    if not 0 <= within < 1:
        raise ValueError(f"within must be in [0, 1), got {within}")
    if not u.shape[0]:
        return float("nan")
    return float(np.mean(np.any(np.abs(u) >= (1 - within) * u_max, axis=1)))


def one_step_error(model, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per state: RMS of (predicted - actual) x_{k+1} over RMS of x_{k+1} - x_k, on a trajectory (x: T+1, u: T)."""
    x, u = np.asarray(x, dtype=np.float64), np.asarray(u, dtype=np.float64)
    if x.ndim != 2 or u.ndim != 2 or x.shape[0] != u.shape[0] + 1:
        raise ShapeError(f"x must be (T+1, nx) and u (T, nu), got shapes {x.shape} and {u.shape}")
    X, Xn = x[:-1], x[1:]
    with torch.no_grad():
        mean, _ = model.predict(torch.as_tensor(X), torch.as_tensor(u))
    err = np.sqrt(np.mean((mean.numpy() - Xn) ** 2, axis=0))
    change = np.sqrt(np.mean((Xn - X) ** 2, axis=0))
    return err / np.where(change > 0, change, np.nan)


def particle_envelope(x: np.ndarray, particles: np.ndarray) -> tuple[float, int | None]:
    """``(inside, first_out)`` of a trajectory ``x`` (T+1, nx) against particles (T+1, P, nx).

    The fraction of samples inside the particles' minimum-maximum envelope in every state, and the
    first sample outside it (None if none).
    """
    x, particles = np.asarray(x, dtype=np.float64), np.asarray(particles, dtype=np.float64)
    if x.ndim != 2 or particles.ndim != 3 or particles.shape[2] != x.shape[1] or not particles.shape[1]:
        raise ShapeError(f"x must be (T+1, nx) and particles (T+1, P >= 1, nx), got shapes {x.shape} and "
                         f"{particles.shape}")
    n = min(x.shape[0], particles.shape[0])
    lo, hi = particles[:n].min(axis=1), particles[:n].max(axis=1)
    ok = np.all((x[:n] >= lo) & (x[:n] <= hi), axis=1)
    out = np.flatnonzero(~ok)
    return float(ok.mean()), (int(out[0]) if out.size else None)


def _model(trial_dir: Path, prior):
    from ...models.gp import GPDynamicsModel

    if prior is not None or not (trial_dir / "gp").is_dir():
        return None  # a prior or another dynamics model: not rebuilt here
    return GPDynamicsModel.load(trial_dir / "gp")


def diagnose_run(run_dir: str | os.PathLike[str]) -> pd.DataFrame:
    """One row per finished trial of an MC-PILCO run directory (see the module's description).

    Raises:
        RunDirError: ``run_dir`` holds no MC-PILCO run, or its summary is damaged or missing.
    """
    out = Path(run_dir)
    run = run_directory(out)
    if not run.holds_run():
        from ...core.rundir import RunDirError

        raise RunDirError(f"{out} holds no MC-PILCO run")
    cfg = run.read_json("config.json")
    u_max = np.asarray(cfg["u_max"], dtype=np.float64)
    rows = []
    for r in read_summary(out)["trials"]:
        d = out / f"trial_{r['trial']:02d}"
        tr = Trajectory.load(d / "rollout.npz")
        with np.load(d / "particles.npz", allow_pickle=False) as z:
            inside, first_out = particle_envelope(tr.x, z["x"])
        row = {"trial": r["trial"], "success": bool(r.get("success")), "rollout_cost": r.get("rollout_cost"),
               "particle_cost": r.get("particle_cost"), "saturation": saturation(tr.u, u_max),
               "inside": inside, "left_at_s": float(tr.t[first_out]) if first_out is not None else float("nan"),
               "model_error": float("nan"), "model_error_state": None}
        model = _model(d, cfg.get("prior"))
        if model is not None:
            e = one_step_error(model, tr.x, tr.u)
            j = int(np.nanargmax(e))
            row["model_error"], row["model_error_state"] = float(e[j]), tr.state_names[j]
        rows.append(row)
    return pd.DataFrame(rows)
