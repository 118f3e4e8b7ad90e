"""NMPC swing-up of the MC-PILCO cart-pole: success and seconds per step of every solver.

The problem: dt 0.05 s, horizon N = 50 (2.5 s), |u| <= 10 N, RK4 prediction model (one step per
interval), the task's saturating cost, 5 s episodes from the scenario's initial-state distribution
(measurement noise 0.01 by default; --noise-free for exact states), through controlkit.compare so
that every solver sees the same initial states and noise.

Usage: python benchmarks/mpc_cartpole.py [--seeds 20] [--horizon 50] [--noise-free] [--compile] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np

from controlkit.compare import ControllerSpec, compare
from controlkit.controllers.mpc import NMPCConfig
from controlkit.core import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--horizon", type=int, default=50)
    ap.add_argument("--noise-free", action="store_true")
    ap.add_argument("--compile", action="store_true",
                    help="also each solver on compiled NLP functions (cached; the first build compiles)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    sc = load_scenario("mcpilco-cartpole/swing-up").replace(
        name="mcpilco-cartpole/swing-up-5s", task_kwargs={"duration": 5.0},
        **({"noise_std": 0.0} if args.noise_free else {}))
    default = NMPCConfig().convexify_margin
    variants = [("gn-rti", "gn-rti", default), ("rti", "rti", default), ("rti-margin", "rti", 1e-3),
                ("sqp", "sqp", default), ("ipopt", "ipopt", default)]
    ctls = [ControllerSpec(name=f"nmpc-{v}" + ("-compiled" if c else ""), kind="nmpc",
                           settings={"solver": s, "horizon": args.horizon, "compile": c, "convexify_margin": m})
            for c in ((False, True) if args.compile else (False,)) for v, s, m in variants]
    res = compare([sc], ctls, seeds=args.seeds, metrics=["success", "time_to_success", "total_cost", "failed_steps",
                                                         "compute_median_s", "compute_p95_s"], progress=True)
    rows = []
    for c in ctls:
        steps = np.concatenate([tr.compute_s for (s, n, _), tr in res.trajectories.items() if n == c.name])
        w = res.wide()
        w = w[w["controller"] == c.name]
        margin = f" (margin {c.settings['convexify_margin']:g})" if c.settings["convexify_margin"] != default else ""
        rows.append({"solver": c.settings["solver"] + margin + (", compiled" if c.settings["compile"] else ""),
                     "success": f"{int(w['success'].sum())}/{len(w)}",
                     "median_ms": 1e3 * float(np.median(steps)), "p95_ms": 1e3 * float(np.quantile(steps, 0.95)),
                     "failed_steps": int(w["failed_steps"].sum()), "mean_cost": float(w["total_cost"].mean())})
    print(f"| solver (N = {args.horizon}) | swing-up and hold | median ms/step | p95 ms/step | failed steps "
          "| mean cost |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['success']} | {r['median_ms']:.2f} | {r['p95_ms']:.2f} | {r['failed_steps']} | "
              f"{r['mean_cost']:.2f} |")
    if args.json:
        _result.save(args.json, rows, seeds=args.seeds, horizon=args.horizon, noise_free=args.noise_free,
                     compiled=args.compile)


if __name__ == "__main__":
    main()
