"""NMPC on the Qube and Quanser cart-pole swing-ups and the Ball Balancer: RTI (two margins) and IPOPT.

Through `compare()` (every solver sees the same initial states and noise), N = 50, RK4 prediction
(one step per interval), the scenarios' own costs and success rules:

* the Qube swing-up (0.02 s, 3 s, the Qube-100 reward as cost, noise 1e-3);
* the Quanser cart-pole swing-up with the saturating cost (0.02 s, 3 s);
* the Ball Balancer at 50 Hz (the ball to the centre in 4 s).

Usage: python benchmarks/nmpc_pendulums.py [--seeds 10] [--workers 2] [--json OUT.json]   (report seeds 100-109)
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from concurrent.futures import ProcessPoolExecutor

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np

from controlkit.compare import ControllerSpec, compare
from controlkit.controllers.mpc import NMPCConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10, help="how many report seeds, from 100 (docs/evaluation.md)")
    ap.add_argument("--workers", type=int, default=2, help="process-pool workers, one thread each")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    scenarios = ["qube/swing-up", "quanser-cartpole/swing-up-saturating", "ball-balancer/stabilize-50hz"]
    # the full SQP is left out: 160-420 ms per step on the Quanser cart-pole and the Ball Balancer, at
    # its iteration cap on every step there, in a first run
    margin, floor = NMPCConfig().convexify_margin, NMPCConfig().hessian_floor
    ctls = [ControllerSpec(name=n, kind="nmpc",
                           settings={"solver": s, "horizon": 50, "convexify_margin": m, "hessian_floor": f})
            for n, s, m, f in (("rti", "rti", margin, floor), ("rti (margin 1e-3)", "rti", 1e-3, floor),
                               ("gn-rti", "gn-rti", margin, floor), ("gn-rti (floor 1e-5)", "gn-rti", margin, 1e-5),
                               ("ipopt", "ipopt", margin, floor))]
    with ProcessPoolExecutor(args.workers) as ex:
        res = compare(scenarios, ctls, seeds=list(range(100, 100 + args.seeds)),
                      metrics=["success", "total_cost", "failed_steps"], executor=ex, progress=True)
    w = res.wide()
    rows = []
    for (sc, ctl), g in w.groupby(["scenario", "controller"], sort=False):
        steps = np.concatenate([tr.compute_s for (s, n, _), tr in res.trajectories.items() if s == sc and n == ctl])
        rows.append({"scenario": sc, "solver": ctl, "success": f"{int(np.nansum(g['success']))}/{len(g)}",
                     "median_ms": 1e3 * float(np.median(steps)), "p95_ms": 1e3 * float(np.quantile(steps, 0.95)),
                     "failed_steps": int(g["failed_steps"].sum()), "mean_cost": float(g["total_cost"].mean())})
    for r in rows:
        print(r)
    if args.json:
        _result.save(args.json, rows, seeds=f"{args.seeds} report seeds (100-{99 + args.seeds})", horizon=50,
                     workers=args.workers)


if __name__ == "__main__":
    main()
