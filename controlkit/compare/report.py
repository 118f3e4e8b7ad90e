"""A comparison's report: Markdown and a self-contained HTML page with the tables and the figures."""

from __future__ import annotations

import html
import math
import os
from pathlib import Path

import pandas as pd

from ..core.io import atomic_write_text
from .results import Results

__all__ = ["format_table", "write_report"]

#: The metrics shown first (the rest follow in registry order).
HEADLINE = ("success", "total_cost", "task_reward", "tracking_rmse", "final_state_error", "time_to_success",
            "max_abs_u", "constraint_violation_max", "compute_median_s", "compute_p95_s", "failed_steps",
            "interaction_s", "train_wall_s")


def _fmt(v: float) -> str:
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
        txt = _fmt(r.mean) if r.ci_low == r.ci_high else f"{_fmt(r.mean)} [{_fmt(r.ci_low)}, {_fmt(r.ci_high)}]"
        total = int(n_seeds.get((r.scenario, r.controller), r.n))
        if r.n < total:
            txt += f" (n={r.n}/{total})"
        cells[(r.scenario, r.controller)] = txt
    scns = list(dict.fromkeys(results.cells["scenario"]))
    ctls = list(dict.fromkeys(results.cells["controller"]))
    df = pd.DataFrame("", index=scns, columns=ctls)
    for (sc, c), txt in cells.items():
        df.loc[sc, c] = txt
    df.index.name = "scenario"
    return df


def _markdown(df: pd.DataFrame) -> str:
    cols = [df.index.name or ""] + [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for idx, row in df.iterrows():
        lines.append("| " + " | ".join([str(idx)] + [str(v) if str(v) else "–" for v in row]) + " |")
    return "\n".join(lines)


def write_report(results: Results, out_dir: str | os.PathLike[str], *, title: str | None = None,
                 figures: bool = True) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` (and ``figures/``) into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    title = title or results.config.get("title") or "controlkit comparison"
    figs: list[Path] = []
    if figures:
        from .plots import plot_comparison

        figs = plot_comparison(results, out / "figures")
    have = set(results.frame.loc[results.frame["value"].notna(), "metric"])
    order = [m for m in HEADLINE if m in have] + [m for m in results.metric_info if m in have and m not in HEADLINE]
    n_ok = int((results.cells["status"] == "ok").sum())
    seeds = sorted(set(results.cells["seed"]))
    intro = (f"{results.cells['scenario'].nunique()} scenarios × {results.cells['controller'].nunique()} controllers × "
             f"{len(seeds)} seeds ({seeds[0]}..{seeds[-1]}): {n_ok}/{len(results.cells)} cells ran. "
             "Each entry: mean over seeds [95 % bootstrap interval of the mean]; – : not run or not defined.")
    md = [f"# {title}", "", intro, ""]
    hb = [f"<h1>{html.escape(title)}</h1>", f"<p>{html.escape(intro)}</p>"]
    for m in order:
        info = results.metric_info.get(m, {})
        head = f"{m}" + (f" [{info['unit']}]" if info.get("unit") else "") + \
            (f" — {info['better']} is better" if info.get("better") else "")
        desc = info.get("description", "")
        df = format_table(results, m)
        md += [f"## {head}", "", desc, "", _markdown(df), ""]
        hb += [f"<h2>{html.escape(head)}</h2>", f"<p>{html.escape(desc)}</p>",
               df.to_html(escape=True, na_rep="–", border=0, classes="tbl")]
    failed = results.failed
    if len(failed):
        md += ["## Failed cells", "", _markdown(failed.set_index("scenario")[["controller", "seed", "error"]]), ""]
        hb += ["<h2>Failed cells</h2>", failed.to_html(index=False, escape=True, border=0, classes="tbl")]
    if figs:
        md += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figs] + [""]
        hb += ["<h2>Figures</h2>"] + [f'<figure><img src="figures/{html.escape(p.name)}" alt="{html.escape(p.stem)}">'
                                      f"<figcaption>{html.escape(p.stem)}</figcaption></figure>" for p in figs]
    style = ("body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em}"
             ".tbl{border-collapse:collapse;font-size:0.85em}.tbl td,.tbl th{border-bottom:1px solid #ddd;"
             "padding:3px 8px;text-align:right}img{max-width:100%}figure{margin:1em 0}")
    page = (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>" + "\n".join(hb) + "</body></html>")
    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, "\n".join(md))
    atomic_write_text(html_path, page)
    return md_path, html_path
