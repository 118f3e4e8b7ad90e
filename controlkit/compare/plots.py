"""Plots (the only module that imports matplotlib, lazily)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from ..core.trajectory import Trajectory

__all__ = ["plot_trajectories"]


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
