"""Build a `Scenario` into the parts a run needs: plant, simulator, task and estimator.

>>> from controlkit.scenarios import build
>>> built = build("qube/balance")            # doctest: +SKIP
>>> traj = rollout(built.sim, controller, built.task, estimator=built.make_estimator())  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .core.errors import ConfigError
from .core.measurement import MeasurementModel
from .core.plant import DiscretizationSpec, SymbolicPlant
from .core.registry import make_plant, make_task
from .core.scenario import Scenario, load_scenario
from .core.task import Task
from .sim.simulator import Simulator

__all__ = ["BuiltScenario", "build", "make_simulator"]


@dataclass
class BuiltScenario:
    """A scenario's plant, simulator and task (the task carries the scenario's success rule).

    Attributes:
        scenario: The settings it was built from.
        plant: The nominal plant: the model a controller may use (LQR design, inverse dynamics).
        sim: The simulator (`SimulatorProtocol`) of the true plant: the nominal one with the
            scenario's ``plant_changes``, so a mismatch experiment is one setting.
        task: The task, ``dt`` equal to ``sim.dt``.
        make_estimator: A fresh estimator for one episode, or None when every state is measured.
    """

    scenario: Scenario
    plant: Any
    sim: Any
    task: Task
    make_estimator: Callable[[], Any] | None

    def estimator(self) -> Any:
        """A fresh estimator (None when every state is measured and none is configured)."""
        return None if self.make_estimator is None else self.make_estimator()


def _spec(plant: SymbolicPlant, sc: Scenario, dt: float) -> DiscretizationSpec:
    if sc.scheme == "reference":
        try:
            ref = plant.reference()
        except NotImplementedError:
            raise ConfigError(f"scenario {sc.name!r}: {type(plant).__name__} has no reference simulator; "
                              "give the scenario a scheme (rk4, cvodes, ...)") from None
        return DiscretizationSpec(dt=dt, scheme=ref.scheme, substeps=sc.substeps or ref.substeps,
                                  input_map=ref.input_map, input_map_name=ref.input_map_name,
                                  abstol=ref.abstol, reltol=ref.reltol)
    return DiscretizationSpec(dt=dt, scheme=sc.scheme, substeps=sc.substeps or 1)


def make_simulator(plant: Any, sc: Scenario, dt: float, measurement: MeasurementModel) -> Any:
    """The simulator of ``plant`` at control period ``dt``.

    A plant that builds its own simulator (``plant.make_simulator(dt=..., measurement=...)``, the
    MuJoCo plants) is asked to; a CasADi plant gets a `Simulator` with the scenario's scheme.
    """
    own = getattr(plant, "make_simulator", None)
    if callable(own):
        if sc.scheme != "reference" or sc.substeps is not None:
            raise ConfigError(f"scenario {sc.name!r}: {type(plant).__name__} is stepped by its own integrator; "
                              "leave scheme and substeps unset")
        return own(dt=dt, measurement=measurement)
    if not isinstance(plant, SymbolicPlant):
        raise ConfigError(f"scenario {sc.name!r}: {type(plant).__name__} is neither a SymbolicPlant nor has "
                          "make_simulator(dt=, measurement=)")
    return Simulator(plant, _spec(plant, sc, dt), measurement=measurement)


def _estimator_factory(sc: Scenario, meas: MeasurementModel, dt: float) -> Callable[[], Any] | None:
    if sc.estimator is None:
        return None
    from .estimators.kinematic import KinematicKalmanFilter
    from .estimators.lowpass import DifferentiatingFilter

    settings = dict(sc.estimator_settings)
    if sc.estimator == "fd-lowpass":
        bad = sorted(set(settings) - {"cutoff_hz", "order"})
        if bad:
            raise ConfigError(f"scenario {sc.name!r}: unknown fd-lowpass setting(s) {bad}; expected cutoff_hz, order")
        cutoff = float(settings.get("cutoff_hz", 0.25 / dt))
        order = int(settings.get("order", 1))
        DifferentiatingFilter.finite_difference_lowpass(meas, dt, cutoff, order)  # checks now, not in a cell
        return lambda: DifferentiatingFilter.finite_difference_lowpass(meas, dt, cutoff, order)
    bad = sorted(set(settings) - {"accel_std", "v0_std"})
    if bad:
        raise ConfigError(f"scenario {sc.name!r}: unknown kalman setting(s) {bad}; expected accel_std, v0_std")
    KinematicKalmanFilter(meas, dt, **settings)
    return lambda: KinematicKalmanFilter(meas, dt, **settings)


def build(scenario: Scenario | str) -> BuiltScenario:
    """Plant, simulator, task and estimator factory of ``scenario`` (a `Scenario` or a registered name).

    Raises:
        UnknownNameError: an unknown plant, task, variant or state name.
        ConfigError: settings that do not fit together (an unmeasured state and no estimator ...).
    """
    sc = load_scenario(scenario) if isinstance(scenario, str) else scenario
    if callable(sc.plant):
        if sc.variant is not None or sc.plant_changes:
            raise ConfigError(f"scenario {sc.name!r}: variant and plant_changes need a registered plant name")
        plant = true_plant = sc.plant()
    else:
        plant = make_plant(sc.plant, sc.variant)
        true_plant = make_plant(sc.plant, sc.variant, **dict(sc.plant_changes)) if sc.plant_changes else plant
    kwargs = dict(sc.task_kwargs)
    if sc.dt is not None:
        kwargs.setdefault("dt", sc.dt)
    try:
        task = make_task(sc.task, **kwargs) if isinstance(sc.task, str) else sc.task(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"scenario {sc.name!r}: task {sc.task!r} does not take these settings: {exc}") from None
    if not isinstance(task, Task):
        raise ConfigError(f"scenario {sc.name!r}: the task factory returned {type(task).__name__}, not a Task")
    if sc.success is not None:
        task = dataclasses.replace(task, success=sc.success)
    meas = MeasurementModel(plant.states, sc.measured, noise_std=sc.noise_std)
    if not meas.is_full_state and sc.estimator is None:
        raise ConfigError(f"scenario {sc.name!r} measures only {list(meas.measured)}; name an estimator "
                          f"(one of fd-lowpass, kalman)")
    sim = make_simulator(true_plant, sc, task.dt, meas)
    if abs(sim.dt - task.dt) > 1e-12 * task.dt:
        raise ConfigError(f"scenario {sc.name!r}: the simulator's dt {sim.dt} s differs from the task's {task.dt} s")
    if task.nx != sim.nx:
        raise ConfigError(f"scenario {sc.name!r}: task {task.name!r} has {task.nx} states, the plant {sim.nx}")
    return BuiltScenario(sc, plant, sim, task, _estimator_factory(sc, meas, task.dt))
