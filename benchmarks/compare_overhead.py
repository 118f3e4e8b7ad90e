"""What compare() adds to a bare rollout, per cell: build, seeding, metrics, bookkeeping.

Runs the same (scenario, controller, seed) episodes twice, alternating: (a) by hand (scenario and
controller built once per cell, `rollout`, nothing else) and (b) through `compare()` serially
(which also checks every pair before it runs, builds the scenario and controller in each cell and
evaluates every metric). Prints the median seconds per cell of both and their difference.

Usage: python benchmarks/compare_overhead.py [--seeds 20] [--repeats 5] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from controlkit.compare import compare
from controlkit.compare.cells import cell_rngs
from controlkit.controllers.registry import load_controller
from controlkit.rollout import rollout
from controlkit.scenarios import build

CASES = [("mcpilco-cartpole/balance", "lqr"), ("qube/balance", "lqr"), ("ur5/tracking", "computed-torque")]


def bare(scenario: str, controller: str, seeds: list[int]) -> float:
    t0 = time.perf_counter()
    for s in seeds:
        b = build(scenario)
        ep, ctl, reset_seed = cell_rngs(scenario, controller, s)
        c = load_controller(controller).build()(b.plant, b.sim, b.task, ctl)
        rollout(b.sim, c, b.task, rng=ep, seed=reset_seed, estimator=b.estimator())
    return (time.perf_counter() - t0) / len(seeds)


def via_compare(scenario: str, controller: str, seeds: list[int]) -> float:
    t0 = time.perf_counter()
    compare([scenario], [controller], seeds, progress=False)
    return (time.perf_counter() - t0) / len(seeds)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    seeds = list(range(args.seeds))
    rows = []
    for scenario, controller in CASES:
        bare(scenario, controller, seeds[:2])  # warm-up (imports, CasADi builds)
        via_compare(scenario, controller, seeds[:2])
        a, b = [], []
        for _ in range(args.repeats):
            a.append(bare(scenario, controller, seeds))
            b.append(via_compare(scenario, controller, seeds))
        ma, mb = statistics.median(a), statistics.median(b)
        rows.append({"scenario": scenario, "controller": controller, "bare_s_per_cell": ma,
                     "compare_s_per_cell": mb, "overhead_s_per_cell": mb - ma, "ratio": mb / ma})
    print("| scenario | controller | bare rollout [ms/cell] | compare() [ms/cell] | overhead [ms/cell] | ratio |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['controller']} | {1e3 * r['bare_s_per_cell']:.1f} | "
              f"{1e3 * r['compare_s_per_cell']:.1f} | {1e3 * r['overhead_s_per_cell']:.1f} | {r['ratio']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"seeds": args.seeds, "repeats": args.repeats, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
