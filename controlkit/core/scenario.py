"""Scenarios: a plant, how it is simulated and sensed, a task and a success rule, under one name.

A `Scenario` is data: registry names and settings, so it can be written in a TOML file, sent to
a worker process and rebuilt there. `controlkit.scenarios.build` turns it into a plant, a
simulator, a task (with the scenario's success rule) and an estimator factory.

Scenarios are registered like plants and tasks: the ``controlkit.scenarios`` entry point group
(each entry a function returning a `Scenario`) plus `register_scenario` at run time.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from .entry_points import installed
from .errors import ConfigError, unknown_name
from .success import RegulationSuccess, SuccessCriterion, SuccessRule, TrackingSuccess

__all__ = ["ESTIMATORS", "Scenario", "available_scenarios", "load_scenario", "register_scenario", "scenario_from_dict"]

SCENARIO_GROUP = "controlkit.scenarios"
_runtime: dict[str, Callable[[], Scenario]] = {}

#: Estimators a scenario can name: finite differences + 1st-order Butterworth (cutoff in the
#: settings), the white-acceleration Kalman filter on the measured positions.
ESTIMATORS = ("fd-lowpass", "kalman")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One experiment setting that every controller is run on.

    Attributes:
        name: Registry key (``"qube/balance"``); the same string names its results and files.
        plant: Registered plant name, or a zero-argument factory returning a plant (a plant
            defined in user code, not registered anywhere).
        task: Registered task name, or a factory ``(**task_kwargs) -> Task``.
        variant: Plant variant.
        plant_changes: Parameter changes of the simulated (true) plant; controllers are built on the
            nominal plant, so this is a model-mismatch experiment.
        task_kwargs: Keyword arguments of the task factory (``dt``, ``duration`` ...).
        scheme: ``"reference"`` (the plant's reference simulator) or an integration scheme; ignored
            by MuJoCo plants (MuJoCo's own integrator).
        dt: Control period [s]; default: the task's.
        substeps: Integration sub-steps per control step; default: the scheme's.
        measured: Names of the measured states; None: all.
        noise_std: Measurement noise std (scalar or one per measured state).
        estimator: None, or one of `ESTIMATORS` (needed when not every state is measured).
        estimator_settings: Settings of the estimator (``cutoff_hz``; ``accel_std``).
        success: The success rule; None keeps the task's own.
        description: One line.
        latency: How the closed loop accounts for the controller's compute time (`rollout`'s
            ``latency``: None, ``"measured"`` or a fixed delay in seconds).
    """

    name: str
    plant: str | Callable[[], Any]
    task: str | Callable[..., Any]
    variant: str | None = None
    plant_changes: Mapping[str, float] = field(default_factory=dict)
    task_kwargs: Mapping[str, Any] = field(default_factory=dict)
    scheme: str = "reference"
    dt: float | None = None
    substeps: int | None = None
    measured: tuple[str, ...] | None = None
    noise_std: float | tuple[float, ...] = 0.0
    estimator: str | None = None
    estimator_settings: Mapping[str, Any] = field(default_factory=dict)
    success: SuccessRule | None = None
    description: str = ""
    latency: str | float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"a scenario needs a name, got {self.name!r}")
        if self.estimator is not None and self.estimator not in ESTIMATORS:
            raise unknown_name("estimator", self.estimator, ESTIMATORS)
        if self.dt is not None and not (isinstance(self.dt, (int, float)) and math.isfinite(self.dt) and self.dt > 0):
            raise ConfigError(f"scenario {self.name!r}: dt must be a number > 0, got {self.dt!r}")
        if self.substeps is not None and (not isinstance(self.substeps, int) or self.substeps < 1):
            raise ConfigError(f"scenario {self.name!r}: substeps must be an integer >= 1, got {self.substeps!r}")
        lat = self.latency
        if lat is not None and lat != "measured" and (isinstance(lat, bool) or not isinstance(lat, (int, float))
                                                      or not math.isfinite(lat) or lat < 0):
            raise ConfigError(f"scenario {self.name!r}: latency must be 'measured' or a delay in seconds >= 0, "
                              f"got {lat!r}")
        if self.measured is not None:
            object.__setattr__(self, "measured", tuple(self.measured))
        if isinstance(self.noise_std, list):
            object.__setattr__(self, "noise_std", tuple(self.noise_std))

    def replace(self, **changes: Any) -> Scenario:
        """A copy with fields changed (checked again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON/TOML-ready settings (a factory plant or task is written as its qualified name)."""
        d: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "latency" and v is None:
                continue  # absent unless set, so the settings of scenarios without it read as before
            if callable(v) and f.name in ("plant", "task"):
                v = f"<{getattr(v, '__module__', '?')}.{getattr(v, '__qualname__', repr(v))}>"
            elif f.name == "success" and v is not None:
                kind = {TrackingSuccess: "tracking", RegulationSuccess: "regulation"}.get(type(v), "angle")
                v = {"kind": kind, **dataclasses.asdict(v)}
            elif isinstance(v, Mapping):
                v = dict(v)
            elif isinstance(v, tuple):
                v = list(v)
            d[f.name] = v
        return d


_SUCCESS_KINDS = {"angle": SuccessCriterion, "tracking": TrackingSuccess, "regulation": RegulationSuccess}
_FIELDS = {f.name for f in dataclasses.fields(Scenario)}


def _success_from_dict(name: str, d: Any) -> SuccessRule:
    if not isinstance(d, Mapping):
        raise ConfigError(f"scenario {name!r}: success must be a table, got {type(d).__name__}")
    d = dict(d)
    kind = d.pop("kind", "angle")
    if kind not in _SUCCESS_KINDS:
        raise unknown_name(f"scenario {name!r} success kind", kind, sorted(_SUCCESS_KINDS))
    cls = _SUCCESS_KINDS[kind]
    known = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(d) - known)
    if bad:
        raise ConfigError(f"scenario {name!r}: unknown success key(s) {bad}; expected some of {sorted(known)}")
    if "states" in d:
        d["states"] = tuple(d["states"])
    try:
        return cls(**d)
    except TypeError as exc:
        raise ConfigError(f"scenario {name!r} success: {exc}") from None


def scenario_from_dict(d: Mapping[str, Any], *, base: Scenario | None = None) -> Scenario:
    """A scenario from settings (a TOML table); ``base``: a registered scenario the settings change.

    Raises:
        ConfigError: an unknown key (the valid ones are listed) or a bad value.
    """
    d = dict(d)
    bad = sorted(set(d) - _FIELDS)
    if bad:
        raise ConfigError(f"scenario {d.get('name', base.name if base else '?')!r}: unknown key(s) {bad}; "
                          f"expected some of {sorted(_FIELDS)}")
    name = d.get("name", base.name if base else None)
    if "success" in d and d["success"] is not None:
        d["success"] = _success_from_dict(str(name), d["success"])
    for k in ("plant_changes", "task_kwargs", "estimator_settings"):
        if k in d and not isinstance(d[k], Mapping):
            raise ConfigError(f"scenario {name!r}: {k} must be a table, got {type(d[k]).__name__}")
    for k in ("plant", "task", "name"):
        if k in d and not isinstance(d[k], str):
            raise ConfigError(f"scenario {name!r}: {k} must be a string, got {type(d[k]).__name__}")
    if base is not None:
        return base.replace(**d)
    missing = [k for k in ("name", "plant", "task") if k not in d]
    if missing:
        raise ConfigError(f"a new scenario needs {missing} (or 'base', a registered scenario to change)")
    try:
        return Scenario(**d)
    except TypeError as exc:
        raise ConfigError(f"scenario {name!r}: {exc}") from None


def register_scenario(name: str, factory: Callable[[], Scenario]) -> None:
    """Register a scenario factory under ``name`` for this process."""
    _runtime[name] = factory


def _entry_points() -> dict[str, Any]:
    return installed(SCENARIO_GROUP)


def available_scenarios() -> list[str]:
    """Sorted names of every registered scenario."""
    return sorted(set(_entry_points()) | set(_runtime))


def load_scenario(name: str) -> Scenario:
    """The scenario registered under ``name``."""
    if name in _runtime:
        sc = _runtime[name]()
    else:
        eps = _entry_points()
        if name not in eps:
            raise unknown_name("scenario", name, available_scenarios())
        sc = eps[name].load()()
    if not isinstance(sc, Scenario):
        raise ConfigError(f"the factory of scenario {name!r} returned {type(sc).__name__}, not a Scenario")
    if sc.name != name:
        raise ConfigError(f"scenario registered as {name!r} calls itself {sc.name!r}; one name per scenario")
    return sc
