"""One cell of a comparison: (scenario, controller, seed) -> metric rows and a trajectory.

A cell is described by data (`CellSpec`) so that it can run in this process, a process pool or on
a Dask worker, and gives the same numbers everywhere:

* the episode's randomness (initial state, measurement and action noise) comes from
  ``SeedSequence(seed, spawn_key=(key(scenario),))``: every controller of a scenario and seed sees
  the same initial state and the same noise (common random numbers);
* the controller's own randomness (its factory, a learner's fit, ``reset(seed=)``) comes from
  ``SeedSequence(seed, spawn_key=(key(scenario), key(controller)))``;

where ``key`` is a stable hash of the name, so adding a controller or a scenario changes no other
cell's random numbers.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.budget import wall_budget
from ..core.contracts import Controller, Learner, LearnReport
from ..core.errors import ConfigError
from ..core.scenario import Scenario
from ..core.trajectory import Trajectory

__all__ = ["CellResult", "CellSpec", "ControllerSpec", "cell_rngs", "name_key", "run_cell"]


def name_key(name: str) -> int:
    """A stable 32-bit integer of a name (the same in every process and Python version)."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")


def cell_rngs(scenario: str, controller: str, seed: int) -> tuple[np.random.Generator, np.random.Generator, int]:
    """(episode rng, controller rng, controller reset seed) of one cell."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0, got {seed!r}")
    ep = np.random.SeedSequence(seed, spawn_key=(name_key(scenario),))
    ctl = np.random.SeedSequence(seed, spawn_key=(name_key(scenario), name_key(controller)))
    reset_seed = int(ctl.spawn(1)[0].generate_state(1)[0])
    return np.random.default_rng(ep), np.random.default_rng(ctl), reset_seed


@dataclass(frozen=True, kw_only=True)
class ControllerSpec:
    """A controller to compare: a registered kind with settings, or a factory of your own.

    Attributes:
        name: Label in the results (unique in a comparison).
        kind: Registered controller kind (`controlkit.controllers.registry`); default ``name``.
        settings: Settings of the kind (unknown keys are an error).
        factory: Instead of a kind: ``(plant, sim, task, rng) -> Controller | Learner``. It may
            carry ``check(plant, sim, task) -> reason | None`` and ``learner = True``.
        scenarios: Only these scenarios (default: every scenario of the comparison).
        seeds: Only these seeds (default: the comparison's seeds), e.g. fewer for an expensive learner.
        wall_budget_s: A learner's wall-clock budget per cell: once spent, the learner stops at its
            next checkpoint (between trials, episodes or environment steps), the controller it has
            then is evaluated, and the cell's status is ``timed-out`` with its learning curve so far.
    """

    name: str
    kind: str | None = None
    settings: Mapping[str, Any] = field(default_factory=dict)
    factory: Callable[..., Any] | None = None
    scenarios: tuple[str, ...] | None = None
    seeds: tuple[int, ...] | None = None
    wall_budget_s: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"a controller needs a name, got {self.name!r}")
        if not isinstance(self.settings, Mapping):
            raise ConfigError(f"controller {self.name!r}: settings must be a mapping of names to values, "
                              f"got {type(self.settings).__name__}")
        for what, v in (("scenarios", self.scenarios), ("seeds", self.seeds)):
            if isinstance(v, (str, bytes)):
                raise ConfigError(f"controller {self.name!r}: {what} must be a list, got the string {v!r}")
        if self.factory is not None and (self.kind is not None or self.settings):
            raise ConfigError(f"controller {self.name!r}: give a factory or a kind with settings, not both")
        if self.factory is None and self.kind is None:
            object.__setattr__(self, "kind", self.name)
        if self.scenarios is not None:
            object.__setattr__(self, "scenarios", tuple(self.scenarios))
            if not self.scenarios:  # it would run nowhere: a comparison of no cells
                raise ConfigError(f"controller {self.name!r}: scenarios is empty "
                                  "(leave it out to run on every scenario)")
        if self.seeds is not None:
            object.__setattr__(self, "seeds", tuple(seeds_from(list(self.seeds))))
        b = self.wall_budget_s
        if b is not None and (isinstance(b, bool) or not isinstance(b, (int, float)) or not np.isfinite(b) or b <= 0):
            raise ConfigError(f"controller {self.name!r}: wall_budget_s must be a positive number of seconds, "
                              f"got {b!r}")

    def make_factory(self) -> Callable[..., Any]:
        """The factory ``(plant, sim, task, rng) -> Controller | Learner``."""
        if self.factory is not None:
            return self.factory
        from ..controllers.registry import load_controller

        return load_controller(self.kind).build(self.settings)

    def identity_settings(self) -> dict[str, Any]:
        """The resolved settings that identify the cell's numbers (`ControllerKind.identity`); {} for a factory."""
        if self.factory is not None:
            return {}
        from ..controllers.registry import load_controller

        return load_controller(self.kind).identity(self.settings)

    def check_settings(self) -> None:
        """Raise `ConfigError` / `UnknownNameError` for an unknown kind or setting."""
        if self.factory is None:
            from ..controllers.registry import load_controller

            load_controller(self.kind).settings(self.settings)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description."""
        f = self.factory
        return {"name": self.name, "kind": self.kind, "settings": dict(self.settings),
                "factory": None if f is None else f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', '?')}",
                "scenarios": None if self.scenarios is None else list(self.scenarios),
                **({} if self.seeds is None else {"seeds": list(self.seeds)}),
                **({} if self.wall_budget_s is None else {"wall_budget_s": float(self.wall_budget_s)})}


@dataclass(frozen=True)
class CellSpec:
    """Everything a worker needs to run one cell."""

    scenario: Scenario
    controller: ControllerSpec
    seed: int
    metrics: tuple[str, ...]
    learner_dir: str | None = None

    @property
    def key(self) -> tuple[str, str, int]:
        """(scenario, controller, seed)."""
        return (self.scenario.name, self.controller.name, self.seed)

    @property
    def slug(self) -> str:
        """A file-name-safe id of the cell."""
        return cell_slug(*self.key)

    def fingerprint(self) -> str:
        """Hash of what determines the cell's numbers (a changed cell is not reused).

        The scenario's settings, the controller's kind with its settings resolved against the kind's
        defaults (so a changed default changes the cell; a setting the kind gained later counts only
        once it is set away from its default), its factory and wall budget, the seed and the metrics;
        not which other scenarios or seeds the controller is limited to.
        """
        c = self.controller
        ctl = {"name": c.name, "kind": c.kind, "settings": c.identity_settings(), "factory": c.to_dict()["factory"],
               "wall_budget_s": c.wall_budget_s}
        d = {"scenario": self.scenario.to_dict(), "controller": ctl, "seed": self.seed, "metrics": list(self.metrics),
             "fingerprint": 2}
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def legacy_fingerprint(self) -> str:
        """The fingerprint of earlier releases (the controller as given, its scenario and seed limits included)."""
        d = {"scenario": self.scenario.to_dict(), "controller": self.controller.to_dict(), "seed": self.seed,
             "metrics": list(self.metrics)}
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def cell_slug(scenario: str, controller: str, seed: int) -> str:
    """``scenario__controller__sN`` with ``/`` and other unsafe characters replaced."""
    def safe(s: str) -> str:
        return "".join(c if c.isalnum() or c in "-_." else "+" for c in s)
    return f"{safe(scenario)}__{safe(controller)}__s{seed}"


@dataclass
class CellResult:
    """What one cell produced.

    Attributes:
        key: (scenario, controller, seed).
        status: ``"ok"``, ``"timed-out"`` (a learner stopped by its wall budget; its controller at
            that moment was evaluated) or ``"failed"``.
        values: Metric values (learners add ``interaction_s`` and ``train_wall_s``).
        error: ``"ExceptionType: message"`` of a failed cell.
        traceback: The formatted traceback of a failed cell.
        wall_s: Seconds the cell took (build, fit, episode, metrics).
        trajectory: The evaluation episode (None when it is kept in a file only: ``trajectory_file``).
        learn: The learner's report (JSON-ready), if any.
        fingerprint: `CellSpec.fingerprint`.
    """

    key: tuple[str, str, int]
    status: str
    values: dict[str, float]
    error: str = ""
    traceback: str = ""
    wall_s: float = 0.0
    trajectory: Trajectory | None = None
    learn: dict[str, Any] | None = None
    fingerprint: str = ""
    trajectory_file: str | None = None


def _limit_threads() -> Any:
    """One BLAS/OpenMP thread in this cell (many cells share the cores); torch too if it is loaded."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    global _POOLS
    if _POOLS is None:  # finding the loaded BLAS / OpenMP libraries costs ~4 ms: once per process
        from threadpoolctl import ThreadpoolController

        _POOLS = ThreadpoolController()
    return _POOLS.limit(limits=1)


_POOLS: Any = None


def run_cell(spec: CellSpec, *, keep_trajectory: bool = True) -> CellResult:
    """Build the scenario and the controller, fit a learner, run one episode, evaluate the metrics.

    Never raises for a failure inside the cell: the result is ``status="failed"`` with the error.
    """
    from ..metrics import evaluate
    from ..rollout import rollout
    from ..scenarios import build

    t0 = time.perf_counter()
    limiter = _limit_threads()
    scn, ctl = spec.scenario, spec.controller
    try:
        built = build(scn)
        ep_rng, ctl_rng, reset_seed = cell_rngs(scn.name, ctl.name, spec.seed)
        obj = ctl.make_factory()(built.plant, built.sim, built.task, ctl_rng)
        learn: LearnReport | None = None
        if _is_learner(obj):
            run_dir = None if spec.learner_dir is None else Path(spec.learner_dir)
            resume = {"resume": True} if run_dir is not None and "resume" in inspect.signature(obj.fit).parameters \
                else {}  # a learner that can resume continues its own interrupted run in the store
            with wall_budget(ctl.wall_budget_s):
                controller, learn = obj.fit(built.sim, built.task, rng=ctl_rng, run_dir=run_dir, progress=False,
                                            **resume)
        else:
            controller = obj
        traj = rollout(built.sim, controller, built.task, rng=ep_rng, seed=reset_seed, estimator=built.estimator(),
                       latency=scn.latency)
        values = evaluate(traj, built.task, spec.metrics)
        if learn is not None:
            values["interaction_s"] = float(learn.interaction_s)
            values["train_wall_s"] = float(learn.wall_s)
        status = "timed-out" if learn is not None and learn.stopped == "wall budget" else "ok"
        return CellResult(spec.key, status, values, wall_s=time.perf_counter() - t0,
                          trajectory=traj if keep_trajectory else None,
                          learn=None if learn is None else learn.to_dict(), fingerprint=spec.fingerprint())
    except Exception as exc:  # a cell that raises fails alone; the comparison goes on
        return CellResult(spec.key, "failed", {}, error=f"{type(exc).__name__}: {exc}".splitlines()[0][:500],
                          traceback=traceback.format_exc(), wall_s=time.perf_counter() - t0,
                          fingerprint=spec.fingerprint())
    finally:
        if limiter is not None:
            limiter.unregister()


def _is_learner(obj: Any) -> bool:
    """A `Learner` (it has ``fit``) that is not itself a `Controller`."""
    return isinstance(obj, Learner) and not isinstance(obj, Controller)


def check_cell(scenario: Scenario, controller: ControllerSpec, built: Any) -> str | None:
    """Why ``controller`` cannot run on the built scenario (None if it can), found without running a cell.

    The kind's own check; then the controller is built and, unless it is a learner, asked for one
    input at the mean initial state, which must have the simulator's input size and be finite.
    """
    try:
        factory = controller.make_factory()
        check = getattr(factory, "check", None)
        reason = check(built.plant, built.sim, built.task) if callable(check) else None
        if reason:
            return reason
        _, ctl_rng, seed = cell_rngs(scenario.name, controller.name, 0)
        obj = factory(built.plant, built.sim, built.task, ctl_rng)
        if _is_learner(obj) or getattr(factory, "learner", False):
            return None
        if not callable(getattr(obj, "reset", None)):
            return f"the factory returned {type(obj).__name__}, which has no reset(): not a Controller or Learner"
        obj.reset(seed=seed)
        x0 = built.sim.reset(built.task.initial_state.mean)
        u = np.asarray(obj(0.0, x0), dtype=np.float64).reshape(-1)
        if u.shape != (built.sim.nu,):
            return f"it returns {u.size} inputs, the plant takes {built.sim.nu} ({', '.join(built.sim.input_names)})"
        if not np.all(np.isfinite(u)):
            return f"it returns a non-finite input {u.tolist()} at the mean initial state"
        return None
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}".splitlines()[0]


def seeds_from(seeds: int | Sequence[int]) -> list[int]:
    """``n`` -> [0, ..., n-1]; a sequence -> its distinct non-negative integers, in order."""
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ConfigError(f"seeds must be >= 1 (a count) or a list, got {seeds}")
        return list(range(int(seeds)))
    if isinstance(seeds, (str, bytes, Mapping)) or not isinstance(seeds, (Sequence, np.ndarray, range)):
        raise ConfigError(f"seeds must be a count or a list of non-negative integers, got {seeds!r}")
    out: list[int] = []
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
            raise ConfigError(f"seeds must be non-negative integers, got {s!r}")
        if int(s) not in out:
            out.append(int(s))
    if not out:
        raise ConfigError("no seeds given")
    return out
