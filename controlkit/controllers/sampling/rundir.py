"""Run directories of the learned-model MPC loop: what a run is, its data, model and log.

A run directory holds ``config.json`` (the run's identity: task, seed, settings), one
``iter_XXX/`` per finished iteration (``data.npz``: every transition so far; ``model/``: the model
fitted on it; iteration 0 is the random data) and ``log.json`` (one record per finished
iteration), written atomically after the iteration's directory: the log names the last complete
state, and a run stopped between writes resumes from it. A resume must ask for the same run (only
``iterations`` may change) and continues after the last logged iteration.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ...core.io import atomic_write_text, save_npz
from ...core.rundir import RunDirError, check_identity, claim
from ...models.ensemble import EnsembleDynamicsModel
from ...models.gp import GPDynamicsModel

__all__ = ["LearnedRunError", "load_state", "save_state", "start_run"]

FORMAT = "controlkit.LearnedMPC/1"
WHAT = "learned-MPC run"


class LearnedRunError(RunDirError):
    """A run directory that cannot be used as asked; the message says why and what to do."""


def start_run(run: Path, identity: dict[str, Any]) -> None:
    """Write ``config.json`` in a new run, or check that an existing one is the same run.

    More iterations continue a run; any other difference is refused.
    """
    try:
        if claim(run, FORMAT, what=WHAT):
            check_identity(run, identity, what=WHAT, ignore=("config.iterations ",))
            return
    except RunDirError as exc:
        raise LearnedRunError(str(exc)) from None
    run.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run / "config.json", json.dumps(json.loads(json.dumps({"format": FORMAT, **identity},
                                                                            default=str)), indent=2))


def _iter_dir(run: Path, i: int) -> Path:
    return run / f"iter_{i:03d}"


def save_state(run: Path, data: dict[str, np.ndarray], model: Any, log: list[dict[str, Any]]) -> None:
    """The iteration's data and model, then the log (which marks them complete)."""
    d = _iter_dir(run, len(log) - 1)
    d.mkdir(parents=True, exist_ok=True)
    save_npz(d / "data.npz", **data)
    model.save(d / "model")
    atomic_write_text(run / "log.json", json.dumps({"iterations": log}, indent=1, allow_nan=True))


def load_state(run: Path) -> tuple[dict[str, np.ndarray], Any, list] | None:
    """The last complete (data, model, log), or None when the random data is not finished yet."""
    f = run / "log.json"
    if not f.is_file():
        return None
    try:
        log = json.loads(f.read_text())["iterations"]
        d = _iter_dir(run, len(log) - 1)
        with np.load(d / "data.npz", allow_pickle=False) as z:
            data = {k: z[k] for k in ("X", "U", "X_next")}
        fmt = json.loads((d / "model" / "config.json").read_text()).get("format", "")
        model = (EnsembleDynamicsModel.load(d / "model") if fmt.startswith("controlkit.EnsembleDynamicsModel")
                 else GPDynamicsModel.load(d / "model"))
    except (OSError, KeyError, ValueError, json.JSONDecodeError) as exc:
        raise LearnedRunError(f"{run} is damaged ({type(exc).__name__}: {exc}); start the run in a new directory") \
            from None
    if data["X"].shape[0] != log[-1]["plant_steps"]:
        raise LearnedRunError(f"{d}: data.npz holds {data['X'].shape[0]} transitions, log.json says "
                              f"{log[-1]['plant_steps']}; start the run in a new directory")
    return data, model, log
