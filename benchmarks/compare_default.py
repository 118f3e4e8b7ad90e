"""The README's main command, `controlkit compare --out DIR` (the embedded default), timed and tabulated.

Runs the command itself (a fresh output directory each time, the default executor: a process pool
with one worker per core) ``--runs`` times and reports every wall-clock and their median; the table
(one row per scenario and controller: success over the seeds, mean total cost, median compute time
per controller call) is read from the last run's saved results. ``--baseline DIR`` (a checkout of
another commit, e.g. ``git worktree add /tmp/base HEAD~3``) runs the same command from that
checkout's code, alternating with this one, so that both walls come from the same minutes of a
shared machine.

Usage: python benchmarks/compare_default.py [--runs 3] [--baseline DIR] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np

from controlkit.compare import Results
from controlkit.compare.protocol import held_out

HERE = Path(__file__).resolve().parents[1]


def run_main_command(code: Path, out: Path) -> float:
    """Wall seconds of ``controlkit compare --out out`` with the package imported from ``code``."""
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-c", "import sys; from controlkit.cli import main; sys.exit(main())",
           "compare", "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=code, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"the main command failed in {code} (exit {done.returncode}): {done.stderr.strip()[-400:]}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--baseline", type=Path, default=None, help="a checkout of another commit, run alternately")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.runs < 1:
        raise SystemExit("--runs must be >= 1")
    sides = [("this", HERE)] + ([("baseline", args.baseline.resolve())] if args.baseline else [])
    walls: dict[str, list[float]] = {name: [] for name, _ in sides}
    tmp = Path(tempfile.mkdtemp(prefix="ck-main-"))
    try:
        for i in range(args.runs):
            for name, code in sides:
                out = tmp / f"{name}-{i}"
                walls[name].append(run_main_command(code, out))
                print(f"run {i + 1} {name}: {walls[name][-1]:.1f} s", flush=True)
                if name == "this" and i < args.runs - 1:
                    shutil.rmtree(out)
        res = Results.load(tmp / f"this-{args.runs - 1}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    w = res.wide()
    rows = []
    for (sc, ctl), g in w.groupby(["scenario", "controller"], sort=False):
        rows.append({"scenario": sc, "controller": ctl, "success": f"{int(np.nansum(g['success']))}/{len(g)}",
                     "mean_cost": float(g["total_cost"].mean()),
                     "median_ms": 1e3 * float(g["compute_median_s"].median())})
    med = {k: float(np.median(v)) for k, v in walls.items()}
    if args.json:  # first: the table printed below may go to a closed pipe
        seeds = sorted(set(w["seed"]))
        extra = {"baseline_commit": _result._commit(args.baseline), "baseline_wall_s": round(med["baseline"], 1),
                 "baseline_runs_s": [round(x, 1) for x in walls["baseline"]]} if args.baseline else {}
        _result.save(args.json, rows, cells=len(w), wall_s=round(med["this"], 1),
                     runs_s=[round(x, 1) for x in walls["this"]], workers=len(os.sched_getaffinity(0)), **extra,
                     seeds=f"{len(seeds)} report seeds ({seeds[0]}-{seeds[-1]})" if held_out(seeds)
                     else f"{len(seeds)} seeds ({seeds[0]}-{seeds[-1]})")
    print(f"{len(w)} cells; main command median {med['this']:.1f} s over {args.runs} runs "
          f"({', '.join(f'{x:.1f}' for x in walls['this'])})"
          + (f"; baseline {med['baseline']:.1f} s ({', '.join(f'{x:.1f}' for x in walls['baseline'])})"
             if args.baseline else ""))
    print("| scenario | controller | success | mean cost | median ms/call |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['controller']} | {r['success']} | {r['mean_cost']:.3g} | {r['median_ms']:.2f} |")


if __name__ == "__main__":
    main()
