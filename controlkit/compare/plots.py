"""Plots (the only module that imports matplotlib, lazily)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from ..core.trajectory import Trajectory

__all__ = ["plot_mcpilco_run", "plot_success_over_trials", "plot_trajectories"]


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
        with np.load(run / f"trial_{k:02d}" / "optimization.npz") as d:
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
        with np.load(run / f"trial_{k:02d}" / "particles.npz") as d:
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
