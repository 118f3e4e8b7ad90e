"""Figures of the learners: learning curves, success against interaction, the aggregate over scenarios."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .figure_style import color_map, pyplot, save

if TYPE_CHECKING:
    from .results import Results

__all__ = ["cost_scale", "normalized_cost_scores", "plot_aggregate", "plot_data_efficiency", "plot_learning",
           "plot_score_efficiency"]


def plot_learning(results: Results, path: str | os.PathLike[str]) -> Path | None:
    """Learners against the interaction time used so far (None without learners).

    Each trial's (or episode's) success and, where the learner logs it, its return.
    """
    if not results.learn:
        return None
    plt = pyplot()
    colors = color_map(list(dict.fromkeys(results.cells["controller"])))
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
    return save(fig, path)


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


def _panels(n: int, height: float) -> tuple[Any, Any, Any]:
    """A grid of ``n`` panels sharing y, at most three a row, the unused ones hidden: (fig, axes, flat)."""
    ncol = min(3, n)
    nrow = -(-n // ncol)
    fig, axes = pyplot().subplots(nrow, ncol, figsize=(5.0 * ncol, height * nrow), squeeze=False, sharey=True)
    flat = axes.ravel()
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, axes, flat[:n]


def _mean_point(ax: Any, x: Any, at: float, color: str, label: str, floor: float = -float("inf")) -> None:
    """The mean of ``x`` at interaction ``at`` with its 95 % bootstrap interval (values below ``floor`` at it)."""
    import numpy as np

    from .stats import interval

    m = float(np.mean(x))
    lo, hi = interval(x, "mean") if x.size > 1 and np.ptp(x) > 0 else (m, m)
    lo, m, hi = (max(v, floor) for v in (lo, m, hi))
    ax.errorbar([at], [m], yerr=[[m - lo], [hi - m]], fmt="o", ms=5, capsize=3, color=color, label=label)


def _finish(ax: Any, title: str, ylim: tuple[float, float]) -> None:
    ax.set_xscale("log")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("interaction [s] (log)")
    ax.set_ylim(*ylim)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="lower right")


def plot_data_efficiency(results: Results, path: str | os.PathLike[str]) -> Path | None:
    """Success against interaction seconds (log axis), one panel per scenario, every learner on one axis.

    A learner's deployed success (its final controller on the comparison's own episode) is a point at
    its median interaction, with the 95 % bootstrap interval of the mean over seeds; the success of
    its learning episodes per trial is a thin line; the controllers that learn nothing (true-model
    references) are dashed levels. None without learners.
    """
    import numpy as np


    if not results.learn:
        return None
    w = results.wide()
    if "success" not in w:
        return None
    scns = list(dict.fromkeys(results.cells["scenario"]))
    learners = {k[1] for k in results.learn}
    ctls = list(dict.fromkeys(results.cells["controller"]))
    colors = color_map([c for c in ctls if c in learners])
    dashes = ["--", ":", "-.", (0, (5, 1, 1, 1)), (0, (1, 3))]
    fig, axes, flat = _panels(len(scns), 3.8)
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
            _mean_point(ax, succ, float(np.median(g["interaction_s"])), colors[c], f"{c} (n={succ.size})")
            curve = _learning_curve([rep for k, rep in results.learn.items() if k[0] == s and k[1] == c])
            if curve is not None:
                ax.plot(*curve, lw=0.8, alpha=0.6, color=colors[c])
        _finish(ax, s, (-0.05, 1.05))
    for row in axes:
        row[0].set_ylabel("success rate")
    fig.suptitle("deployed success (points, 95 % bootstrap interval over seeds), learning-episode success (lines) "
                 "and controllers that learn nothing (dashed) against interaction", fontsize=9)
    return save(fig, path, dpi=110)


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


def cost_scale(results: Results, *, baseline: str = "zero",
               metric: str = "total_cost") -> dict[str, tuple[float, float, str]]:
    """{scenario: (C₀, C_ref, reference)}: the scale of `normalized_cost_scores` per scenario.

    C₀ is ``baseline``'s mean cost, C_ref the best mean cost of the controllers that learn nothing
    (other than ``baseline``), ``reference`` that controller's name. Scenarios without ``baseline``,
    without a reference or where the two tie are left out.
    """
    import numpy as np

    w = results.wide()
    if metric not in w:
        return {}
    learners = {k[1] for k in results.learn}
    out = {}
    for s, g in w.groupby("scenario", sort=False):
        means = g.groupby("controller")[metric].mean().dropna()
        refs = means[[c for c in means.index if c not in learners and c != baseline]]
        if baseline not in means or refs.empty or np.isclose(means[baseline], refs.min()):
            continue
        out[s] = (float(means[baseline]), float(refs.min()), str(refs.idxmin()))
    return out


def normalized_cost_scores(results: Results, *, baseline: str = "zero",
                           metric: str = "total_cost") -> dict[str, dict[str, Any]]:
    """{learner: {scenario: score per seed}}: each run's cost on a scale set by the scenario's entrants.

    Score 0 is the mean cost of ``baseline`` (zero input, say), 1 the best mean cost of the
    controllers that learn nothing (the true-model references): s = (C₀ - C) / (C₀ - C_ref), the
    normalisation of Atari's human-normalised score (`cost_scale`). Scenarios without ``baseline``,
    without a reference or where the two tie are left out.
    """
    w = results.wide()
    learners = {k[1] for k in results.learn}
    out: dict[str, dict[str, Any]] = {}
    for s, (c0, c1, _) in cost_scale(results, baseline=baseline, metric=metric).items():
        g = w[w["scenario"] == s]
        for c in learners:
            x = g.loc[g["controller"] == c, metric].dropna().to_numpy(dtype=float)
            if x.size:
                out.setdefault(c, {})[s] = (c0 - x) / (c0 - c1)
    return out


def plot_score_efficiency(results: Results, path: str | os.PathLike[str]) -> Path | None:
    """The normalised cost score against interaction seconds (log axis), one panel per scenario.

    Each learner's deployed score (`normalized_cost_scores`: 0 zero input, 1 the best true-model
    reference) is a point at its median interaction with the 95 % bootstrap interval of the mean
    over seeds; scores below -1 are drawn at -1 (a learner far worse than doing nothing). None
    without scores.
    """
    import numpy as np


    scores, scale = normalized_cost_scores(results), cost_scale(results)
    if not scores:
        return None
    w = results.wide()
    scns = [s for s in dict.fromkeys(results.cells["scenario"]) if s in scale]
    names = [c for c in dict.fromkeys(results.cells["controller"]) if c in scores]
    colors = color_map(names)
    fig, axes, flat = _panels(len(scns), 3.6)
    for ax, s in zip(flat, scns):
        ax.axhline(1.0, ls="--", lw=0.9, color="0.45", label=f"1: {scale[s][2]}")
        ax.axhline(0.0, ls=":", lw=0.9, color="0.45", label="0: zero input")
        for c in names:
            x = scores[c].get(s)
            if x is None:
                continue
            at = float(np.median(w.loc[(w["scenario"] == s) & (w["controller"] == c), "interaction_s"]))
            _mean_point(ax, x, at, colors[c], f"{c} (n={x.size})", floor=-1.0)
        _finish(ax, s, (-1.05, 1.25))
    for row in axes:
        row[0].set_ylabel("normalised cost score")
    fig.suptitle("deployed normalised cost score (mean over seeds, 95 % bootstrap interval; 0 zero input, 1 the "
                 "best true-model reference) against interaction", fontsize=9)
    return save(fig, path, dpi=110)


def _success_panel(ax: Any, groups: dict[str, dict[str, Any]], names: list[str]) -> None:
    import numpy as np

    from .stats import grouped_interval

    for i, c in enumerate(names):
        runs = list(groups[c].values())
        point, lo, hi = grouped_interval(runs, "mean") if any(np.ptp(x) > 0 for x in runs) \
            else (float(np.mean([x.mean() for x in runs])),) * 3
        ax.errorbar([point], [i], xerr=[[point - lo], [hi - point]], fmt="o", capsize=3, color="tab:blue")
        ax.text(1.02, i, f"{len(groups[c])} scenarios, n = {sum(x.size for x in groups[c].values())}", fontsize=7,
                va="center", transform=ax.get_yaxis_transform())
    ax.set_yticks(range(len(names)), names)
    ax.set_xlim(-0.02, 1.02)
    ax.invert_yaxis()
    ax.set_xlabel("success rate, mean over scenarios [95 % stratified bootstrap]")
    ax.grid(alpha=0.3)


def _improvement_panel(fig: Any, ax: Any, groups: dict[str, dict[str, Any]], names: list[str]) -> None:
    import numpy as np

    from .stats import probability_of_improvement

    P = np.full((len(names), len(names)), np.nan)
    for i, x in enumerate(names):
        for j, y in enumerate(names):
            common = [s for s in groups[x] if s in groups[y]]
            if i != j and common:
                P[i, j] = np.mean([probability_of_improvement(groups[x][s], groups[y][s]) for s in common])
    im = ax.imshow(P, vmin=0, vmax=1, cmap="RdBu")
    for i in range(len(names)):
        for j in range(len(names)):
            if np.isfinite(P[i, j]):
                ax.text(j, i, f"{P[i, j]:.2f}", ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(names)), names, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    ax.set_title("P(row's run succeeds over column's), scenarios both ran", fontsize=8)
    fig.colorbar(im, ax=ax, fraction=0.046)


def _profile_panel(ax: Any, scores: dict[str, dict[str, Any]], names: list[str]) -> None:
    import numpy as np

    from .stats import grouped_profile

    taus = np.linspace(-0.5, 1.25, 71)
    colors = color_map(names)
    for c in names:
        if c not in scores:
            continue
        prof, lo, hi = grouped_profile(list(scores[c].values()), taus)
        ax.plot(taus, prof, color=colors[c], lw=1.2,
                label=f"{c} ({len(scores[c])} sc., n={sum(x.size for x in scores[c].values())})")
        ax.fill_between(taus, lo, hi, color=colors[c], alpha=0.15, lw=0)
    ax.axvline(0.0, color="0.5", lw=0.8, ls=":")
    ax.axvline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_xlabel("normalised cost score τ (0: zero input, 1: best true-model reference)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc="lower left")
    ax.set_title("performance profiles [95 % stratified bootstrap bands]", fontsize=8)


def plot_aggregate(results: Results, path: str | os.PathLike[str]) -> Path | None:
    """The learners across scenarios (rliable's definitions); None without learners.

    Each learner's success rate (the reference success rule) averaged over its scenarios, with a
    stratified-bootstrap 95 % interval; the probability that a run of one learner succeeds over a
    run of another (ties ½), averaged over the scenarios both ran; and, where the comparison holds
    zero input and true-model references, each learner's performance profile on the normalised cost
    (`normalized_cost_scores`) with its bootstrap band.
    """
    if not results.learn or "success" not in set(results.frame["metric"]):
        return None
    groups = _success_groups(results)
    names = list(groups)
    if not names:
        return None
    scores = normalized_cost_scores(results)
    plt = pyplot()
    panels = 3 if scores else 2
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels, 0.5 * len(names) + 2.6),
                             gridspec_kw={"width_ratios": [1, 1.2, 1.2][:panels]})
    _success_panel(axes[0], groups, names)
    _improvement_panel(fig, axes[1], groups, names)
    if scores:
        _profile_panel(axes[2], scores, names)
    return save(fig, path, dpi=110)
