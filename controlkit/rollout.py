"""The closed loop, in one place: measure -> estimate -> act -> step."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from .core.errors import ConfigError, NonFiniteError, ShapeError
from .core.task import Task
from .core.trajectory import Trajectory
from .estimators.base import Estimator
from .sim.simulator import Simulator

__all__ = ["Controller", "Estimator", "rollout"]


class Controller(Protocol):
    """Anything with ``reset()`` and ``__call__(t, x_hat) -> u``."""

    def reset(self) -> None:
        """Clear internal state (warm starts, integrators) before an episode."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input (nu,) for the estimate x_hat (nx,) at time t [s]."""
        ...


def rollout(
    sim: Simulator,
    controller: Controller,
    task: Task,
    *,
    rng: np.random.Generator | None = None,
    x0: ArrayLike | None = None,
    estimator: Estimator | None = None,
    clip_inputs: bool = True,
    progress: bool = False,
) -> Trajectory:
    """Run one closed-loop episode of ``task`` on ``sim`` with ``controller``.

    Each step k: y_k = measure(x_k); x_hat_k = estimator.update(y_k, u_{k-1}) (or y_k when no
    estimator and all states are measured); u_k = controller(t_k, x_hat_k), clipped to the task's
    input box when ``clip_inputs``; x_{k+1} = sim.step(x_k, u_k).

    Args:
        sim: The simulator (plant + discretisation + measurement model).
        controller: The controller; ``reset()`` is called first.
        task: Timing, initial-state distribution, cost and constraints. ``task.dt`` must equal
            ``sim.dt``.
        rng: Random generator for x0, noise; default ``np.random.default_rng(0)``.
        x0: Initial state (nx,); drawn from ``task.initial_state`` when omitted.
        estimator: Optional state estimator; required when not every state is measured.
        clip_inputs: Clip u to ``task.constraints`` (u_low, u_high).
        progress: Show a progress bar.

    Returns:
        A `Trajectory` with t (T+1,), x (T+1, nx), u (T, nu), y, x_hat and, if the task has a
        cost, the stage costs (T,).

    Raises:
        ConfigError: ``task.dt`` differs from ``sim.dt``.
        ShapeError / NonFiniteError: the controller returned a wrong-shaped or non-finite input.
        DivergenceError: the state became non-finite.
    """
    plant = sim.plant
    if not np.isclose(task.dt, sim.dt, rtol=1e-12, atol=0):
        raise ConfigError(f"task.dt={task.dt} s differs from sim.dt={sim.dt} s; build the simulator with dt=task.dt")
    if task.nx != plant.nx:
        raise ShapeError(f"task {task.name!r} has nx={task.nx}, plant {type(plant).__name__} has nx={plant.nx}")
    if estimator is None and not sim.measurement.is_full_state:
        raise ConfigError(f"only {sim.measurement.measured} are measured; pass an estimator")
    rng = np.random.default_rng(0) if rng is None else rng
    T = task.n_steps
    x = plant.complete_state(task.initial_state.sample(rng) if x0 is None else x0)
    X = np.empty((T + 1, plant.nx))
    Xh = np.empty((T + 1, plant.nx))
    Y = np.empty((T + 1, sim.measurement.ny))
    U = np.empty((T, plant.nu))
    cost = np.empty(T) if task.cost is not None else None
    controller.reset()
    if estimator is not None:
        estimator.reset(x.copy())
    u_prev = np.zeros(plant.nu)
    lo, hi = task.constraints.u_low, task.constraints.u_high
    X[0] = x
    for k in tqdm(range(T + 1), disable=not progress, desc=f"rollout {task.name}", leave=False):
        y = sim.measure(x, rng)
        Y[k] = y
        x_hat = estimator.update(y, u_prev) if estimator is not None else y
        Xh[k] = x_hat
        if k == T:
            break
        u = np.asarray(controller(k * task.dt, np.array(x_hat)), dtype=np.float64).reshape(-1)
        if u.shape != (plant.nu,):
            raise ShapeError(f"controller returned shape {u.shape} at step {k}, expected ({plant.nu},)")
        if not np.all(np.isfinite(u)):
            raise NonFiniteError(f"controller returned non-finite input {u.tolist()} at step {k} (t={k * task.dt:g} s)")
        if clip_inputs and lo is not None:
            u = np.clip(u, lo, hi)
        U[k] = u
        if cost is not None:
            cost[k] = float(task.cost.at(k).numpy(x, u))
        x = sim.step(x, u, rng)
        X[k + 1] = x
        u_prev = u
    return Trajectory(t=np.arange(T + 1) * task.dt, x=X, u=U, y=Y, x_hat=Xh, cost=cost,
                      state_names=plant.state_names, input_names=plant.input_names,
                      meta={"task": task.name})


