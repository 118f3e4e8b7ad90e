"""The closed loop, in one place: measure -> estimate -> act -> step."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .core.contracts import Controller, SimulatorProtocol
from .core.errors import ConfigError, NonFiniteError, ShapeError
from .core.progress import progress as progress_bar
from .core.task import Task
from .core.trajectory import Trajectory
from .estimators.base import Estimator

__all__ = ["Controller", "Estimator", "rollout"]


def rollout(
    sim: SimulatorProtocol,
    controller: Controller,
    task: Task,
    *,
    rng: np.random.Generator | None = None,
    seed: int | None = None,
    x0: ArrayLike | None = None,
    estimator: Estimator | None = None,
    clip_inputs: bool = True,
    progress: bool = False,
    latency: str | float | None = None,
) -> Trajectory:
    """Run one closed-loop episode of ``task`` on ``sim`` with ``controller``.

    Each step k: y_k = measure(x_k); x_hat_k = estimator.update(y_k, u_{k-1}) (or y_k when no
    estimator and all states are measured); u_k = controller(t_k, x_hat_k), clipped to the task's
    input box when ``clip_inputs``; x_{k+1} = sim.step(x_k, u_k).

    The wall-clock seconds of every controller call are recorded (``Trajectory.compute_s``), and
    so is the controller's ``step_info`` dict after each call, if it has one (``Trajectory.info``,
    one array per key: solver status, iterations, ``failed`` ...).

    Args:
        sim: The simulator (`SimulatorProtocol`: the CasADi `Simulator`, the MuJoCo simulator).
        controller: The controller; ``reset(seed=seed)`` is called first.
        task: Timing, initial-state distribution, cost and constraints. ``task.dt`` must equal
            ``sim.dt``.
        rng: Random generator for x0, noise; default ``np.random.default_rng(0)`` (the trajectory's
            ``meta["rng"]`` then says so).
        seed: Passed to ``controller.reset(seed=...)`` (the controller's own randomness).
        x0: Initial state (nx,); drawn from ``task.initial_state`` when omitted.
        estimator: Optional state estimator; required when not every state is measured.
        clip_inputs: Clip u to ``task.constraints`` (u_low, u_high).
        progress: Show a progress bar.
        latency: Account for the controller's compute time, resolved to control periods (the
            applied inputs are ``Trajectory.u``; ``meta["latency"]`` says which model ran):

            * None: every input acts at once (the controller is free);
            * ``"measured"``: a call that fits in its control period acts at once; a call that
              takes c > dt overruns: the previous input is held for ceil(c / dt) - 1 more periods,
              its input acts after them, and the controller is not called on the samples it was
              busy (their ``compute_s`` is NaN) — a single-threaded real-time loop;
            * a number d ≥ 0 (seconds, a multiple of dt): every input acts d later, the previous
              one held meanwhile (the inputs before the first are zero) — a fixed input delay.

    Returns:
        A `Trajectory` with t (T+1,), x (T+1, nx), u (T, nu), y, x_hat, compute_s (T,), the
        controller's per-step info and, if the task has a cost, the stage costs (T,).

    Raises:
        ConfigError: ``task.dt`` differs from ``sim.dt``.
        ShapeError / NonFiniteError: the controller returned a wrong-shaped or non-finite input.
        DivergenceError: the state became non-finite.
    """
    _check_loop(sim, task, estimator)
    if not (callable(controller) and callable(getattr(controller, "reset", None))):
        raise ConfigError(f"controller must be a Controller (callable as u = c(t, x), with reset()), got "
                          f"{type(controller).__name__}")
    timing = _Latency(latency, task.dt)
    rng_note = "default_rng(0): no generator was given" if rng is None else "given"
    rng = np.random.default_rng(0) if rng is None else rng
    T, nx, nu = task.n_steps, sim.nx, sim.nu
    x = sim.reset(task.initial_state.sample(rng) if x0 is None else x0)
    X = np.empty((T + 1, nx))
    Xh = np.empty((T + 1, nx))
    Y = np.empty((T + 1, sim.measurement.ny))
    U = np.empty((T, nu))
    compute_s = np.empty(T)
    infos: list[dict[str, Any]] = []
    cost = np.empty(T) if task.cost is not None else None
    controller.reset(seed=seed)
    if estimator is not None:
        estimator.reset(x.copy())
    u_prev = np.zeros(nu)
    lo, hi = task.constraints.u_low, task.constraints.u_high
    box = (lo, hi) if clip_inputs and lo is not None else None
    X[0] = x
    for k in progress_bar(range(T + 1), enabled=progress, desc=f"rollout {task.name}", leave=False):
        y = sim.measure(x, rng)
        Y[k] = y
        x_hat = estimator.update(y, u_prev) if estimator is not None else y
        Xh[k] = x_hat
        if k == T:
            break
        if timing.busy(k):  # still computing the call of an earlier sample
            compute_s[k] = np.nan
            if infos:
                infos.append({})
        else:
            compute_s[k] = _call(controller, k, x_hat, task.dt, nu, timing, infos, box)
        u = timing.acting(k, u_prev)  # the input acting from this sample on (held until the next one)
        U[k] = u
        if cost is not None:
            cost[k] = float(task.cost.at(k).numpy(x, u))
        x = sim.step(x, u, rng)
        X[k + 1] = x
        u_prev = u
    return Trajectory(t=np.arange(T + 1) * task.dt, x=X, u=U, y=Y, x_hat=Xh, cost=cost, compute_s=compute_s,
                      info=_stack_info(infos, T), state_names=tuple(sim.state_names),
                      input_names=tuple(sim.input_names),
                      meta={**_meta(sim, task), "rng": rng_note, **timing.meta()})


def _check_loop(sim: SimulatorProtocol, task: Task, estimator: Estimator | None) -> None:
    """The closed loop's parts fit together: the same dt and state size, an estimator where one is needed."""
    if not isinstance(task, Task):
        raise ConfigError(f"task must be a controlkit Task, got {type(task).__name__}")
    if not np.isclose(task.dt, sim.dt, rtol=1e-12, atol=0):
        raise ConfigError(f"task.dt={task.dt} s differs from sim.dt={sim.dt} s; build the simulator with dt=task.dt")
    if task.nx != sim.nx:
        raise ShapeError(f"task {task.name!r} has nx={task.nx}, the simulator has nx={sim.nx} "
                         f"(states {list(sim.state_names)})")
    if estimator is None and not sim.measurement.is_full_state:
        raise ConfigError(f"only {sim.measurement.measured} are measured; pass an estimator")


def _call(controller: Controller, k: int, x_hat: np.ndarray, dt: float, nu: int, timing: _Latency,
          infos: list[dict[str, Any]], box: tuple[Any, Any] | None) -> float:
    """One timed controller call at sample k: its checked (and clipped) input handed to ``timing``; its seconds."""
    t0 = time.perf_counter()
    u = controller(k * dt, np.array(x_hat))
    spent = time.perf_counter() - t0
    info = getattr(controller, "step_info", None)
    if info is not None:
        infos.append(dict(info))
    u = _checked_input(u, nu, k, dt)
    timing.schedule(k, np.clip(u, *box) if box is not None else u, spent)
    return spent


def _checked_input(u: Any, nu: int, k: int, dt: float) -> np.ndarray:
    """The controller's output as a finite (nu,) vector, or the error that names the step."""
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    if u.shape != (nu,):
        raise ShapeError(f"controller returned shape {u.shape} at step {k}, expected ({nu},)")
    if not np.all(np.isfinite(u)):
        raise NonFiniteError(f"controller returned non-finite input {u.tolist()} at step {k} (t={k * dt:g} s)")
    return u


class _Latency:
    """When each computed input starts acting (`rollout`'s ``latency``), resolved to control periods."""

    def __init__(self, latency: str | float | None, dt: float) -> None:
        self.latency, self.dt = latency, dt
        self.pending: dict[int, np.ndarray] = {}  # step -> the input that starts acting then
        self.busy_until = 0  # "measured": the first step the controller is free again
        if latency is None or latency == "measured":
            self.delay = 0
            return
        if isinstance(latency, bool) or not isinstance(latency, (int, float)) or not math.isfinite(latency) \
                or latency < 0:
            raise ConfigError(f"latency must be None, 'measured' or a delay in seconds >= 0, got {latency!r}")
        self.delay = round(latency / dt)
        if abs(self.delay * dt - latency) > 1e-9 * max(1.0, latency):
            raise ConfigError(f"a fixed latency is a whole number of control periods: {latency} s is not a "
                              f"multiple of dt = {dt} s")

    def busy(self, k: int) -> bool:
        """Whether the controller is still computing at sample k (``"measured"`` overruns)."""
        return k < self.busy_until

    def schedule(self, k: int, u: np.ndarray, compute_s: float) -> None:
        """The input computed at sample k, which took ``compute_s``: when it starts acting."""
        if self.latency == "measured":
            extra = max(0, math.ceil(compute_s / self.dt - 1e-12) - 1)
            self.busy_until = k + 1 + extra
            self.pending[k + extra] = u
        else:
            self.pending[k + self.delay] = u

    def acting(self, k: int, held: np.ndarray) -> np.ndarray:
        """The input that acts from sample k on: a newly due one, else ``held``."""
        return self.pending.pop(k, held)

    def meta(self) -> dict[str, Any]:
        """What the trajectory records of the model (nothing without one)."""
        if self.latency is None:
            return {}
        return {"latency": "measured" if self.latency == "measured" else f"{self.delay} control periods"}


def _meta(sim: SimulatorProtocol, task: Task) -> dict[str, Any]:
    """What metrics need to know of the states: which are angles, which are positions."""
    st = sim.states
    derivs = {v for _, v in st.velocity_pairs()}
    return {"task": task.name, "angle_states": [st.names[i] for i in st.angles],
            "position_states": [n for i, n in enumerate(st.names) if i not in derivs]}


def _stack_info(infos: list[dict[str, Any]], T: int) -> dict[str, np.ndarray]:
    """Per-step info dicts -> one array (T,) per key; steps without a key get NaN (or "")."""
    if len(infos) != T or not infos:
        return {}
    keys = sorted({k for d in infos for k in d})
    out: dict[str, np.ndarray] = {}
    for key in keys:
        vals = [d.get(key) for d in infos]
        if all(isinstance(v, (bool, np.bool_)) for v in vals):
            out[key] = np.array(vals, dtype=bool)
        elif all(v is None or isinstance(v, (int, float, np.integer, np.floating, bool)) for v in vals):
            out[key] = np.array([np.nan if v is None else float(v) for v in vals])
        else:
            out[key] = np.array(["" if v is None else str(v) for v in vals])
    return out


