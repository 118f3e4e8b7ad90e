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

from ...core.io import save_npz
from ...core.rundir import RunDir, RunDirError
from ...models.ensemble import EnsembleDynamicsModel
from ...models.gp import GPDynamicsModel

__all__ = ["LearnedRunError", "learned_run", "load_state", "save_state", "start_run"]

FORMAT = "controlkit.LearnedMPC/1"
WHAT = "learned-MPC run"


class LearnedRunError(RunDirError):
    """A run directory that cannot be used as asked; the message says why and what to do."""


def learned_run(run: Path) -> RunDir:
    """The learned-model MPC run directory ``run`` (more iterations continue a run)."""
    return RunDir(run, FORMAT, what=WHAT, resumable=("config.iterations ",), error=LearnedRunError)


def start_run(run: Path, identity: dict[str, Any]) -> None:
    """Write ``config.json`` in a new run, or check that an existing one is the same run.

    More iterations continue a run; any other difference is refused.
    """
    learned_run(run).start(identity)


def _iter_dir(run: Path, i: int) -> Path:
    return run / f"iter_{i:03d}"


def save_state(run: Path, data: dict[str, np.ndarray], model: Any, log: list[dict[str, Any]]) -> None:
    """The iteration's data and model, then the log (which marks them complete)."""
    d = _iter_dir(run, len(log) - 1)
    d.mkdir(parents=True, exist_ok=True)
    save_npz(d / "data.npz", **data)
    model.save(d / "model")
    learned_run(run).write_json("log.json", {"iterations": log}, indent=1)


def _log_problem(v: Any) -> str | None:
    rows = v.get("iterations") if isinstance(v, dict) else None
    if not isinstance(rows, list) or not rows:
        return "no list of iterations"
    if not isinstance(rows[-1], dict) or not isinstance(rows[-1].get("plant_steps"), int):
        return "its last iteration has no plant_steps"
    return None


def load_state(run: Path) -> tuple[dict[str, np.ndarray], Any, list] | None:
    """The last complete (data, model, log), or None when the random data is not finished yet."""
    stored = learned_run(run).read_json("log.json", check=_log_problem)
    if stored is None:
        return None
    log = stored["iterations"]
    d = _iter_dir(run, len(log) - 1)
    try:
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
