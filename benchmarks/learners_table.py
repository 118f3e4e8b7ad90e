"""The learners' comparison's tables, from the cell records of its store (benchmarks/results/learners).

`benchmarks/tables.py` puts `render` (success per scenario and controller) into BENCHMARKS.md and
writes `detail` (every figure per cell group) to docs/learners.md. Only finished cells are counted;
a group states its n, and the cells planned but not yet run are counted apart.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np

from controlkit.compare.stats import interval, iqm

STORE = Path(__file__).resolve().parent / "results" / "learners"
SHORT = {"mcpilco-cartpole/swing-up": "MC-PILCO cart-pole", "qube/swing-up-saturating": "Qube",
         "quanser-cartpole/swing-up-saturating": "Quanser cart-pole", "ball-balancer/stabilize-50hz": "Ball Balancer",
         "mujoco-cartpole/swing-up": "MuJoCo cart-pole"}


def records(store: Path = STORE) -> list[dict]:
    """The finished cells' records, in a stable order."""
    return [json.loads(p.read_text()) for p in sorted((store / "cells").glob("*.json"))]


def _groups(recs: list[dict]) -> dict[tuple[str, str], list[dict]]:
    out: dict[tuple[str, str], list[dict]] = {}
    for r in recs:
        out.setdefault((r["key"][0], r["key"][1]), []).append(r)
    return out


def _order(recs: list[dict]) -> tuple[list[str], list[str]]:
    scn = [s for s in SHORT if any(r["key"][0] == s for r in recs)]
    scn += sorted({r["key"][0] for r in recs} - set(scn))
    names = list(planned())  # the config's order (references first, then the learners, cheap ones first)
    ctl = [c for c in names if any(r["key"][1] == c for r in recs)]
    ctl += sorted({r["key"][1] for r in recs} - set(ctl))
    return scn, ctl


def _success(g: list[dict]) -> str:
    k = sum(r["values"].get("success", 0.0) == 1.0 for r in g)
    late = sum(r["status"] == "timed-out" for r in g)
    return f"{k}/{len(g)}" + (f" ({late} t/o)" if late else "")


def render(store: Path = STORE) -> list[str]:
    """Success k/n per controller (rows) and scenario (columns); ``t/o``: cells stopped at their wall budget."""
    recs = records(store)
    if not recs:
        return ["No cell has finished yet."]
    scn, ctl = _order(recs)
    g = _groups(recs)
    lines = ["| controller | " + " | ".join(SHORT.get(s, s) for s in scn) + " |", "|---|" + "---|" * len(scn)]
    for c in ctl:
        lines.append(f"| {c} | " + " | ".join(_success(g[(s, c)]) if (s, c) in g else "–" for s in scn) + " |")
    n = len(recs)
    lines += ["", f"{n} cells finished; return (IQM, 95 % interval), interaction, training time and compute per "
                  "step: docs/learners.md."]
    return lines


def _finite(v: list) -> np.ndarray:
    a = np.array([math.nan if x is None else x for x in v], dtype=np.float64)
    return a[np.isfinite(a)]


def _fmt_ci(x: np.ndarray) -> str:
    if x.size == 0:
        return "–"
    if x.size < 2:
        return f"{x[0]:.3g}"
    lo, hi = interval(x, "iqm")
    return f"{float(iqm(x)):.3g} [{lo:.3g}, {hi:.3g}]"


def _first_success(r: dict) -> float:
    """Interaction seconds at the learner's first successful episode (trial or evaluation); NaN: none."""
    learn = r.get("learn") or {}
    for t in learn.get("trials", []):
        if t.get("success") in (True, 1.0) and t.get("interaction_s") is not None:
            return float(t["interaction_s"])
    return math.nan


def _med(v: list[float], fmt: str) -> str:
    a = np.array([x for x in v if x is not None and np.isfinite(x)], dtype=np.float64)
    return format(float(np.median(a)), fmt) if a.size else "–"


def detail(store: Path = STORE) -> list[str]:
    """One row per scenario and controller: every figure of the comparison's table."""
    recs = records(store)
    scn, ctl = _order(recs)
    g = _groups(recs)
    lines = ["| scenario | controller | n | success | return IQM [95 % CI] | interaction s | first success at s | "
             "training min | ms per step | late calls |", "|---|---|---|---|---|---|---|---|---|---|"]
    for s in scn:
        for c in ctl:
            if (s, c) not in g:
                continue
            rows = g[(s, c)]
            ret = _finite([r["values"].get("task_reward") for r in rows])
            if ret.size == 0:  # no reference reward on this plant: minus the cost
                ret = _finite([-r["values"].get("total_cost", math.nan) for r in rows])
            learner = any("interaction_s" in r["values"] for r in rows)
            first = [_first_success(r) for r in rows]
            lines.append("| " + " | ".join([
                SHORT.get(s, s), c, str(len(rows)), _success(rows), _fmt_ci(ret),
                _med([r["values"].get("interaction_s") for r in rows], ".0f") if learner else "–",
                (_med(first, ".0f") + f" ({sum(np.isfinite(first))} seeds)") if learner and any(np.isfinite(first))
                else "–",
                _med([r["values"].get("train_wall_s", math.nan) / 60 for r in rows], ".1f") if learner else "–",
                _med([1e3 * r["values"].get("compute_median_s", math.nan) for r in rows], ".2f"),
                _med([r["values"].get("deadline_misses", math.nan) for r in rows], ".0f")]) + " |")
    return lines


CONFIG = Path(__file__).resolve().parents[1] / "configs" / "learners.toml"


@functools.lru_cache(maxsize=4)
def planned(config: Path = CONFIG) -> dict[str, int]:
    """Cells per controller name that the config plans (its scenarios × its seeds), without building anything."""
    from controlkit.compare.config import load_config

    cfg = load_config(config)
    out: dict[str, int] = {}
    for c in cfg.controllers:
        n_scn = len(cfg.scenarios) if c.scenarios is None else len(c.scenarios)
        out[c.name] = out.get(c.name, 0) + n_scn * len(cfg.seeds if c.seeds is None else c.seeds)
    return out


def cost(store: Path = STORE, config: Path = CONFIG, workers: int = 2) -> list[str]:
    """Per controller: cells done of planned, the median and total cell seconds, and what is left at that median."""
    recs = records(store)
    plan = planned(config)
    lines = ["| controller | cells done | median s per cell | cell-hours so far | cell-hours left (at the median) |",
             "|---|---|---|---|---|"]
    total_left = 0.0
    for c, n in plan.items():
        walls = [r["wall_s"] for r in recs if r["key"][1] == c]
        med = float(np.median(walls)) if walls else math.nan
        left = (n - len(walls)) * med if walls else math.nan
        total_left += 0.0 if math.isnan(left) else left
        lines.append(f"| {c} | {len(walls)} of {n} | {'–' if not walls else f'{med:.0f}'} | "
                     f"{sum(walls) / 3600:.2f} | {'–' if math.isnan(left) else f'{left / 3600:.1f}'} |")
    lines += ["", f"At these medians the measured controllers' remaining cells take about {total_left / 3600:.1f} "
                  f"cell-hours: {total_left / 3600 / workers:.1f} h of wall-clock on {workers} one-thread workers "
                  "(process pool or Dask: the cells are independent, so the wall-clock divides by the workers up "
                  "to the longest cell)."]
    return lines


def figure(path: Path, store: Path = STORE) -> Path | None:
    """The success-against-interaction figure of the store's cells (`controlkit.compare.plots.plot_data_efficiency`)."""
    from controlkit.compare import load_store
    from controlkit.compare.plots import plot_data_efficiency

    if not records(store):
        return None
    path.parent.mkdir(parents=True, exist_ok=True)
    from controlkit.compare.plots import plot_aggregate, plot_score_efficiency

    res = load_store(store)
    plot_aggregate(res, path.with_name(path.name.replace("data_efficiency", "aggregate")))
    plot_score_efficiency(res, path.with_name(path.name.replace("data_efficiency", "score_efficiency")))
    return plot_data_efficiency(res, path)


def headline(store: Path = STORE) -> tuple[str, str] | None:
    """(answer, n) of the headline's learners row: per plant, each learner that succeeded with its k/n
    and median interaction, then the learners without any success; None before a learner cell has finished."""
    recs = [r for r in records(store) if "interaction_s" in r["values"]]  # recorded for every learner
    if not recs:
        return None
    scn, ctl = _order(recs)
    g = _groups(recs)
    parts = []
    for s in scn:
        got = [f"{c} {_success(g[(s, c)])} ({np.median([r['values']['interaction_s'] for r in g[(s, c)]]):.0f} s)"
               for c in ctl if (s, c) in g and any(r["values"].get("success") == 1.0 for r in g[(s, c)])]
        parts.append(f"{SHORT.get(s, s)}: " + (", ".join(got) if got else "none yet"))
    never = [f"{c} (0/{sum(len(g[(s, c)]) for s in scn if (s, c) in g)})" for c in ctl
             if not any(r["values"].get("success") == 1.0 for s in scn for r in g.get((s, c), []))]
    if never:
        parts.append("no success anywhere: " + ", ".join(never))
    ns = sorted({len(v) for v in g.values()})
    return "; ".join(parts), f"{ns[0]}-{ns[-1]} per cell" if len(ns) > 1 else str(ns[0])
