"""Results of a comparison: a tidy table, the trajectories, summaries with intervals, save and load.

The table is long-form (one row per scenario, controller, seed and metric), the form pandas,
seaborn and rliable take. `Results.summary` gives n, mean, std, median, the interquartile mean and
95 % bootstrap intervals of the mean and the IQM (`controlkit.compare.stats`: percentile method,
fixed seed) per scenario × controller × metric; `Results.table` one metric as scenario × controller.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..core.errors import ConfigError
from ..core.io import atomic_write_text
from ..core.rundir import RunDir
from ..core.trajectory import Trajectory
from .cells import CellResult, cell_slug
from .stats import interval, iqm

__all__ = ["RESULTS_FORMAT", "DamagedResultsError", "Results", "legacy_config", "results_dir"]

#: The format marker of a saved comparison's config.json.
RESULTS_FORMAT = "controlkit.compare/1"


def legacy_config(cfg: Mapping[str, Any]) -> bool:
    """A comparison's config.json written before the format marker (a saved comparison's or a store's)."""
    return {"scenario_names", "controller_names", "seeds"} <= set(cfg)


def results_dir(out: str | os.PathLike[str]) -> RunDir:
    """A saved comparison's directory, as a run directory (``claim`` refuses a foreign one untouched)."""
    return RunDir(out, RESULTS_FORMAT, what="comparison", legacy=legacy_config)


class DamagedResultsError(ConfigError):
    """A file of a saved comparison that cannot be read as what it should be; the message names it."""

#: pandas < 3 needs the round-trip float parser for exact floats; pandas 3 parses them exactly by default.
_EXACT = {"float_precision": "round_trip"} if int(pd.__version__.split(".")[0]) < 3 else {}
COLUMNS = ["scenario", "controller", "seed", "metric", "value"]
CELL_COLUMNS = ["scenario", "controller", "seed", "status", "error", "wall_s"]


def _intervals(x: np.ndarray) -> tuple[float, float, float, float, float]:
    """(iqm, mean's interval, iqm's interval) of the non-NaN values x; NaNs when there are none."""
    if x.size == 0 or not np.all(np.isfinite(x)):  # none, or an infinite value: no interval
        return (math.nan,) * 5
    return (float(iqm(x)), *interval(x, "mean"), *interval(x, "iqm"))


class TrajectoryStore(Mapping[tuple[str, str, int], Trajectory]):
    """``{(scenario, controller, seed): Trajectory}``, each held in memory or read from its file when asked.

    A comparison with a store keeps its finished cells' trajectories on disk only, so its memory does
    not grow with the number of cells; a trajectory is read (and not kept) on every lookup.
    """

    def __init__(self, items: Mapping[tuple[str, str, int], Trajectory | Path] | None = None) -> None:
        self._items: dict[tuple[str, str, int], Trajectory | Path] = dict(items or {})

    def __getitem__(self, key: tuple[str, str, int]) -> Trajectory:
        v = self._items[key]
        return Trajectory.load(v) if isinstance(v, Path) else v

    def __iter__(self) -> Iterator[tuple[str, str, int]]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def in_memory(self) -> int:
        """How many of the trajectories are held in memory (the others are files)."""
        return sum(not isinstance(v, Path) for v in self._items.values())

    def select(self, keep: Callable[[tuple[str, str, int]], bool]) -> TrajectoryStore:
        """The store of the keys that ``keep`` accepts (files stay files: nothing is read)."""
        return TrajectoryStore({k: v for k, v in self._items.items() if keep(k)})

    def save_into(self, folder: Path, name: Callable[[tuple[str, str, int]], str]) -> None:
        """Write every trajectory as ``folder / name(key)``; one held as a file is copied, not re-encoded."""
        for key, v in self._items.items():
            dst = folder / name(key)
            if isinstance(v, Path):
                shutil.copyfile(v, dst)
            else:
                v.save(dst)


@dataclass
class Results:
    """What `compare` returns.

    Attributes:
        frame: Tidy table, columns scenario, controller, seed, metric, value.
        cells: One row per cell: scenario, controller, seed, status (``ok``, ``timed-out`` or
            ``failed``), error, wall_s.
        trajectories: ``{(scenario, controller, seed): Trajectory}`` of the evaluation episodes (a
            `TrajectoryStore`: those of a comparison with a store are read from it when asked).
        learn: ``{(scenario, controller, seed): LearnReport dict}`` of the learners.
        config: The settings that produced it (scenarios, controllers, seeds, metrics).
        metric_info: ``{metric: {"unit", "better", "description"}}``.
    """

    frame: pd.DataFrame
    cells: pd.DataFrame
    trajectories: TrajectoryStore = field(default_factory=TrajectoryStore)
    learn: dict[tuple[str, str, int], dict[str, Any]] = field(default_factory=dict)
    config: dict[str, Any] = field(default_factory=dict)
    metric_info: dict[str, dict[str, str]] = field(default_factory=dict)
    _summary: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.trajectories, TrajectoryStore):  # a plain {key: Trajectory} mapping
            self.trajectories = TrajectoryStore(self.trajectories)

    # ------------------------------------------------------------------ building
    @classmethod
    def from_cells(cls, cells: list[CellResult], config: Mapping[str, Any],
                   metric_info: Mapping[str, Mapping[str, str]]) -> Results:
        """Assemble from cell results (sorted by scenario, controller, seed as given in the config)."""
        order = {(s, c, n): i for i, (s, c, n) in enumerate(
            (s, c, n) for s in config.get("scenario_names", []) for c in config.get("controller_names", [])
            for n in config.get("seeds", []))}
        cells = sorted(cells, key=lambda r: order.get(r.key, len(order)))
        rows, crow = [], []
        for r in cells:
            s, c, n = r.key
            crow.append((s, c, n, r.status, r.error, r.wall_s))
            for m, v in r.values.items():
                rows.append((s, c, n, m, float(v)))
        frame = pd.DataFrame(rows, columns=COLUMNS).astype({"seed": int, "value": float})
        cells_df = pd.DataFrame(crow, columns=CELL_COLUMNS).astype({"seed": int, "wall_s": float})
        trajs = TrajectoryStore({r.key: r.trajectory if r.trajectory is not None else Path(r.trajectory_file)
                                 for r in cells if r.trajectory is not None or r.trajectory_file})
        learn = {r.key: r.learn for r in cells if r.learn is not None}
        return cls(frame, cells_df, trajs, learn, dict(config), {k: dict(v) for k, v in metric_info.items()})

    # ------------------------------------------------------------------ views
    @property
    def failed(self) -> pd.DataFrame:
        """The failed cells with their errors."""
        return self.cells[self.cells["status"] == "failed"].reset_index(drop=True)

    @property
    def timed_out(self) -> pd.DataFrame:
        """The cells whose learner was stopped by its wall budget (their metrics are of that controller)."""
        return self.cells[self.cells["status"] == "timed-out"].reset_index(drop=True)

    def summary(self) -> pd.DataFrame:
        """Per scenario × controller × metric: n, mean, std, median, intervals and the interquartile mean.

        Columns: n (non-NaN values), mean, std, median, ci_low and ci_high (the mean's 95 % bootstrap
        interval), iqm, iqm_low and iqm_high (the interquartile mean and its interval).

        Computed once per table (the bootstrap intervals cost milliseconds per group) and returned as
        a copy; a changed ``frame`` is summarised anew.
        """
        key = (id(self.frame), len(self.frame), float(np.nansum(self.frame["value"].to_numpy(dtype=np.float64))))
        if self._summary is None or self._summary[0] != key:
            self._summary = (key, self._summarise())
        return self._summary[1].copy()

    def _summarise(self) -> pd.DataFrame:
        out = []
        for (s, c, m), g in self.frame.groupby(["scenario", "controller", "metric"], sort=False):
            x = g["value"].to_numpy(dtype=np.float64)
            x = x[~np.isnan(x)]
            q, lo, hi, qlo, qhi = _intervals(x)
            out.append((s, c, m, x.size, float(np.mean(x)) if x.size else math.nan,
                        float(np.std(x, ddof=1)) if x.size > 1 else math.nan,
                        float(np.median(x)) if x.size else math.nan, lo, hi, q, qlo, qhi))
        return pd.DataFrame(out, columns=["scenario", "controller", "metric", "n", "mean", "std", "median",
                                          "ci_low", "ci_high", "iqm", "iqm_low", "iqm_high"])

    def table(self, metric: str, stat: str = "mean") -> pd.DataFrame:
        """One metric's ``stat`` (a `summary` column: mean, iqm, median, ci_low, n ...) as scenario × controller."""
        s = self.summary()
        if metric not in set(s["metric"]):
            from ..core.errors import unknown_name

            raise unknown_name("metric", metric, sorted(set(s["metric"])))
        s = s[s["metric"] == metric]
        t = s.pivot(index="scenario", columns="controller", values=stat)
        sc = list(dict.fromkeys(self.cells["scenario"]))
        ct = list(dict.fromkeys(self.cells["controller"]))
        return t.reindex(index=[x for x in sc if x in t.index], columns=[x for x in ct if x in t.columns])

    def wide(self) -> pd.DataFrame:
        """One row per cell, one column per metric."""
        return self.frame.pivot_table(index=["scenario", "controller", "seed"], columns="metric", values="value",
                                      sort=False).reset_index()

    def __repr__(self) -> str:
        n_ok = int((self.cells["status"] == "ok").sum())
        return (f"Results({self.cells['scenario'].nunique()} scenarios × {self.cells['controller'].nunique()} "
                f"controllers × {self.cells['seed'].nunique()} seeds: {n_ok}/{len(self.cells)} cells ok)")

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write the results into the directory ``path``.

        Files: ``results.csv`` (tidy), ``cells.csv``, ``summary.csv``, ``config.json``, ``learn.json``
        and ``trajectories/*.npz``.

        Raises:
            FileExistsError: ``path`` already holds results and ``overwrite`` is False.
        """
        out = Path(path)
        if out.exists() and not out.is_dir():
            raise FileExistsError(f"{out} is a file, not a directory")
        if (out / "results.csv").exists() and not overwrite:
            raise FileExistsError(f"{out} already holds results; choose another directory or pass overwrite=True")
        out.mkdir(parents=True, exist_ok=True)
        tdir, fresh = out / "trajectories", out / "trajectories.new"
        shutil.rmtree(fresh, ignore_errors=True)  # a save that was interrupted
        fresh.mkdir()
        # written beside the old folder first: the trajectories may be read from it
        self.trajectories.save_into(fresh, lambda key: f"{cell_slug(*key)}.npz")
        if tdir.exists():
            shutil.rmtree(tdir)
        fresh.rename(tdir)
        atomic_write_text(out / "config.json", json.dumps({"format": RESULTS_FORMAT, **self.config,
                                                           "metric_info": self.metric_info}, indent=2, default=str))
        learn = [{"scenario": k[0], "controller": k[1], "seed": k[2], **v} for k, v in self.learn.items()]
        atomic_write_text(out / "learn.json", json.dumps(learn, indent=2, default=str))
        atomic_write_text(out / "summary.csv", self.summary().to_csv(index=False))
        atomic_write_text(out / "cells.csv", self.cells.to_csv(index=False))
        atomic_write_text(out / "results.csv", self.frame.to_csv(index=False))  # last: marks a complete save
        return out

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Results:
        """Read a directory written by `save`.

        Raises:
            FileNotFoundError: ``path`` holds no saved results (names the missing file).
            DamagedResultsError: a file of it cannot be read as what it should be (names the file and
                what is wrong).
        """
        d = Path(path)
        for f in ("results.csv", "cells.csv", "config.json"):
            if not (d / f).is_file():
                raise FileNotFoundError(f"{d} holds no saved comparison: {f} is missing")
        # only an empty value is missing: a scenario, controller or metric named "NA" is a name
        frame = _read_table(d / "results.csv", COLUMNS, {"seed": int, "value": float, "scenario": str,
                                                         "controller": str, "metric": str},
                            keep_default_na=False, na_values={"value": [""]})
        cells = _read_table(d / "cells.csv", CELL_COLUMNS, {"seed": int, "wall_s": float, "scenario": str,
                                                            "controller": str, "status": str, "error": str},
                            keep_default_na=False)
        config = _read_json(d / "config.json", dict)
        fmt = config.pop("format", RESULTS_FORMAT)
        if fmt != RESULTS_FORMAT:
            raise DamagedResultsError(f"{d / 'config.json'} is not a saved comparison's (format {fmt!r})")
        metric_info = config.pop("metric_info", {})
        trajs = {}
        for s, c, n in cells[cells["status"] != "failed"][["scenario", "controller", "seed"]].itertuples(index=False):
            f = d / "trajectories" / f"{cell_slug(s, c, int(n))}.npz"
            if f.is_file():
                try:
                    trajs[(s, c, int(n))] = Trajectory.load(f)
                except Exception as exc:  # truncated or foreign archives
                    raise DamagedResultsError(f"{f} is damaged: {_why(exc)}") from None
        learn = {}
        if (d / "learn.json").is_file():
            rows = _read_json(d / "learn.json", list)
            try:
                for row in rows:
                    key = (str(row.pop("scenario")), str(row.pop("controller")), int(row.pop("seed")))
                    learn[key] = row
            except (AttributeError, KeyError, TypeError, ValueError) as exc:
                raise DamagedResultsError(f"{d / 'learn.json'} is damaged: a row lacks its key ({_why(exc)})") from None
        return cls(frame, cells, TrajectoryStore(trajs), learn, config, metric_info)


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0][:120]}" if str(exc) else type(exc).__name__


def _read_table(f: Path, columns: list[str], types: dict[str, Any], **kw: Any) -> pd.DataFrame:
    """A saved CSV with its columns and types, or `DamagedResultsError` naming the file and the fault."""
    # text columns are read as text: a scenario or controller named "007" or "1e3" is not a number
    kw["dtype"] = {k: str for k, v in types.items() if v is str}
    try:
        t = pd.read_csv(f, **_EXACT, **kw)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise DamagedResultsError(f"{f} is damaged: {_why(exc)}") from None
    missing = [c for c in columns if c not in t.columns]
    if missing:
        raise DamagedResultsError(f"{f} is damaged: columns {missing} are missing (truncated or not a controlkit file)")
    try:
        return t.astype(types)
    except (ValueError, TypeError) as exc:
        raise DamagedResultsError(f"{f} is damaged: a value does not fit its column ({_why(exc)})") from None


def _read_json(f: Path, kind: type) -> Any:
    try:
        v = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DamagedResultsError(f"{f} is damaged: {_why(exc)}") from None
    if not isinstance(v, kind):
        raise DamagedResultsError(f"{f} is damaged: expected a JSON {kind.__name__}, got {type(v).__name__}")
    return v
