"""Metrics: pure functions ``(Trajectory, Task) -> float``, in one registry.

Each metric has a name (its column in `controlkit.compare` results), a unit and a direction
(``"lower"`` or ``"higher"`` is better). A metric that does not apply to a run (no reward, no
success rule, no reference) is NaN, never a stand-in number.

>>> from controlkit.metrics import METRICS, evaluate
>>> sorted(METRICS)[:3]
['compute_max_s', 'compute_median_s', 'compute_p95_s']

Learners add two facts that are not functions of one trajectory: ``interaction_s`` (plant time
used to learn) and ``train_wall_s`` (wall-clock of ``fit``); `controlkit.compare` records them
from the learner's `LearnReport` under those names (`LEARNER_METRICS`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from .core.errors import ConfigError, unknown_name
from .core.task import Task
from .core.trajectory import Trajectory

__all__ = ["LEARNER_METRICS", "METRICS", "WALL_CLOCK", "Metric", "evaluate", "register_metric"]


@dataclass(frozen=True)
class Metric:
    """A named metric.

    Attributes:
        name: Registry key and column name.
        fn: ``(Trajectory, Task) -> float``.
        unit: Unit of the value ("" for none).
        better: ``"lower"`` or ``"higher"``.
        description: One line.
    """

    name: str
    fn: Callable[[Trajectory, Task], float]
    unit: str
    better: str
    description: str

    def __call__(self, traj: Trajectory, task: Task) -> float:
        """The metric's value on one run."""
        return float(self.fn(traj, task))


METRICS: dict[str, Metric] = {}

#: Per-cell facts of learners (from their `LearnReport`), with unit and direction.
LEARNER_METRICS: dict[str, tuple[str, str, str]] = {
    "interaction_s": ("s", "lower", "plant time used to learn (exploration and every trial)"),
    "train_wall_s": ("s", "lower", "wall-clock seconds of the learner's fit"),
}


def register_metric(name: str, fn: Callable[[Trajectory, Task], float], *, unit: str = "",
                    better: str = "lower", description: str = "") -> Metric:
    """Add a metric to `METRICS` (``better`` is ``"lower"`` or ``"higher"``); returns it."""
    if better not in ("lower", "higher"):
        raise ConfigError(f"better must be 'lower' or 'higher', got {better!r}")
    if name in LEARNER_METRICS:
        raise ConfigError(f"{name!r} is a learner fact recorded by compare(); choose another name")
    m = Metric(name, fn, unit, better, description)
    METRICS[name] = m
    return m


def _metric(name: str, *, unit: str = "", better: str = "lower", description: str = ""):
    def deco(fn):
        register_metric(name, fn, unit=unit, better=better, description=description)
        return fn
    return deco


@_metric("total_cost", description="sum of the task's stage costs")
def total_cost(traj: Trajectory, task: Task) -> float:
    """Σ_k l(x_k, u_k) over the run (the recorded costs, else the task's cost evaluated)."""
    if traj.cost is not None:
        return float(np.sum(traj.cost))
    if task.cost is None:
        return math.nan
    return float(sum(float(task.cost.at(k).numpy(traj.x[k], traj.u[k])) for k in range(traj.n_steps)))


@_metric("task_reward", better="higher", description="sum of the task's reference reward")
def task_reward(traj: Trajectory, task: Task) -> float:
    """Σ_k r(x_k, u_k) of the task's reward (the reference simulator's), NaN without one."""
    if task.reward is None:
        return math.nan
    return float(np.sum(task.reward.numpy(traj.x[:-1], traj.u)))


@_metric("success", better="higher", description="1 if the task's success rule holds at the end, else 0")
def success(traj: Trajectory, task: Task) -> float:
    """1.0 / 0.0 by ``task.success``; NaN when the task has no rule."""
    if task.success is None:
        return math.nan
    return float(task.success(traj, task.reference))


@_metric("time_to_success", unit="s", description="first time from which the success condition holds to the end")
def time_to_success(traj: Trajectory, task: Task) -> float:
    """Seconds until the success condition holds for good; NaN without a rule or without success."""
    if task.success is None:
        return math.nan
    return float(task.success.time_to_success(traj, task.reference))


def _state_error(traj: Trajectory, target: np.ndarray) -> np.ndarray:
    e = traj.x[-1] - target
    for name in traj.meta.get("angle_states", ()):
        if name in traj.state_names:
            i = traj.state_names.index(name)
            e[i] = math.atan2(math.sin(e[i]), math.cos(e[i]))
    return e


@_metric("final_state_error", description="‖x_T - target‖₂, angle errors wrapped to (-π, π]")
def final_state_error(traj: Trajectory, task: Task) -> float:
    """Euclidean distance of the last state from the target (the reference's last row for tracking)."""
    target = task.reference[traj.n_steps] if task.reference is not None else task.target
    if target is None:
        return math.nan
    return float(np.linalg.norm(_state_error(traj, np.asarray(target, dtype=np.float64))))


@_metric("tracking_rmse", description="RMSE of the position states against the task's reference")
def tracking_rmse(traj: Trajectory, task: Task) -> float:
    """√(mean over samples and position states of (q - q_ref)²); NaN without a reference."""
    if task.reference is None:
        return math.nan
    names = traj.meta.get("position_states") or list(traj.state_names)
    idx = [traj.state_names.index(n) for n in names]
    err = traj.x[:, idx] - task.reference[: traj.x.shape[0], idx]
    return float(math.sqrt(np.mean(err**2)))


def _violation(traj: Trajectory, task: Task) -> np.ndarray | None:
    c = task.constraints
    if c.x_low is None:
        return None
    over = np.maximum(traj.x - c.x_high, 0.0)
    under = np.maximum(c.x_low - traj.x, 0.0)
    return np.where(np.isfinite(over), over, 0.0) + np.where(np.isfinite(under), under, 0.0)


@_metric("constraint_violation_max", description="largest excursion outside the task's state box")
def constraint_violation_max(traj: Trajectory, task: Task) -> float:
    """Max over samples and states of the distance outside [x_low, x_high]; NaN without a box."""
    v = _violation(traj, task)
    return math.nan if v is None else float(v.max())


@_metric("constraint_violation_integral", unit="·s", description="∫ Σ_i excursion_i dt outside the state box")
def constraint_violation_integral(traj: Trajectory, task: Task) -> float:
    """Σ_k Σ_i excursion_i(t_k) · dt (samples 0..T-1, each held for dt); NaN without a box."""
    v = _violation(traj, task)
    return math.nan if v is None else float(v[:-1].sum() * task.dt)


@_metric("input_energy", unit="u²·s", description="∫ ‖u‖² dt")
def input_energy(traj: Trajectory, task: Task) -> float:
    """Σ_k ‖u_k‖² · dt (zero-order hold)."""
    return float(np.sum(traj.u**2) * task.dt)


@_metric("max_abs_u", description="max |u| over steps and inputs")
def max_abs_u(traj: Trajectory, task: Task) -> float:
    """Largest absolute applied input."""
    return float(np.max(np.abs(traj.u))) if traj.u.size else math.nan


def _compute_quantile(traj: Trajectory, task: Task, q: float) -> float:
    """The ``q`` quantile of the timed controller calls' seconds; NaN when none was timed."""
    c = None if traj.compute_s is None else traj.compute_s[np.isfinite(traj.compute_s)]
    if c is None or c.size == 0:  # no call timed (NaN: a sample the controller was still busy on)
        return math.nan
    return float(np.quantile(c, q))


register_metric("compute_median_s", functools.partial(_compute_quantile, q=0.5), unit="s",
                description="median seconds per controller call")
register_metric("compute_p95_s", functools.partial(_compute_quantile, q=0.95), unit="s",
                description="95th percentile of seconds per call")
register_metric("compute_max_s", functools.partial(_compute_quantile, q=1.0), unit="s",
                description="slowest controller call")


@_metric("deadline_misses", description="controller calls that took longer than the control period (task.dt)")
def deadline_misses(traj: Trajectory, task: Task) -> float:
    """Calls whose measured compute time exceeds ``task.dt``: on a real loop at that rate they would be late."""
    if traj.compute_s is None or traj.compute_s.size == 0:
        return math.nan
    return float(np.sum(traj.compute_s > task.dt))


@_metric("failed_steps", description="steps whose controller reported a failed solve (info['failed'])")
def failed_steps(traj: Trajectory, task: Task) -> float:
    """Number of steps with ``info["failed"]`` true; 0 when the controller reports no failures."""
    f = traj.info.get("failed")
    return 0.0 if f is None else float(np.sum(f.astype(bool)))


def evaluate(traj: Trajectory, task: Task, names: Iterable[str] | None = None) -> dict[str, float]:
    """``{name: value}`` of the metrics ``names`` (default: every registered one) on one run."""
    names = list(METRICS) if names is None else list(names)
    out = {}
    for n in names:
        if n not in METRICS:
            raise unknown_name("metric", n, sorted(METRICS))
        out[n] = METRICS[n](traj, task)
    return out


#: The metrics that measure wall-clock time (they differ from run to run and machine to machine).
WALL_CLOCK = ("compute_median_s", "compute_p95_s", "compute_max_s", "deadline_misses")
