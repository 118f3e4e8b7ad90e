"""A comparison's report, laid out as a results section: Markdown and a self-contained HTML page.

At the top the run's provenance (when, the command, the commit, versions, machine, seeds). Then
one section per scenario: a compact table of the key metrics (success, cost or reward, time to
success, compute per call in ms; rows the controllers, every entry the mean over the seeds with its
95 % bootstrap interval, the best in each column in bold), with the scenario's trajectory figure
beside it. Then the figures across scenarios, and every metric's full table behind a toggle
(``<details>``). Rows and columns with no value are left out.
"""

from __future__ import annotations

import html
import math
import os
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import pandas as pd

from ..core.io import atomic_write_text
from .plots import PendingFigures, start_figures, trajectories_figure_name
from .results import Results

__all__ = ["KEY_METRICS", "format_table", "key_table", "write_report"]

#: The metrics of the full tables, in this order first (the rest follow in registry order).
HEADLINE = ("success", "total_cost", "task_reward", "tracking_rmse", "final_state_error", "time_to_success",
            "max_abs_u", "constraint_violation_max", "compute_median_s", "compute_p95_s", "failed_steps",
            "interaction_s", "train_wall_s")
#: The per-scenario table's columns: (metric, header, scale to the shown unit).
KEY_METRICS = (("success", "success", 1.0), ("total_cost", "cost", 1.0), ("task_reward", "reward", 1.0),
               ("tracking_rmse", "tracking RMSE", 1.0), ("time_to_success", "time to success [s]", 1.0),
               ("compute_median_s", "compute per call [ms]", 1e3), ("deadline_misses", "late calls", 1.0),
               ("interaction_s", "interaction [s]", 1.0))


def _fmt(v: float | None) -> str:
    """A number for people: 3 significant digits, no exponent between 1e-3 and 1e5."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e5):
        return f"{v:.2e}"
    return f"{v:.3g}" if a < 100 else f"{v:.1f}"


def format_table(results: Results, metric: str) -> pd.DataFrame:
    """Scenario rows × controller columns of ``mean [ci_low, ci_high]`` (n if some seeds lack a value)."""
    s = results.summary()
    s = s[s["metric"] == metric]
    n_seeds = results.cells.groupby(["scenario", "controller"]).size()
    cells = {}
    for r in s.itertuples(index=False):
        if r.n == 0:
            continue
        cells[(r.scenario, r.controller)] = _entry(r, 1.0, int(n_seeds.get((r.scenario, r.controller), r.n)))
    scns = list(dict.fromkeys(results.cells["scenario"]))
    ctls = list(dict.fromkeys(results.cells["controller"]))
    df = pd.DataFrame("", index=scns, columns=ctls)
    for (sc, c), txt in cells.items():
        df.loc[sc, c] = txt
    df.index.name = "scenario"
    return df


def _entry(r: Any, scale: float, total: int) -> str:
    """``mean [low, high]`` of a summary row (a namedtuple or a Series), scaled; n when seeds lack a value."""
    get = r.__getitem__ if isinstance(r, pd.Series) else lambda k: getattr(r, k)
    m, lo, hi, n = get("mean") * scale, get("ci_low") * scale, get("ci_high") * scale, int(get("n"))
    txt = _fmt(m) if lo == hi else f"{_fmt(m)} [{_fmt(lo)}, {_fmt(hi)}]"
    return txt + (f" (n={n}/{total})" if n < total else "")


def key_table(results: Results, scenario: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One scenario's key metrics: (text table, boolean table of the best entry per column).

    Rows: the controllers run on it; columns: the `KEY_METRICS` that have a value there.
    """
    s = results.summary()
    s = s[(s["scenario"] == scenario) & (s["n"] > 0)]
    n_seeds = results.cells[results.cells["scenario"] == scenario].groupby("controller").size()
    ctls = [c for c in dict.fromkeys(results.cells.loc[results.cells["scenario"] == scenario, "controller"])]
    text, best = pd.DataFrame(index=ctls), pd.DataFrame(index=ctls)
    for metric, header, scale in KEY_METRICS:
        rows = s[s["metric"] == metric].set_index("controller")
        if rows.empty:
            continue
        if metric == "success":  # k of n seeds, as a success rate is read
            text[header] = [f"{round(rows.loc[c, 'mean'] * rows.loc[c, 'n'])}/{int(n_seeds.get(c, 0))}"
                            if c in rows.index else "" for c in ctls]
        else:
            text[header] = [_entry(rows.loc[c], scale, int(n_seeds.get(c, 0))) if c in rows.index else ""
                            for c in ctls]
        better = results.metric_info.get(metric, {}).get("better")
        # the best among the entries every seed contributed to (a mean over a few seeds is not comparable)
        means = pd.Series({c: rows.loc[c, "mean"] for c in ctls
                           if c in rows.index and rows.loc[c, "n"] == n_seeds.get(c, 0)}, dtype=float)
        mark = pd.Series(False, index=ctls)
        if better in ("higher", "lower") and means.notna().sum() > 1 and means.nunique() > 1:
            target = means.max() if better == "higher" else means.min()
            mark[means.index[means == target]] = True
        best[header] = mark
    text.index.name = "controller"
    return text, best


def _markdown(df: pd.DataFrame, best: pd.DataFrame | None = None) -> str:
    cols = [df.index.name or ""] + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for idx, row in df.iterrows():
        vals = []
        for c, v in row.items():
            v = str(v) if str(v) else "–"
            vals.append(f"**{v}**" if best is not None and bool(best.loc[idx, c]) else v)
        lines.append("| " + " | ".join([str(idx)] + vals) + " |")
    return "\n".join(lines)


def _html_table(df: pd.DataFrame, best: pd.DataFrame | None = None) -> str:
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in [df.index.name or "", *df.columns])
    body = []
    for idx, row in df.iterrows():
        tds = [f"<th>{html.escape(str(idx))}</th>"]
        for c, v in row.items():
            v = html.escape(str(v)) if str(v) else "–"
            tds.append(f"<td class='best'>{v}</td>" if best is not None and bool(best.loc[idx, c]) else f"<td>{v}</td>")
        body.append("<tr>" + "".join(tds) + "</tr>")
    return f"<table class='tbl'><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _provenance(results: Results) -> list[str]:
    p = results.config.get("provenance") or {}
    seeds = sorted(set(results.cells["seed"]))
    items = [("seeds", f"{seeds[0]}..{seeds[-1]} (n = {len(seeds)})" if seeds else "none")]
    for key, label in (("started", "run"), ("command", "command"), ("commit", "commit"), ("machine", "machine")):
        if p.get(key):
            items.append((label, str(p[key])))
    if p.get("python"):
        v = p.get("versions", {})
        items.append(("versions", ", ".join([f"Python {p['python']}"] + [f"{k} {x}" for k, x in v.items()])))
    return [f"{k}: {v}" for k, v in items]


def _scenario_sections(results: Results, figs: list[Path], md: list[str], hb: list[str]) -> None:
    """Per scenario: its key table (best in bold) beside its trajectory figure."""
    by_name = {p.name: p for p in figs}
    for sc in dict.fromkeys(results.cells["scenario"]):
        text, best = key_table(results, sc)
        text = text.loc[(text != "").any(axis=1), (text != "").any(axis=0)] if not text.empty else text
        best = best.loc[text.index, text.columns] if not text.empty else best
        fig = by_name.get(trajectories_figure_name(sc))
        md += [f"## {sc}", ""]
        hb.append(f"<section><h2>{html.escape(sc)}</h2><div class='row'>")
        if text.empty or not len(text.columns):
            md += ["No metric has a value here.", ""]
            hb.append("<p>No metric has a value here.</p>")
        else:
            md += [_markdown(text, best), ""]
            hb.append(f"<div class='key'>{_html_table(text, best)}</div>")
        if fig is not None:
            md += [f"![{sc}: trajectories](figures/{fig.name})", ""]
            hb.append(f"<figure><img src='figures/{html.escape(fig.name)}' alt='{html.escape(sc)}: trajectories'>"
                      "</figure>")
        hb.append("</div></section>")


def _cell_sections(results: Results, md: list[str], hb: list[str]) -> None:
    """The cells stopped at their wall budget, and the failed ones with their errors."""
    late = results.timed_out
    if len(late):
        md += ["## Cells stopped at their wall budget", "", "Their learner's controller at that moment was evaluated; "
               "its learning curve so far is in learn.json.", "",
               _markdown(late.set_index("scenario")[["controller", "seed", "wall_s"]]), ""]
        hb += ["<h2>Cells stopped at their wall budget</h2>", "<p>Their learner's controller at that moment was "
               "evaluated; its learning curve so far is in learn.json.</p>",
               late[["scenario", "controller", "seed", "wall_s"]].to_html(index=False, escape=True, border=0,
                                                                           classes="tbl")]
    failed = results.failed
    if len(failed):
        md += ["## Failed cells", "", _markdown(failed.set_index("scenario")[["controller", "seed", "error"]]), ""]
        hb += ["<h2>Failed cells</h2>", failed.to_html(index=False, escape=True, border=0, classes="tbl")]


def _metric_sections(results: Results, order: list[str], md: list[str], hb: list[str]) -> None:
    """Every metric's full table, folded away in the page."""
    md += ["## Every metric", ""]
    hb += ["<h2>Every metric</h2><details><summary>the full tables, one per metric</summary>"]
    for m in order:
        info = results.metric_info.get(m, {})
        head = f"{m}" + (f" [{info['unit']}]" if info.get("unit") else "") + \
            (f" — {info['better']} is better" if info.get("better") else "")
        df = format_table(results, m)
        df = df.loc[(df != "").any(axis=1), (df != "").any(axis=0)]
        md += [f"### {head}", "", info.get("description", ""), "", _markdown(df), ""]
        hb += [f"<h3>{html.escape(head)}</h3>", f"<p>{html.escape(info.get('description', ''))}</p>",
               _html_table(df)]
    hb.append("</details>")


def write_report(results: Results, out_dir: str | os.PathLike[str], *, title: str | None = None,
                 figures: bool | PendingFigures = True, executor: Executor | None = None) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` (and ``figures/``) into ``out_dir``; returns their paths.

    ``figures``: draw them (True), leave them out (False), or the figures `start_figures` is drawing
    into ``out_dir / "figures"``. ``executor``: a `concurrent.futures.Executor` that draws them in
    parallel while the tables' bootstrap intervals are computed here.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    title = title or results.config.get("title") or "controlkit comparison"
    figs: list[Path] = []
    if figures is True:
        figures = start_figures(results, out / "figures", executor=executor)
    if figures:
        results.summary()  # the intervals (cached), while the figures are drawn
        figs = figures.paths()
    have = set(results.frame.loc[results.frame["value"].notna(), "metric"])
    order = [m for m in HEADLINE if m in have] + [m for m in results.metric_info if m in have and m not in HEADLINE]
    n_ok = int((results.cells["status"] != "failed").sum())
    n_late = len(results.timed_out)
    intro = (f"{results.cells['scenario'].nunique()} scenarios × {results.cells['controller'].nunique()} controllers: "
             f"{n_ok}/{len(results.cells)} cells ran" + (f" ({n_late} stopped at their wall budget)" if n_late else "")
             + ". Each entry: the mean over the seeds [its 95 % bootstrap "
             "interval]; bold: the best in its column; – : not run or not defined.")
    prov = _provenance(results)
    md = [f"# {title}", "", *[f"- {p}" for p in prov], "", intro, ""]
    hb = [f"<h1>{html.escape(title)}</h1>", "<ul class='prov'>" + "".join(f"<li>{html.escape(p)}</li>" for p in prov)
          + "</ul>", f"<p>{html.escape(intro)}</p>"]
    _scenario_sections(results, figs, md, hb)
    rest = [p for p in figs if not p.name.startswith("trajectories_")]
    if rest:
        md += ["## Across scenarios", ""] + [f"![{p.stem}](figures/{p.name})" for p in rest] + [""]
        hb += ["<h2>Across scenarios</h2>"] + [f"<figure><img src='figures/{html.escape(p.name)}' "
                                               f"alt='{html.escape(p.stem)}'></figure>" for p in rest]
    _cell_sections(results, md, hb)
    _metric_sections(results, order, md, hb)
    style = ("body{font-family:system-ui,sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}"
             ".prov{font-size:0.8em;color:#555;list-style:none;padding:0}.row{display:flex;flex-wrap:wrap;"
             "gap:1.5em;align-items:flex-start}.key{flex:1 1 480px}figure{flex:1 1 520px;margin:0}"
             "img{max-width:100%}.tbl{border-collapse:collapse;font-size:0.85em}.tbl td,.tbl th{border-bottom:1px "
             "solid #ddd;padding:3px 8px;text-align:right;white-space:nowrap}.tbl th{text-align:left}"
             ".best{font-weight:bold;background:#eef6ee}details{margin:1em 0}summary{cursor:pointer}")
    page = (f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>" + "\n".join(hb) + "</body></html>")
    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, "\n".join(md))
    atomic_write_text(html_path, page)
    return md_path, html_path
