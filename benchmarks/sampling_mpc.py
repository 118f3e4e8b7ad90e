"""Sampling MPC on the true model: every optimiser at the same budget, swing-ups on three pendulums, the Ball Balancer.

Problems (initial states and noise from the scenarios, through controlkit.compare so every
optimiser sees the same ones):

* the MC-PILCO cart-pole swing-up, dt 0.05 s, 5 s episodes (success over the last second),
  horizon 15 steps (0.75 s);
* the Qube swing-up (dt 0.02 s, 3 s, the Qube-100 reward as cost), horizon 15;
* the Quanser cart-pole swing-up with the saturating cost (dt 0.02 s), horizon 25;
* the Ball Balancer at 50 Hz (4 s from the reference's ring of start positions, its reward as
  cost), horizon 50 in 10 knots (``--only ball-balancer``).

Each optimiser evaluates ``--budget`` sequences per control step on the nominal plant's RK4 map
(one compiled horizon-cost call per batch), one thread.

Usage: python benchmarks/sampling_mpc.py [--seeds 20] [--budget 1000] [--only cartpole] [--optimizers cem,mppi]
                                        [--horizon H] [--knots K] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np
import torch

from controlkit.compare import ControllerSpec, compare
from controlkit.core import load_scenario

torch.set_num_threads(1)

PROBLEMS = {
    "cartpole": (load_scenario("mcpilco-cartpole/swing-up").replace(name="mcpilco-cartpole/swing-up-5s",
                                                                    task_kwargs={"duration": 5.0}), 15),
    "qube": (load_scenario("qube/swing-up"), 15),
    "quanser": (load_scenario("quanser-cartpole/swing-up-saturating"), 25),
    # 50 Hz: the plate's servos integrate, so the horizon is 1 s, in 10 linearly interpolated knots
    "ball-balancer": (load_scenario("ball-balancer/stabilize-50hz"), 50, 10),
}
OPTIMIZERS = ("random", "cem", "mppi", "abc", "cannon")
#: Run without --only; the Ball Balancer's long horizon is slow, so it runs alone (--only ball-balancer, 5 seeds).
DEFAULT_PROBLEMS = ("cartpole", "qube", "quanser")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20, help="how many report seeds, from 100 (docs/evaluation.md)")
    ap.add_argument("--budget", type=int, default=1000)
    ap.add_argument("--only", choices=sorted(PROBLEMS), default=None)
    ap.add_argument("--optimizers", default=",".join(OPTIMIZERS))
    ap.add_argument("--horizon", type=int, default=None, help="replaces the problems' horizons")
    ap.add_argument("--knots", type=int, default=None, help="replaces the problems' knots (0: one per step)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rows = []
    for key, (sc, horizon, *knots) in PROBLEMS.items():
        if (args.only and key != args.only) or (not args.only and key not in DEFAULT_PROBLEMS):
            continue
        horizon = args.horizon or horizon
        if args.knots is not None:
            knots = [args.knots] if args.knots else []
        ctls = [ControllerSpec(name=o, kind="sampling-mpc",
                               settings={"optimizer": o, "horizon": horizon, "budget": args.budget,
                                         "knots": knots[0] if knots else None})
                for o in args.optimizers.split(",")]
        res = compare([sc], ctls, seeds=list(range(100, 100 + args.seeds)),
                      metrics=["success", "total_cost", "compute_median_s"],
                      progress=True)
        w = res.wide()
        for c in ctls:
            steps = np.concatenate([tr.compute_s for (s, n, _), tr in res.trajectories.items() if n == c.name])
            wc = w[w["controller"] == c.name]
            rows.append({"problem": sc.name, "optimizer": c.name,
                         "horizon": f"{horizon}, {knots[0]} knots" if knots else horizon,
                         "success": f"{int(wc['success'].sum())}/{len(wc)}",
                         "median_ms": 1e3 * float(np.median(steps)), "p95_ms": 1e3 * float(np.quantile(steps, 0.95)),
                         "mean_cost": float(wc["total_cost"].mean())})
    print(f"| problem | optimiser ({args.budget} sequences/step) | success | median ms/step | p95 ms/step "
          "| mean cost |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['problem']} (H = {r['horizon']}) | {r['optimizer']} | {r['success']} | {r['median_ms']:.2f} | "
              f"{r['p95_ms']:.2f} | {r['mean_cost']:.2f} |")
    if args.json:
        _result.save(args.json, rows, seeds=f"{args.seeds} report seeds (100-{99 + args.seeds})",
                     budget=args.budget, threads=torch.get_num_threads())


if __name__ == "__main__":
    main()
