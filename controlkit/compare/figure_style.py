"""What every figure of a comparison shares: matplotlib loaded lazily (Agg), saving, colours, file names."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["color_map", "pyplot", "save", "slug"]


def pyplot():
    """matplotlib.pyplot on the Agg backend (imported on first use)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: str | os.PathLike[str], dpi: int = 90) -> Path:
    """Lay out, write and close a figure."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def color_map(names: list[str]) -> dict[str, str]:
    """One colour per name, in order (tab10, repeating)."""
    cyc = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray",
           "tab:olive", "tab:cyan"]
    return {n: cyc[i % len(cyc)] for i, n in enumerate(names)}


def slug(name: str) -> str:
    """``name`` as a file-name part (other characters become ``+``)."""
    return "".join(c if c.isalnum() or c in "-_." else "+" for c in name)
