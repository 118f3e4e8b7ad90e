"""Where a comparison's numbers came from: versions, commit, machine, command and time."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["machine", "provenance"]

_PACKAGES = ("controlkit", "numpy", "scipy", "casadi", "torch", "gpytorch", "mujoco", "pandas")


def machine() -> str:
    """CPU model, the cores this process may use, and the OS, e.g. ``AMD EPYC 7B13, 2 cores, Linux``."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return f"{model}, {cores} cores, {platform.system()}"


def _commit() -> str | None:
    """The git commit of the controlkit checkout this runs from (None outside a checkout or without git)."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return out + ("+changes" if dirty else "") if out else None


def provenance() -> dict[str, Any]:
    """JSON-ready facts of this run: time, command, commit, Python and package versions, machine."""
    versions = {}
    for p in _PACKAGES:
        try:
            versions[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            continue
    return {"started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv and sys.argv[0] else None,
            "commit": _commit(), "python": platform.python_version(), "versions": versions, "machine": machine()}
