"""A benchmark's result file: its rows plus the command, date, machine and commit that produced them.

`benchmarks/tables.py` builds BENCHMARKS.md's tables from these files, so a figure and the command
that reproduces it cannot drift apart.
"""

from __future__ import annotations

import datetime
import json
import os
import subprocess
import sys
from pathlib import Path

from controlkit.compare.provenance import machine  # the comparison records its machine the same way

RESULTS = Path(__file__).resolve().parent / "results"


def _commit(where: str | os.PathLike | None = None) -> str:
    """The short commit of the checkout at ``where`` (default: this one)."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=where or Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def save(path: str | os.PathLike, rows: list[dict], **settings) -> None:
    """Write ``rows`` with the reproducing command (this process's argv), date, machine and commit."""
    argv = [Path(sys.argv[0]).as_posix()] + sys.argv[1:]
    if "benchmarks/" not in argv[0]:
        argv[0] = "benchmarks/" + Path(argv[0]).name
    out = {"command": "python " + " ".join(argv), "date": datetime.date.today().isoformat(), "machine": machine(),
           "commit": _commit(), "settings": settings, "rows": rows}
    Path(path).write_text(json.dumps(out, indent=1) + "\n")
