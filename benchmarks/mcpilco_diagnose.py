"""Why MC-PILCO trials failed: saturation, model error where the plant went, particle fit, per trial.

Takes MC-PILCO run directories (``controlkit mcpilco ... --out DIR``) or comparison stores whose
learners' run directories hold MC-PILCO runs (``benchmarks/results/learners``: each cell's run
under ``learners/``), and prints `controlkit.controllers.mcpilco.diagnose.diagnose_run`'s table
for each, with the run's scenario and seed.

Usage: python benchmarks/mcpilco_diagnose.py DIR [DIR ...] [--failed] [--csv FILE]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import pandas as pd  # noqa: E402

from controlkit.controllers.mcpilco.diagnose import diagnose_run  # noqa: E402
from controlkit.controllers.mcpilco.rundir import check_new_run_dir, read_summary  # noqa: E402
from controlkit.core.rundir import RunDirError  # noqa: E402


def _runs(path: Path) -> list[Path]:
    """The MC-PILCO run directories at or below ``path`` (a run, or a store's learners' folder)."""
    try:
        if check_new_run_dir(path):
            return [path]
    except RunDirError:
        pass
    found = []
    for d in sorted((path / "learners").glob("*")) if (path / "learners").is_dir() else []:
        try:
            if d.is_dir() and check_new_run_dir(d):
                found.append(d)
        except RunDirError:
            continue
    return found


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", type=Path)
    ap.add_argument("--failed", action="store_true", help="only runs whose last trial failed")
    ap.add_argument("--csv", type=Path, default=None, help="also write every row to this CSV")
    args = ap.parse_args()
    runs = [r for p in args.dirs for r in _runs(p)]
    if not runs:
        print(f"mcpilco_diagnose.py: no MC-PILCO run in {[str(p) for p in args.dirs]}", file=sys.stderr)
        return 2
    frames = []
    for r in runs:
        s = read_summary(r)
        t = diagnose_run(r)
        if t.empty or (args.failed and bool(t["success"].iloc[-1])):
            continue
        t.insert(0, "seed", s.get("seed"))
        t.insert(0, "scenario", s.get("scenario"))
        frames.append(t)
        print(f"\n{r}\n{t.drop(columns=['scenario']).to_string(index=False, float_format=lambda v: f'{v:.3g}')}")
    if args.csv is not None and frames:
        pd.concat(frames).to_csv(args.csv, index=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
