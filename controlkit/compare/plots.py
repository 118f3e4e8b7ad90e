"""Plots (the only module that imports matplotlib, lazily)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..core.trajectory import Trajectory

if TYPE_CHECKING:
    from .results import Results

__all__ = [
    "plot_aggregate",
    "plot_comparison",
    "plot_compute_times",
    "plot_data_efficiency",
    "plot_learning",
    "plot_mcpilco_run",
    "plot_metric_boxes",
    "plot_scenario_trajectories",
    "plot_success_over_trials",
    "plot_trajectories",
]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | os.PathLike[str], dpi: int = 90) -> Path:
    """Lay out, write and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def _colors(names: list[str]) -> dict[str, str]:
    cyc = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
           "tab:olive", "tab:cyan"]
    return {n: cyc[i % len(cyc)] for i, n in enumerate(names)}


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "+" for c in name)


def trajectories_figure_name(scenario: str) -> str:
    """The file name of a scenario's trajectory figure in `plot_comparison`'s folder."""
    return f"trajectories_{_slug(scenario)}.png"


def plot_scenario_trajectories(results: Results, scenario: str, path: str | os.PathLike[str], *,
                               max_states: int = 4) -> Path:
    """One scenario's position states (up to ``max_states``) and first input against time.

    Every controller in its colour, every seed a line (the first seed bold).
    """
    plt = _plt()
    keys = [k for k in results.trajectories if k[0] == scenario]
    colors = _colors(list(dict.fromkeys(results.cells["controller"])))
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
    return _save(fig, path)


def plot_metric_boxes(results: Results, metric: str, path: str | os.PathLike[str]) -> Path:
    """Box plot of one metric per controller, one panel per scenario (points: seeds)."""
    plt = _plt()
    import numpy as np

    f = results.frame[results.frame["metric"] == metric]
    scns = list(dict.fromkeys(results.cells["scenario"]))
    colors = _colors(list(dict.fromkeys(results.cells["controller"])))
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
    return _save(fig, path)


def plot_compute_times(results: Results, path: str | os.PathLike[str]) -> Path:
    """Histogram (log-spaced bins) of the seconds per controller call, per controller, all scenarios pooled."""
    plt = _plt()
    import numpy as np

    per: dict[str, list] = {}
    for (_, c, _), tr in results.trajectories.items():
        if tr.compute_s is not None and tr.compute_s.size:
            per.setdefault(c, []).append(tr.compute_s)
    colors = _colors(list(dict.fromkeys(results.cells["controller"])))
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
    return _save(fig, path)


def plot_learning(results: Results, path: str | os.PathLike[str]) -> Path | None:
    """Learners against the interaction time used so far (None without learners).

    Each trial's (or episode's) success and, where the learner logs it, its return.
    """
    if not results.learn:
        return None
    plt = _plt()
    colors = _colors(list(dict.fromkeys(results.cells["controller"])))
    reps = {k: [t for t in rep.get("trials", []) if t.get("interaction_s") is not None]
            for k, rep in results.learn.items()}
    has_ret = any(t.get("return") is not None for tr in reps.values() for t in tr)
    fig, axes = plt.subplots(1, 2 if has_ret else 1, figsize=(10 if has_ret else 6, 3.4), squeeze=False)
    first = {}
    for (s, c, n), tr in reps.items():
        label = f"{c} on {s}" if first.setdefault((s, c), n) == n else None
        ok = [t for t in tr if t.get("success") is not None]
        if ok:
            axes[0, 0].plot([t["interaction_s"] for t in ok], [float(bool(t["success"])) + 0.02 * (n % 5) for t in ok],
                            "o-", color=colors[c], alpha=0.6, ms=3, label=label)
        rt = [t for t in tr if t.get("return") is not None]
        if has_ret and rt:
            axes[0, 1].plot([t["interaction_s"] for t in rt], [t["return"] for t in rt], "-", color=colors[c],
                            alpha=0.6, lw=1, label=label)
    axes[0, 0].set_xlabel("interaction time used [s]")
    axes[0, 0].set_ylabel("trial succeeded (seeds offset)")
    axes[0, 0].set_yticks([0, 1], ["no", "yes"])
    if has_ret:
        axes[0, 1].set_xlabel("interaction time used [s]")
        axes[0, 1].set_ylabel("episode return (task reward)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    return _save(fig, path)


def _learning_curve(reps: list[dict]) -> tuple[list[float], list[float]] | None:
    """Mean success of the learning episodes against median interaction, over the seeds (per trial index)."""
    import numpy as np

    per = [[(t["interaction_s"], float(bool(t["success"]))) for t in rep.get("trials", [])
            if t.get("success") is not None and t.get("interaction_s") is not None] for rep in reps]
    n = min((len(p) for p in per), default=0)
    if n < 2:
        return None
    return ([float(np.median([p[i][0] for p in per])) for i in range(n)],
            [float(np.mean([p[i][1] for p in per])) for i in range(n)])


def plot_data_efficiency(results: Results, path: str | os.PathLike[str]) -> Path | None:
    """Success against interaction seconds (log axis), one panel per scenario, every learner on one axis.

    A learner's deployed success (its final controller on the comparison's own episode) is a point at
    its median interaction, with the 95 % bootstrap interval of the mean over seeds; the success of
    its learning episodes per trial is a thin line; the controllers that learn nothing (true-model
    references) are dashed levels. None without learners.
    """
    import numpy as np

    from .stats import interval

    if not results.learn:
        return None
    plt = _plt()
    w = results.wide()
    if "success" not in w:
        return None
    scns = list(dict.fromkeys(results.cells["scenario"]))
    learners = {k[1] for k in results.learn}
    ctls = list(dict.fromkeys(results.cells["controller"]))
    colors = _colors([c for c in ctls if c in learners])
    dashes = ["--", ":", "-.", (0, (5, 1, 1, 1)), (0, (1, 3))]
    ncol = min(3, len(scns))
    nrow = -(-len(scns) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.0 * ncol, 3.8 * nrow), squeeze=False, sharey=True)
    flat = axes.ravel()
    for ax in flat[len(scns):]:
        ax.set_visible(False)
    for ax, s in zip(flat, scns):
        refs = 0
        for c in ctls:
            g = w[(w["scenario"] == s) & (w["controller"] == c)]
            succ = g["success"].dropna().to_numpy(dtype=np.float64)
            if not succ.size:
                continue
            if c not in learners:
                ax.axhline(succ.mean(), ls=dashes[refs % len(dashes)], lw=0.9, color="0.45",
                           label=f"{c} (n={succ.size})")
                refs += 1
                continue
            x = float(np.median(g["interaction_s"]))
            lo, hi = interval(succ, "mean") if succ.size > 1 and np.ptp(succ) > 0 else (succ.mean(), succ.mean())
            ax.errorbar([x], [succ.mean()], yerr=[[succ.mean() - lo], [hi - succ.mean()]], fmt="o", ms=5,
                        color=colors[c], capsize=3, label=f"{c} (n={succ.size})")
            curve = _learning_curve([rep for k, rep in results.learn.items() if k[0] == s and k[1] == c])
            if curve is not None:
                ax.plot(*curve, lw=0.8, alpha=0.6, color=colors[c])
        ax.set_xscale("log")
        ax.set_title(s, fontsize=9)
        ax.set_xlabel("interaction [s] (log)")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, loc="lower right")
    for row in axes:
        row[0].set_ylabel("success rate")
    fig.suptitle("deployed success (points, 95 % bootstrap interval over seeds), learning-episode success (lines) "
                 "and controllers that learn nothing (dashed) against interaction", fontsize=9)
    return _save(fig, path, dpi=110)


def _success_groups(results: Results) -> dict[str, dict[str, Any]]:
    """{learner: {scenario: success per seed}} of the comparison's learners."""
    w = results.wide()
    learners = list(dict.fromkeys(k[1] for k in results.learn))
    out: dict[str, dict[str, Any]] = {}
    for c in learners:
        for s, g in w[w["controller"] == c].groupby("scenario", sort=False):
            x = g["success"].dropna().to_numpy(dtype=float)
            if x.size:
                out.setdefault(c, {})[s] = x
    return out


def plot_aggregate(results: Results, path: str | os.PathLike[str]) -> Path | None:
    """The learners across scenarios, on the reference success rule (rliable's definitions).

    Each learner's success rate averaged over its scenarios, with a stratified-bootstrap 95 %
    interval, and the probability that a run of one learner scores above a run of another (ties
    ½), averaged over the scenarios both ran. None without learners.
    """
    import numpy as np

    from .stats import grouped_interval, probability_of_improvement

    if not results.learn or "success" not in set(results.frame["metric"]):
        return None
    groups = _success_groups(results)
    names = list(groups)
    if not names:
        return None
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 0.5 * len(names) + 2.2),
                               gridspec_kw={"width_ratios": [1, 1.2]})
    for i, c in enumerate(names):
        runs = list(groups[c].values())
        point, lo, hi = grouped_interval(runs, "mean") if any(np.ptp(x) > 0 for x in runs) \
            else (float(np.mean([x.mean() for x in runs])),) * 3
        a.errorbar([point], [i], xerr=[[point - lo], [hi - point]], fmt="o", capsize=3, color="tab:blue")
        a.text(1.02, i, f"{len(groups[c])} scenarios, n = {sum(x.size for x in groups[c].values())}", fontsize=7,
               va="center", transform=a.get_yaxis_transform())
    a.set_yticks(range(len(names)), names)
    a.set_xlim(-0.02, 1.02)
    a.invert_yaxis()
    a.set_xlabel("success rate, mean over scenarios [95 % stratified bootstrap]")
    a.grid(alpha=0.3)
    P = np.full((len(names), len(names)), np.nan)
    for i, x in enumerate(names):
        for j, y in enumerate(names):
            common = [s for s in groups[x] if s in groups[y]]
            if i != j and common:
                P[i, j] = np.mean([probability_of_improvement(groups[x][s], groups[y][s]) for s in common])
    im = b.imshow(P, vmin=0, vmax=1, cmap="RdBu")
    for i in range(len(names)):
        for j in range(len(names)):
            if np.isfinite(P[i, j]):
                b.text(j, i, f"{P[i, j]:.2f}", ha="center", va="center", fontsize=7)
    b.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=7)
    b.set_yticks(range(len(names)), names, fontsize=7)
    b.set_title("P(row's run succeeds over column's), scenarios both ran", fontsize=8)
    fig.colorbar(im, ax=b, fraction=0.046)
    return _save(fig, path, dpi=110)


def plot_comparison(results: Results, out_dir: str | os.PathLike[str],
                    metrics: tuple[str, ...] = ("total_cost", "success", "tracking_rmse")) -> list[Path]:
    """Every comparison figure into ``out_dir``: trajectories per scenario, metric boxes, compute times, learning."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for s in dict.fromkeys(results.cells["scenario"]):
        if any(k[0] == s for k in results.trajectories):
            written.append(plot_scenario_trajectories(results, s, out / trajectories_figure_name(s)))
    have = set(results.frame.loc[results.frame["value"].notna(), "metric"])
    for m in metrics:
        if m in have:
            written.append(plot_metric_boxes(results, m, out / f"box_{m}.png"))
    if results.trajectories:
        written.append(plot_compute_times(results, out / "compute_times.png"))
    for p in (plot_learning(results, out / "learning.png"),
              plot_data_efficiency(results, out / "data_efficiency.png"),
              plot_aggregate(results, out / "aggregate.png")):
        if p is not None:
            written.append(p)
    return written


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
