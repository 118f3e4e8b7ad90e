"""The contracts every controller, learner and simulator satisfies (structural protocols).

* `Controller`: ``reset(*, seed=None)`` before an episode, ``__call__(t, x_hat) -> u`` every step.
  A controller may expose ``step_info``, a dict of scalars about its last call (solver status,
  iterations, solve seconds, ``failed``); `controlkit.rollout` records it per step, next to the
  wall-clock seconds of every call, which it measures itself.
* `Learner`: a controller that needs data first (MC-PILCO, learned-model MPC, model-free RL):
  ``fit(sim, task, *, rng, run_dir=None, progress=True) -> (Controller, LearnReport)``.
* `SimulatorProtocol`: what `rollout` steps: the CasADi `controlkit.sim.Simulator` and the MuJoCo
  simulator of ``plants`` both satisfy it.
* `ControllerFactory`: ``(plant, sim, task, rng) -> Controller``, how `controlkit.compare` builds a
  plain controller from a scenario without the caller re-deriving equilibria or weights.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .measurement import MeasurementModel
from .signals import SignalSpec

__all__ = ["Controller", "ControllerFactory", "LearnReport", "Learner", "PlantSimulator", "SimulatorProtocol"]


@runtime_checkable
class Controller(Protocol):
    """Anything with ``reset(*, seed=None)`` and ``__call__(t, x_hat) -> u``."""

    def reset(self, *, seed: int | None = None) -> None:
        """Clear internal state (warm starts, integrators, random streams) before an episode.

        Args:
            seed: Seed of the controller's own randomness (exploration noise, sampling MPC); None
                keeps the controller's default, so that two episodes are the same.
        """

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input (nu,) for the estimate x_hat (nx,) at time t [s]."""
        ...


@runtime_checkable
class SimulatorProtocol(Protocol):
    """A discrete-time plant: ``x_{k+1} = step(x_k, u_k)``, ``y_k = measure(x_k)``.

    Attributes:
        dt: Control period [s].
        nx: State dimension.
        nu: Input dimension.
        states: The state signals (names, units, which are angles, which are derivatives).
        state_names: Names of the state columns.
        input_names: Names of the input columns.
        measurement: Which states are measured, with what noise.
    """

    dt: float
    nx: int
    nu: int
    states: SignalSpec
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    measurement: MeasurementModel

    def reset(self, x0: ArrayLike) -> NDArray[np.float64]:
        """The checked, completed initial state (nx,) of an episode starting at ``x0``."""
        ...

    def step(self, x: ArrayLike, u: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Next state (nx,) from x under the input u held for ``dt``."""
        ...

    def measure(self, x: ArrayLike, rng: np.random.Generator | None = None) -> NDArray[np.float64]:
        """Measurement (ny,) of x."""
        ...


class PlantSimulator:
    """The sizes, names and initial-state check of `SimulatorProtocol`, read off ``self.plant``.

    A simulator that wraps a plant (the CasADi `Simulator`, the MuJoCo simulator) inherits these and
    adds ``dt``, ``measurement``, ``step`` and ``measure``.
    """

    plant: Any

    @property
    def nx(self) -> int:
        """State dimension."""
        return self.plant.nx

    @property
    def nu(self) -> int:
        """Input dimension."""
        return self.plant.nu

    @property
    def states(self) -> SignalSpec:
        """The plant's state signals (names, units, angle flags, derivatives)."""
        return self.plant.states

    @property
    def state_names(self) -> tuple[str, ...]:
        """State names."""
        return self.plant.state_names

    @property
    def input_names(self) -> tuple[str, ...]:
        """Input names."""
        return self.plant.input_names

    def reset(self, x0: ArrayLike) -> NDArray[np.float64]:
        """The checked initial state (nx,), completed by the plant (hidden states, e.g. plate angles)."""
        return self.plant.complete_state(x0)


@dataclass
class LearnReport:
    """What a learner did to produce its controller.

    Attributes:
        interaction_s: Seconds of plant interaction used (simulated time of every rollout).
        plant_steps: Number of plant steps used.
        wall_s: Wall-clock seconds of ``fit``.
        trials: Per-trial (or per-iteration) records, JSON-ready dicts.
        extra: Anything else a learner wants to hand back (its model, its run directory).
        evaluations: Periodic evaluations during learning (``plant_steps``, ``return`` ...), JSON-ready.
        stopped: Why learning stopped before its schedule ended (``"wall budget"``: the
            `controlkit.core.budget` budget was spent); None when it ran to the end.
    """

    interaction_s: float
    plant_steps: int
    wall_s: float
    trials: list[dict[str, Any]] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    stopped: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (``extra`` is left out: it may hold models)."""
        return {"interaction_s": float(self.interaction_s), "plant_steps": int(self.plant_steps),
                "wall_s": float(self.wall_s), "trials": list(self.trials),
                "evaluations": list(self.evaluations), "stopped": self.stopped}


@runtime_checkable
class Learner(Protocol):
    """A controller that is learned from interaction with the simulator first."""

    def fit(self, sim: Any, task: Any, *, rng: np.random.Generator, run_dir: Any = None,
            progress: bool = True) -> tuple[Controller, LearnReport]:
        """Learn on ``sim`` for ``task``; return the deployed controller and what it cost."""
        ...


ControllerFactory = Callable[[Any, Any, Any, np.random.Generator], Controller]
