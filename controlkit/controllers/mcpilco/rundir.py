"""MC-PILCO run directories: what a run is, whether a resume matches it, which trials are intact.

Also where the run's files are written and read back.

A run directory holds ``config.json`` (what the run is: preset, seed, MC-PILCO configuration,
task), ``exploration.npz``, one ``trial_XX/`` per finished trial and ``summary.json`` (one row per
finished trial, rewritten atomically after each). A resume must ask for the same run, and starts
after the last trial whose directory is complete: a trial directory moved aside (because a file
in it is damaged) is run again, bit for bit as before.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ...core.errors import ConfigError
from ...core.io import atomic_write, save_npz
from ...core.rundir import RunDir, RunDirError, RunLock
from ...core.signals import SignalSpec, signals_from_json, signals_to_json
from ...core.trajectory import Trajectory
from ...data.dataset import TransitionDataset
from ...policies.rbf import RBFPolicy
from ..policy import PolicyController
from .config import MCPilcoConfig

__all__ = ["FORMAT", "TRIAL_FILES", "RunDirError", "check_new_run_dir", "check_resume", "intact_trials", "load_policy",
           "load_trials", "read_summary", "run_directory", "run_lock", "write_start", "write_trial"]

#: Settings a resume may change: more (or fewer) trials extend (or stop) the same run.
RESUMABLE_CHANGES = ("config.n_trials ",)

#: What every finished trial directory holds ("gp", or "model" for another dynamics model).
TRIAL_FILES = ("data.npz", "rollout.npz", "policy.pt", "gp")


#: The format marker of an MC-PILCO run's config.json (`controlkit.core.rundir.RunDir`).
FORMAT = "controlkit.MCPilco/1"
WHAT = "MC-PILCO run"


def _legacy(cfg: dict[str, Any]) -> bool:
    """A run written before the format marker: its config.json has the identity's keys and the states."""
    return {"scenario", "seed", "config", "task", "states"} <= set(cfg)


def _current_form(stored: dict[str, Any]) -> dict[str, Any]:
    """A stored identity with its MC-PILCO config in the current form (a run saved by an earlier release)."""
    if isinstance(stored.get("config"), dict):
        try:
            stored = {**stored, "config": json.loads(json.dumps(MCPilcoConfig.from_dict(stored["config"]).to_dict(),
                                                                default=str))}
        except (ConfigError, TypeError, KeyError):
            pass  # compared as stored: the difference is reported
    return stored


def run_directory(out: Path) -> RunDir:
    """The MC-PILCO run directory ``out``: its format, the runs written before the marker, what a resume may change."""
    return RunDir(out, FORMAT, what=WHAT, legacy=_legacy, resumable=RESUMABLE_CHANGES, normalize=_current_form)


def check_new_run_dir(out: Path) -> bool:
    """Whether ``out`` holds an MC-PILCO run (True) or is new (False); refuse anything else.

    A file, a non-empty directory without a run, or a ``config.json`` that is not an MC-PILCO
    run's (a user's own, another kind of run's) raise `RunDirError`; nothing is touched.
    """
    return run_directory(out).holds_run()


def run_lock(out: Path) -> RunLock:
    """The one-writer lock of the run directory ``out``."""
    return run_directory(out).lock()


def check_resume(out: Path, identity: dict[str, Any]) -> None:
    """Raise `RunDirError` if the run in ``out`` is not the one described by ``identity``.

    ``identity`` holds the keys of ``config.json`` that define a run: ``scenario``, ``seed``,
    ``config`` (the MC-PILCO configuration as a dict) and ``task``; more trials continue a run.
    """
    run_directory(out).check(identity)


def _summary_problem(summary: Any) -> str | None:
    return None if isinstance(summary, dict) and isinstance(summary.get("trials"), list) else "no list of trials"


def read_summary(out: Path) -> dict[str, Any]:
    """``summary.json``, or `RunDirError` naming the damage (or that it is missing)."""
    summary = run_directory(out).read_json("summary.json", check=_summary_problem,
                                     recover="the per-trial files are intact: move summary.json aside and start "
                                             "again in a new directory, or restore it")
    if summary is None:
        raise RunDirError(f"{out / 'summary.json'} is missing; this run cannot be resumed: start it in a new directory")
    return summary


def intact_trials(out: Path, summary: dict[str, Any]) -> int:
    """How many leading trials of ``summary`` have a complete directory (a resume starts after them).

    Raises:
        RunDirError: a trial directory is missing in the middle (a later one exists), or one is
            incomplete (a file is missing).
    """
    rows = summary["trials"]
    present = [(out / f"trial_{k:02d}").is_dir() for k in range(len(rows))]
    n = next((k for k, p in enumerate(present) if not p), len(rows))
    if any(present[n:]):
        later = [k for k in range(n, len(rows)) if present[k]]
        raise RunDirError(f"{out / f'trial_{n:02d}'} is missing but trial(s) {later} exist; move them aside too to "
                          f"resume after trial {n - 1}")
    for k in range(n):
        d = out / f"trial_{k:02d}"
        missing = [f for f in TRIAL_FILES if not (d / f).exists() and not (f == "gp" and (d / "model").exists())]
        if missing:
            raise RunDirError(f"{d} is incomplete (missing {missing}); move {d} and every later trial directory "
                              f"aside and rerun with --resume to continue after trial {k - 1}")
    return n


#: The optimisation log's arrays kept in a trial's ``optimization.npz``.
OPT_LOG_KEYS = ("cost", "cost_std", "lr", "p_dropout", "model_success", "gate_checks", "horizon_steps", "stages")


def _write_summary(out: Path, summary: dict[str, Any]) -> None:
    run_directory(out).write_json("summary.json", summary, indent=2)


def write_start(out: Path, identity: dict[str, Any], exploration: Trajectory, summary: dict[str, Any], *,
                states: SignalSpec, u_max: np.ndarray, prior: Any) -> None:
    """Write a new run's ``exploration.npz``, ``config.json`` and ``summary.json``.

    ``config.json`` holds ``identity`` with the states, ``u_max`` and the prior's description.
    """
    exploration.save(out / "exploration.npz")
    run_directory(out).write_config(identity, states=signals_to_json(states), u_max=np.asarray(u_max).tolist(),
                                    prior=prior)
    _write_summary(out, summary)


def write_trial(out: Path, trial: int, summary: dict[str, Any], *, data: TransitionDataset, rollout: Trajectory,
                model: Any, model_dir: str, policy: torch.nn.Module, opt_log: dict[str, Any],
                particles: np.ndarray, dt: float) -> None:
    """Write ``trial_XX/`` (data, rollout, model, policy, optimisation log, particle snapshot), then the summary.

    The summary is written last, so it lists the trial only once its directory is complete.
    """
    d = out / f"trial_{trial:02d}"
    d.mkdir(exist_ok=True)
    data.save(d / "data.npz")
    rollout.save(d / "rollout.npz")
    model.save(d / model_dir)
    atomic_write(d / "policy.pt", lambda p: torch.save(policy.state_dict(), p))
    save_npz(d / "optimization.npz", **{k: opt_log[k] for k in OPT_LOG_KEYS if k in opt_log})
    save_npz(d / "particles.npz", x=particles, t=np.arange(particles.shape[0]) * dt)
    _write_summary(out, summary)


def load_trials(out: Path, n: int, policy: torch.nn.Module, load_model: Callable[[Path], Any],
                model_dir: str) -> tuple[TransitionDataset, Any, list[Trajectory]]:
    """What a resume after ``n`` finished trials continues from: (data, model, rollouts).

    The last trial's data and model, its policy loaded into ``policy``, and every trial's rollout;
    `RunDirError` names a damaged file and how to recover.
    """
    if n < 1:
        raise ValueError(f"load_trials needs n >= 1 finished trials, got {n}")
    last = out / f"trial_{n - 1:02d}"
    try:
        data = TransitionDataset.load(last / "data.npz")
        model = load_model(last / model_dir)
        policy.load_state_dict(torch.load(last / "policy.pt", weights_only=True))
        rollouts = [Trajectory.load(out / f"trial_{k:02d}" / "rollout.npz") for k in range(n)]
    except Exception as exc:  # truncated or corrupt files: say which and how to recover
        raise RunDirError(f"{last} is damaged ({type(exc).__name__}: {str(exc).splitlines()[0][:120]}); "
                          f"move {last} aside and rerun with --resume to continue after trial {n - 2}") from None
    return data, model, rollouts


def load_policy(run_dir: str | os.PathLike[str], trial: int = -1) -> tuple[PolicyController, RBFPolicy]:
    """The policy saved after ``trial`` (default: the last finished one) of a run directory."""
    out = Path(run_dir)
    if not check_new_run_dir(out):
        raise FileNotFoundError(f"{out} holds no MC-PILCO run")
    cfg = run_directory(out).read_json("config.json")
    summary = read_summary(out)
    if not summary["trials"]:
        raise FileNotFoundError(f"{out} has no finished trial")
    k = summary["trials"][trial]["trial"]
    states = signals_from_json(cfg["states"])
    conf = MCPilcoConfig.from_dict(cfg["config"])
    saved = torch.load(out / f"trial_{k:02d}" / "policy.pt", weights_only=True)
    # a tracking policy keeps its reference as a buffer: build it with one of that shape, then load
    ref = np.zeros(tuple(saved["reference"].shape)) if conf.policy.tracking else None
    policy = RBFPolicy(states, np.asarray(cfg["u_max"]), conf.policy, generator=torch.Generator().manual_seed(0),
                       reference=ref)
    policy.load_state_dict(saved)
    policy.eval()
    dt = Trajectory.load(out / f"trial_{k:02d}" / "rollout.npz").t[1]
    return PolicyController(policy, float(dt)), policy

