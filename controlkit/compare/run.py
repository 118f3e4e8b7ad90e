"""compare(): every controller on every scenario over seeds, serially, in a pool or on Dask.

>>> from controlkit.compare import compare
>>> res = compare(["qube/balance", "mcpilco-cartpole/balance"], ["lqr", "zero"], seeds=5)   # doctest: +SKIP
>>> res.table("success")                                                                    # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import pickle
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor
from concurrent.futures import as_completed as futures_as_completed
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError, UnknownNameError
from ..core.progress import progress as progress_bar
from ..core.rundir import RunDir, RunDirError
from ..core.scenario import Scenario, load_scenario
from ..metrics import LEARNER_METRICS, METRICS
from .cells import CellResult, CellSpec, ControllerSpec, check_cell, run_cell, seeds_from
from .provenance import provenance
from .results import Results, legacy_config

__all__ = ["compare", "load_store", "plan"]


def _as_scenario(s: Scenario | str) -> Scenario:
    if isinstance(s, Scenario):
        return s
    if isinstance(s, str):
        return load_scenario(s)
    raise ConfigError(f"a scenario is a Scenario or a registered name, got {type(s).__name__}")


def _as_controllers(controllers: Any) -> list[ControllerSpec]:
    if isinstance(controllers, Mapping):
        items: Iterable[Any] = [ControllerSpec(name=k, factory=v) if callable(v) and not isinstance(v, ControllerSpec)
                                else v for k, v in controllers.items()]
    else:
        items = controllers
    out = []
    for c in items:
        if isinstance(c, str):
            c = ControllerSpec(name=c)
        if not isinstance(c, ControllerSpec):
            raise ConfigError(f"a controller is a registered kind name, a ControllerSpec or (in a mapping) a factory, "
                              f"got {type(c).__name__}")
        out.append(c)
    return out


def _unique(names: Sequence[str], what: str) -> None:
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"{what} names must be unique; repeated: {dup}")


def _unique_controllers(ctls: list[ControllerSpec], scenario_names: list[str]) -> None:
    """A name may repeat only for entries limited to disjoint scenarios (one column, settings per scenario)."""
    seen: dict[str, set[str]] = {}
    for c in ctls:
        scn = set(scenario_names if c.scenarios is None else c.scenarios)
        if c.name in seen and (c.scenarios is None or seen[c.name] & scn):
            raise ConfigError(f"controller names must be unique, or each entry of a repeated name limited to "
                              f"scenarios of its own; {c.name!r} repeats on {sorted(seen[c.name] & scn)}")
        seen.setdefault(c.name, set()).update(scn)


def _metrics(metrics: Sequence[str] | None) -> tuple[str, ...]:
    """The metric names to evaluate (default: every registered one), each checked."""
    if isinstance(metrics, str) or not (metrics is None or isinstance(metrics, (Sequence, set, frozenset))):
        raise ConfigError(f"metrics must be a list of metric names, got {metrics!r}")
    mlist = tuple(METRICS) if metrics is None else tuple(metrics)
    if not mlist:
        raise ConfigError("metrics is empty: name at least one metric, or leave it out for every registered one")
    for m in mlist:
        if m in LEARNER_METRICS:
            raise ConfigError(f"{m!r} is recorded for every learner; leave it out of metrics")
        if m not in METRICS:
            raise UnknownNameError(f"unknown metric {m!r}; expected one of {sorted(METRICS)}")
    return mlist


def _check_pair(s: Scenario, c: ControllerSpec) -> str | None:
    """`check_cell` of one pair, the scenario built here (a worker of the executor)."""
    from ..scenarios import build

    return check_cell(s, c, build(s))


def _fitting_pairs(scns: list[Scenario], ctls: list[ControllerSpec],
                   executor: Executor | None = None) -> list[tuple[Scenario, ControllerSpec]]:
    """The (scenario, controller) pairs to run; every controller that does not fit its scenario refused at once.

    With an ``executor`` (a `concurrent.futures.Executor`) the pairs are checked on it, in parallel.
    """
    from ..scenarios import build

    pairs, built = [], {}
    for s in scns:
        try:
            built[s.name] = build(s)
        except (ConfigError, UnknownNameError, TypeError, ValueError) as exc:
            raise ConfigError(f"scenario {s.name!r} cannot be built: {exc}") from None
        pairs += [(s, c) for c in ctls if c.scenarios is None or s.name in c.scenarios]
    if executor is None:
        reasons = [check_cell(s, c, built[s.name]) for s, c in pairs]
    else:
        futs = [executor.submit(_check_pair, s, c) for s, c in pairs]
        reasons = []
        for f in futs:
            try:
                reasons.append(f.result())
            except Exception as exc:  # the worker died (BrokenProcessPool) or the pair could not be sent
                why = f"{type(exc).__name__}: {exc}".splitlines()[0]
                if isinstance(exc, pickle.PicklingError) or "pickle" in str(exc).lower():
                    why = (f"it cannot be sent to a worker process ({why}); define its factory at module level, "
                           "or run the comparison serially")
                reasons.append(why)
    refusals = [f"{c.name} on {s.name}: {why}" for (s, c), why in zip(pairs, reasons) if why]
    if refusals:
        raise ConfigError("controllers that cannot run as configured: " + "; ".join(refusals)
                          + " (fix the setting, or limit a controller that does not fit a scenario with "
                            "ControllerSpec(scenarios=...) or the config's 'scenarios' key)")
    return pairs


def plan(scenarios: Sequence[Scenario | str], controllers: Any, seeds: int | Sequence[int], *,
         metrics: Sequence[str] | None = None, store: str | os.PathLike[str] | None = None,
         order: str = "scenarios", executor: Any = None) -> list[CellSpec]:
    """Check everything and list the cells, before anything runs.

    ``order``: ``"scenarios"`` (every controller of the first scenario, then the next) or
    ``"controllers"`` (the first controller on every scenario, then the next: list cheap
    controllers first and their cells finish first). ``executor``: a `concurrent.futures.Executor`
    on which the controllers are built and checked in parallel (a Dask client: they are checked here).

    Raises:
        ConfigError / UnknownNameError: an unknown scenario, controller kind, setting or metric, a
            repeated name, or a controller that does not fit a scenario (every refusal is listed
            with its reason).
    """
    scns = [_as_scenario(s) for s in scenarios]
    ctls = _as_controllers(controllers)
    if not scns or not ctls:
        raise ConfigError("a comparison needs at least one scenario and one controller")
    if order not in ("scenarios", "controllers"):
        raise ConfigError(f"order must be 'scenarios' or 'controllers', got {order!r}")
    _unique([s.name for s in scns], "scenario")
    _unique_controllers(ctls, [s.name for s in scns])
    seed_list = seeds_from(seeds)
    mlist = _metrics(metrics)
    names = {s.name for s in scns}
    for c in ctls:
        c.check_settings()
        if c.scenarios is not None:
            bad = sorted(set(c.scenarios) - names)
            if bad:
                raise ConfigError(f"controller {c.name!r} is limited to scenarios {bad} that are not in the comparison "
                                  f"{sorted(names)}")
    pairs = _fitting_pairs(scns, ctls, executor if isinstance(executor, Executor) else None)
    if order == "controllers":
        pairs.sort(key=lambda p: ctls.index(p[1]))  # stable: scenarios keep their order within a controller
    root = None if store is None else Path(store)
    cells = []
    for s, c in pairs:
        for n in (seed_list if c.seeds is None else list(c.seeds)):
            spec = CellSpec(s, c, n, mlist)
            if root is not None:
                # the learner's own run directory is named by the cell's fingerprint too: a cell
                # whose settings changed starts afresh instead of meeting another run's directory
                run_dir = root / "learners" / f"{spec.slug}-{spec.fingerprint()}"
                spec = CellSpec(s, c, n, mlist, learner_dir=str(run_dir))
            cells.append(spec)
    return cells


#: The format marker of a comparison store's config.json (`controlkit.core.rundir.RunDir`).
STORE_FORMAT = "controlkit.compare-store/1"


def store_dir(root: str | os.PathLike[str]) -> RunDir:
    """A comparison store's run directory (format, name, the stores written before the marker)."""
    return RunDir(root, STORE_FORMAT, what="comparison store", legacy=legacy_config)


class _Store:
    """A directory of finished cells: ``cells/<slug>.json`` (+ ``.npz``), the JSON written last.

    Its ``config.json`` carries `STORE_FORMAT`: a directory holding anything else is refused
    untouched, and `compare` holds the store's lock (one writer) while it runs.
    """

    def __init__(self, root: Path, config: Mapping[str, Any]) -> None:
        self.root, self.dir = root, store_dir(root)
        self.dir.holds_run()
        self.lock = self.dir.lock().acquire()
        (root / "cells").mkdir(parents=True, exist_ok=True)
        self.dir.write_config(dict(config))

    def load(self, spec: CellSpec) -> CellResult | None:
        f = self.root / "cells" / f"{spec.slug}.json"
        if not f.is_file():
            return None
        try:
            d = json.loads(f.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError, OSError):
            return None  # a damaged record: the cell runs again
        if not isinstance(d, dict):
            return None
        if d.get("fingerprint") == spec.legacy_fingerprint() != spec.fingerprint():
            # written by an earlier release, whose fingerprint did not resolve the kinds' defaults: the
            # record is taken as it is (those defaults are assumed unchanged) and stored with today's
            d["fingerprint"] = spec.fingerprint()
            self.dir.write_json(f"cells/{spec.slug}.json", d)
        if d.get("fingerprint") != spec.fingerprint():
            raise ConfigError(f"store {self.root} holds cell {spec.slug} computed with other settings "
                              f"(scenario, controller, seed or metrics changed); use another store directory")
        npz = self.root / "cells" / f"{spec.slug}.npz"
        return CellResult(tuple(d["key"]), d["status"], {k: float(v) for k, v in d["values"].items()},
                          wall_s=float(d["wall_s"]), trajectory_file=str(npz) if npz.is_file() else None,
                          learn=d.get("learn"),
                          fingerprint=d["fingerprint"])

    def save(self, r: CellResult, spec: CellSpec) -> None:
        if r.status == "failed":
            return  # failed cells are retried on the next run; a timed-out one is a result
        if r.trajectory is not None:
            npz = self.root / "cells" / f"{spec.slug}.npz"
            r.trajectory.save(npz)
            r.trajectory, r.trajectory_file = None, str(npz)  # from here on read from the file, not held
        self.dir.write_json(f"cells/{spec.slug}.json", {"key": list(r.key), "status": r.status, "values": r.values,
                                                         "wall_s": r.wall_s, "learn": r.learn,
                                                         "fingerprint": r.fingerprint})


def _is_dask(executor: Any) -> bool:
    return type(executor).__module__.split(".")[0] == "distributed"


def _failed(spec: CellSpec, exc: BaseException) -> CellResult:
    return CellResult(spec.key, "failed", {}, error=f"{type(exc).__name__}: {exc}".splitlines()[0][:500],
                      fingerprint=spec.fingerprint())


def _execute(pending: list[CellSpec], executor: Any, on_done: Callable[[CellSpec, CellResult], None]) -> None:
    if executor is None:
        for spec in pending:
            on_done(spec, run_cell(spec))
        return
    if _is_dask(executor):
        from distributed import as_completed as dask_as_completed

        futs = {executor.submit(run_cell, spec, pure=False): spec for spec in pending}
        for fut in dask_as_completed(list(futs)):
            spec = futs[fut]
            try:
                on_done(spec, fut.result())
            except Exception as exc:  # the worker died (KilledWorker) or the result could not be sent
                on_done(spec, _failed(spec, exc))
        return
    if not isinstance(executor, Executor) and not callable(getattr(executor, "submit", None)):
        raise ConfigError(f"executor must be a concurrent.futures.Executor or a distributed.Client, "
                          f"got {type(executor).__name__}")
    futs = {executor.submit(run_cell, spec): spec for spec in pending}
    for fut in futures_as_completed(futs):
        spec = futs[fut]
        try:
            on_done(spec, fut.result())
        except Exception as exc:  # BrokenProcessPool: the worker died; only its cells fail
            on_done(spec, _failed(spec, exc))


def compare(scenarios: Sequence[Scenario | str], controllers: Any, seeds: int | Sequence[int], *,
            metrics: Sequence[str] | None = None, executor: Any = None,
            store: str | os.PathLike[str] | None = None, progress: bool = True, order: str = "scenarios",
            on_result: Callable[[CellResult], None] | None = None) -> Results:
    """Run every controller on every scenario for every seed and collect the metrics.

    Args:
        scenarios: `Scenario` objects or registered scenario names.
        controllers: Registered kind names, `ControllerSpec` objects, or a mapping
            ``{label: factory}`` with factories ``(plant, sim, task, rng) -> Controller | Learner``.
        seeds: A count n (seeds 0..n-1) or a list of seeds.
        metrics: Metric names (default: every registered metric); learners always add
            ``interaction_s`` and ``train_wall_s``.
        executor: None (serial, in this process), a ``concurrent.futures.Executor`` (e.g. a
            ``ProcessPoolExecutor``), or a Dask ``distributed.Client``.
        store: A directory where every finished cell is kept; a rerun with the same store skips the
            finished cells (a resumed run gives the same table as an uninterrupted one).
        progress: A progress bar over the cells.
        order: The order the cells run in (`plan`).
        on_result: Called with each cell's result as it finishes (in this process), e.g. to copy
            it elsewhere; a cell read back from the store is not passed again.

    Returns:
        `Results`: the tidy table, per-cell status (a cell that raised is ``failed`` with its error;
        the others still run), trajectories and learner reports.

    Raises:
        ConfigError / UnknownNameError: before any cell runs (see `plan`).
    """
    if on_result is not None and not callable(on_result):
        raise ConfigError(f"on_result must be a function of a CellResult, got {type(on_result).__name__}")
    cells = plan(scenarios, controllers, seeds, metrics=metrics, store=store, order=order, executor=executor)
    scn_names = list(dict.fromkeys(c.scenario.name for c in cells))
    ctl_names = list(dict.fromkeys(c.controller.name for c in cells))
    config = {"scenarios": [s.to_dict() for s in dict((c.scenario.name, c.scenario) for c in cells).values()],
              "controllers": [c.to_dict() for c in dict((id(c.controller), c.controller) for c in cells).values()],
              "scenario_names": scn_names, "controller_names": ctl_names,
              "seeds": list(dict.fromkeys(c.seed for c in cells)), "metrics": list(cells[0].metrics),
              "provenance": provenance()}
    st = None if store is None else _Store(Path(store), config)
    try:
        return _run_cells(cells, config, st, executor, progress, on_result)
    finally:
        if st is not None:
            st.lock.release()


def _run_cells(cells: list[CellSpec], config: dict[str, Any], st: _Store | None, executor: Any,
               progress: bool, on_result: Callable[[CellResult], None] | None = None) -> Results:
    done: dict[tuple[str, str, int], CellResult] = {}
    pending = []
    for spec in cells:
        r = st.load(spec) if st is not None else None
        if r is not None:
            done[spec.key] = r
        else:
            pending.append(spec)
    bar = progress_bar(total=len(cells), initial=len(done), desc="compare", unit="cell", enabled=progress)
    n_failed = 0

    def on_done(spec: CellSpec, r: CellResult) -> None:
        nonlocal n_failed
        done[spec.key] = r
        if st is not None:
            st.save(r, spec)
        if on_result is not None:
            on_result(r)
        n_failed += r.status != "ok"
        bar.set_postfix_str(f"{spec.scenario.name} · {spec.controller.name}" + (f" · {n_failed} failed"
                                                                                 if n_failed else ""))
        bar.update(1)

    try:
        _execute(pending, executor, on_done)
    finally:
        bar.close()
    return Results.from_cells(list(done.values()), config, _metric_info(config["metrics"]))


def _metric_info(names: Iterable[str]) -> dict[str, dict[str, str]]:
    """Unit, direction and description of the registered metrics among ``names`` and of the learners' metrics."""
    info = {m: {"unit": METRICS[m].unit, "better": METRICS[m].better, "description": METRICS[m].description}
            for m in names if m in METRICS}
    info.update({m: {"unit": u, "better": b, "description": d} for m, (u, b, d) in LEARNER_METRICS.items()})
    return info


def load_store(path: str | os.PathLike[str]) -> Results:
    """The finished cells of a comparison store as `Results`, read as they are (no planning).

    ``controlkit compare``'s ``DIR/store``, an interrupted or partial run's too.

    Raises:
        RunDirError: ``path`` is not a comparison store (or its config.json is damaged).
    """
    root = Path(path)
    store = store_dir(root)
    if not store.holds_run():
        raise RunDirError(f"{root} holds no comparison store")
    config = store.read_json("config.json")
    cells = []
    for f in sorted((root / "cells").glob("*.json")):
        try:
            d = json.loads(f.read_text())
            key = (str(d["key"][0]), str(d["key"][1]), int(d["key"][2]))
            values = {k: float(v) for k, v in d["values"].items()}
            status = str(d["status"])
        except (json.JSONDecodeError, UnicodeDecodeError, OSError, KeyError, TypeError, ValueError, IndexError,
                AttributeError):
            continue  # a damaged record is not a result (a resumed run computes it again)
        npz = f.with_suffix(".npz")
        cells.append(CellResult(key, status, values, wall_s=float(d.get("wall_s", 0.0)),
                                trajectory_file=str(npz) if npz.is_file() else None, learn=d.get("learn"),
                                fingerprint=d.get("fingerprint", "")))
    names = {m for c in cells for m in c.values}
    return Results.from_cells(cells, config, _metric_info(names))
