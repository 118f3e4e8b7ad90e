"""Plots of a comparison: trajectories, metric boxes, compute times, MC-PILCO runs (learners: `plots_learners`)."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from concurrent.futures import Executor, Future
from pathlib import Path
from typing import TYPE_CHECKING

from ..core.trajectory import Trajectory
from .figure_style import color_map, pyplot, save, slug
from .plots_learners import plot_aggregate, plot_data_efficiency, plot_learning, plot_score_efficiency
from .results import TrajectoryStore

if TYPE_CHECKING:
    from .results import Results

__all__ = [
    "PendingFigures",
    "plot_aggregate",
    "plot_comparison",
    "plot_compute_times",
    "plot_data_efficiency",
    "plot_learning",
    "plot_mcpilco_run",
    "plot_metric_boxes",
    "plot_scenario_trajectories",
    "plot_score_efficiency",
    "plot_success_over_trials",
    "plot_trajectories",
    "start_figures",
]


def trajectories_figure_name(scenario: str) -> str:
    """The file name of a scenario's trajectory figure in `plot_comparison`'s folder."""
    return f"trajectories_{slug(scenario)}.png"


def plot_scenario_trajectories(results: Results, scenario: str, path: str | os.PathLike[str], *,
                               max_states: int = 4) -> Path:
    """One scenario's position states (up to ``max_states``) and first input against time.

    Every controller in its colour, every seed a line (the first seed bold).
    """
    plt = pyplot()
    keys = [k for k in results.trajectories if k[0] == scenario]
    colors = color_map(list(dict.fromkeys(results.cells["controller"])))
    tr0 = results.trajectories[keys[0]] if keys else None
    names = (tr0.meta.get("position_states") or list(tr0.state_names)) if tr0 else []
    names = names[:max_states]
    n = len(names) + 1
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.2), squeeze=False)
    seed0 = min((k[2] for k in keys), default=0)
    for key in keys:
        tr = results.trajectories[key]
        c = colors[key[1]]
        bold = key[2] == seed0
        for j, s in enumerate(names):
            axes[0, j].plot(tr.t, tr.state(s), color=c, lw=1.8 if bold else 0.7, alpha=1.0 if bold else 0.35,
                            label=key[1] if bold else None)
        axes[0, -1].step(tr.t[:-1], tr.u[:, 0], where="post", color=c, lw=1.4 if bold else 0.6,
                         alpha=1.0 if bold else 0.3)
    for j, s in enumerate(names):
        axes[0, j].set_title(s)
        axes[0, j].set_xlabel("t [s]")
        axes[0, j].grid(alpha=0.3)
    if tr0 is not None:
        axes[0, -1].set_title(tr0.input_names[0] if tr0.input_names else "u0")
    axes[0, -1].set_xlabel("t [s]")
    axes[0, -1].grid(alpha=0.3)
    if keys:
        axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{scenario}: every seed (bold: seed {seed0})", fontsize=10)
    return save(fig, path)


def plot_metric_boxes(results: Results, metric: str, path: str | os.PathLike[str]) -> Path:
    """Box plot of one metric per controller, one panel per scenario (points: seeds)."""
    plt = pyplot()
    import numpy as np

    f = results.frame[results.frame["metric"] == metric]
    scns = list(dict.fromkeys(results.cells["scenario"]))
    colors = color_map(list(dict.fromkeys(results.cells["controller"])))
    ncol = min(4, len(scns))
    nrow = -(-len(scns) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(max(3.4 * ncol, 4), 3.4 * nrow), squeeze=False)
    for ax in axes.ravel()[len(scns):]:
        ax.set_visible(False)
    for j, s in enumerate(scns):
        ax = axes[j // ncol, j % ncol]
        g = f[f["scenario"] == s]
        ctls = [c for c in dict.fromkeys(g["controller"]) if g[g["controller"] == c]["value"].notna().any()]
        data = [g[g["controller"] == c]["value"].dropna().to_numpy() for c in ctls]
        if data:
            bp = ax.boxplot(data, patch_artist=True, widths=0.6)
            for patch, c in zip(bp["boxes"], ctls):
                patch.set_facecolor(colors[c])
                patch.set_alpha(0.5)
            rng = np.random.default_rng(0)
            for i, d in enumerate(data):
                ax.plot(i + 1 + rng.uniform(-0.12, 0.12, d.size), d, "k.", ms=3)
            ax.set_xticks(range(1, len(ctls) + 1), ctls, rotation=30, ha="right", fontsize=8)
        ax.set_title(s, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    unit = results.metric_info.get(metric, {}).get("unit", "")
    for r in range(nrow):
        axes[r, 0].set_ylabel(metric + (f" [{unit}]" if unit else ""))
    return save(fig, path)


def plot_compute_times(results: Results, path: str | os.PathLike[str]) -> Path:
    """Histogram (log-spaced bins) of the seconds per controller call, per controller, all scenarios pooled."""
    plt = pyplot()
    import numpy as np

    per: dict[str, list] = {}
    for (_, c, _), tr in results.trajectories.items():
        if tr.compute_s is not None and tr.compute_s.size:
            per.setdefault(c, []).append(tr.compute_s)
    colors = color_map(list(dict.fromkeys(results.cells["controller"])))
    fig, ax = plt.subplots(figsize=(6, 3.4))
    allv = np.concatenate([np.concatenate(v) for v in per.values()]) if per else np.array([1e-6, 1e-3])
    allv = allv[allv > 0]
    bins = np.logspace(np.log10(max(allv.min(), 1e-7)), np.log10(allv.max() * 1.01 + 1e-12), 40)
    for c, v in per.items():
        v = np.concatenate(v)
        ax.hist(v[v > 0], bins=bins, histtype="step", lw=1.5, color=colors[c],
                label=f"{c} (median {np.median(v):.2g} s)")
    ax.set_xscale("log")
    ax.set_xlabel("seconds per controller call")
    ax.set_ylabel("steps")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return save(fig, path)


_Job = tuple[Callable[..., "Path | None"], tuple]


def _figure_jobs(results: Results, out: Path, metrics: tuple[str, ...]) -> list[_Job]:
    """(function, arguments) of every comparison figure; each job gets the trajectories it draws, no others."""
    import dataclasses

    none = dataclasses.replace(results, trajectories=TrajectoryStore())
    jobs: list[_Job] = []
    for s in dict.fromkeys(results.cells["scenario"]):
        mine = results.trajectories.select(lambda k, s=s: k[0] == s)
        if len(mine):
            jobs.append((plot_scenario_trajectories, (dataclasses.replace(results, trajectories=mine), s,
                                                      out / trajectories_figure_name(s))))
    have = set(results.frame.loc[results.frame["value"].notna(), "metric"])
    jobs += [(plot_metric_boxes, (none, m, out / f"box_{m}.png")) for m in metrics if m in have]
    if len(results.trajectories):
        jobs.append((plot_compute_times, (results, out / "compute_times.png")))
    jobs += [(plot_learning, (none, out / "learning.png")),
             (plot_data_efficiency, (none, out / "data_efficiency.png")),
             (plot_aggregate, (none, out / "aggregate.png")),
             (plot_score_efficiency, (none, out / "score_efficiency.png"))]
    return jobs


class PendingFigures:
    """Comparison figures being drawn (`start_figures`): `paths` waits for them and lists the written files."""

    def __init__(self, results: list[Future[Path | None]] | list[Path | None]) -> None:
        self._results = results

    def paths(self) -> list[Path]:
        """The written figures' paths, in the report's order (waits for the figures still being drawn)."""
        out = [r.result() if isinstance(r, Future) else r for r in self._results]
        return [p for p in out if p is not None]


def start_figures(results: Results, out_dir: str | os.PathLike[str],
                  metrics: tuple[str, ...] = ("total_cost", "success", "tracking_rmse"), *,
                  executor: Executor | None = None) -> PendingFigures:
    """`plot_comparison`'s figures, handed to ``executor`` to draw while this process goes on.

    Without an executor they are drawn here, before this returns.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jobs = _figure_jobs(results, out, metrics)
    if executor is None:
        return PendingFigures([fn(*args) for fn, args in jobs])
    return PendingFigures([executor.submit(fn, *args) for fn, args in jobs])


def plot_comparison(results: Results, out_dir: str | os.PathLike[str],
                    metrics: tuple[str, ...] = ("total_cost", "success", "tracking_rmse"), *,
                    executor: Executor | None = None) -> list[Path]:
    """Every comparison figure into ``out_dir``: trajectories per scenario, metric boxes, compute times, learning.

    ``executor`` (a `concurrent.futures.Executor`, a process pool say) draws the figures in parallel;
    the figures are the same either way.
    """
    return start_figures(results, out_dir, metrics, executor=executor).paths()


def plot_trajectories(trajs: Mapping[str, Trajectory], path: str | os.PathLike[str]) -> Path:
    """One column per trajectory: states (top) and inputs (bottom) against time; saved as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(trajs)
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 5.5), squeeze=False, sharex="col")
    for j, (name, tr) in enumerate(trajs.items()):
        for i, s in enumerate(tr.state_names):
            axes[0, j].plot(tr.t, tr.x[:, i], label=s)
        axes[0, j].set_title(name)
        axes[0, j].legend(fontsize=8)
        axes[0, j].grid(alpha=0.3)
        for i, s in enumerate(tr.input_names):
            axes[1, j].step(tr.t[:-1], tr.u[:, i], where="post", label=s)
        axes[1, j].set_xlabel("t [s]")
        axes[1, j].legend(fontsize=8)
        axes[1, j].grid(alpha=0.3)
    axes[0, 0].set_ylabel("state")
    axes[1, 0].set_ylabel("input")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_mcpilco_run(run_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str]) -> list[Path]:
    """Particle rollouts vs the real rollout per trial, and the cost per optimisation step per trial."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    run, out = Path(run_dir), Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = json.loads((run / "summary.json").read_text())
    trials = [r["trial"] for r in summary["trials"]]
    written = []
    if not trials:
        return written
    fig, ax = plt.subplots(figsize=(7, 4))
    for k in trials:
        with np.load(run / f"trial_{k:02d}" / "optimization.npz", allow_pickle=False) as d:
            ax.plot(d["cost"], label=f"trial {k}")
    ax.set_xlabel("optimisation step")
    ax.set_ylabel("mean particle cost")
    ax.set_title(f"{summary['scenario']} seed {summary['seed']}")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "cost_per_step.png", dpi=100)
    plt.close(fig)
    written.append(out / "cost_per_step.png")
    for k in trials:
        tr = Trajectory.load(run / f"trial_{k:02d}" / "rollout.npz")
        with np.load(run / f"trial_{k:02d}" / "particles.npz", allow_pickle=False) as d:
            xp, tp = d["x"], d["t"]
        n = tr.x.shape[1]
        fig, axes = plt.subplots(1, n, figsize=(3.5 * n, 3), squeeze=False)
        for i in range(n):
            a = axes[0, i]
            if xp.shape[1]:
                a.plot(tp, xp[:, :, i], color="tab:blue", alpha=0.15, lw=0.8)
            a.plot(tr.t, tr.x[:, i], "k", lw=2, label="plant")
            a.set_title(tr.state_names[i] if tr.state_names else f"x{i}")
            a.set_xlabel("t [s]")
        axes[0, 0].legend()
        fig.suptitle(f"trial {k}: particles (blue) vs plant (black)")
        fig.tight_layout()
        path = out / f"trial_{k:02d}_particles.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def plot_success_over_trials(summaries: list[dict], path: str | os.PathLike[str]) -> Path:
    """Fraction of seeds that succeeded at each trial (summaries: the runs' summary.json contents)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    n = max(len(s["trials"]) for s in summaries)
    rate = [np.mean([bool(s["trials"][k]["success"]) for s in summaries if len(s["trials"]) > k]) for k in range(n)]
    first = [np.mean([any(bool(t["success"]) for t in s["trials"][: k + 1]) for s in summaries
                      if len(s["trials"]) > k]) for k in range(n)]
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(range(n), rate, "o-", label="success at this trial")
    ax.plot(range(n), first, "s--", alpha=0.7, label="first success by this trial")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xticks(range(n))
    ax.legend(loc="upper left", fontsize=8)
    ax.set_xlabel("trial (0-based)")
    ax.set_ylabel(f"success rate ({len(summaries)} seeds)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
