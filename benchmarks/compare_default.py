"""The default comparison (`controlkit compare`'s embedded config), one row per scenario and controller.

Success over the seeds, mean total cost and the median compute time per controller call, from the
same run; two worker processes (one thread each).

Usage: python benchmarks/compare_default.py [--workers 2] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from concurrent.futures import ProcessPoolExecutor

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np

from controlkit.compare import compare
from controlkit.compare.config import load_config
from controlkit.compare.protocol import held_out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    cfg = load_config()
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as ex:
        res = compare(cfg.scenarios, cfg.controllers, cfg.seeds, metrics=cfg.metrics, executor=ex, progress=True)
    wall = time.perf_counter() - t0
    w = res.wide()
    rows = []
    for (sc, ctl), g in w.groupby(["scenario", "controller"], sort=False):
        rows.append({"scenario": sc, "controller": ctl, "success": f"{int(np.nansum(g['success']))}/{len(g)}",
                     "mean_cost": float(g["total_cost"].mean()),
                     "median_ms": 1e3 * float(g["compute_median_s"].median())})
    print(f"{len(w)} cells in {wall:.0f} s")
    print("| scenario | controller | success | mean cost | median ms/call |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['controller']} | {r['success']} | {r['mean_cost']:.3g} | {r['median_ms']:.2f} |")
    if args.json:
        _result.save(args.json, rows, cells=len(w), wall_s=round(wall, 1), workers=args.workers,
                     seeds=f"{len(cfg.seeds)} report seeds ({cfg.seeds[0]}-{cfg.seeds[-1]})"
                     if held_out(cfg.seeds) else f"{len(cfg.seeds)} seeds ({cfg.seeds[0]}-{cfg.seeds[-1]})")


if __name__ == "__main__":
    main()
