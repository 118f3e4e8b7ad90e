"""GP-MPC on the MC-PILCO cart-pole swing-up: success against interaction, through compare().

Each seed: one episode (3 s) of random inputs, a GP (SE+P(2), speed integration, the cart position
left out of the inputs) fitted on it, then ``--iterations`` episodes of NMPC (IPOPT, N = 30) on the
GP's posterior mean written in CasADi, the GP refitted after each; the deployed controller's episode
is the comparison's own (the scenario's initial state and noise for that seed).

Usage: python benchmarks/gp_mpc.py [--seeds 5] [--iterations 4] [--solver ipopt] [--workers 2] [--json OUT.json]
(report seeds 100-104)
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from concurrent.futures import ProcessPoolExecutor

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np
import torch

from controlkit.compare import ControllerSpec, compare

torch.set_num_threads(1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5, help="how many seeds, from --first-seed")
    ap.add_argument("--first-seed", type=int, default=100,
                    help="100: the report seeds; 0: the tuning seeds (docs/evaluation.md)")
    ap.add_argument("--workers", type=int, default=2, help="process-pool workers, one thread each")
    ap.add_argument("--iterations", type=int, default=4)
    ap.add_argument("--horizon", type=int, default=30)
    ap.add_argument("--solver", default="ipopt", help="the NMPC solver on the GP mean (ipopt, gn-rti, ...)")
    ap.add_argument("--rti-iterations", type=int, default=None, help="gn-rti: Gauss-Newton iterations per step")
    ap.add_argument("--rti-first", type=int, default=None, help="gn-rti: iterations of each episode's first step")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    spec = ControllerSpec(name="gp-mpc", kind="gp-mpc",
                          settings={"iterations": args.iterations, "horizon": args.horizon, "gp_drop_inputs": ["p"],
                                    "nmpc": {"solver": args.solver,
                                             **({} if args.rti_iterations is None
                                                else {"rti_iterations": args.rti_iterations}),
                                             **({} if args.rti_first is None
                                                else {"rti_first_iterations": args.rti_first})}})
    with ProcessPoolExecutor(args.workers) as ex:
        seeds = list(range(args.first_seed, args.first_seed + args.seeds))
        res = compare(["mcpilco-cartpole/swing-up"], [spec], seeds=seeds,
                      metrics=["success", "total_cost", "failed_steps", "compute_median_s"], executor=ex,
                      progress=True)
    w = res.wide()
    print("| seed | rollouts (3 s each) | interaction s | learning wall s | training-episode success | "
          "deployed success | median ms/step |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for (_, _, seed), rep in sorted(res.learn.items(), key=lambda kv: kv[0][2]):
        r = w[w["seed"] == seed].iloc[0]
        tr = rep["trials"]
        row = {"seed": seed, "rollouts": len(tr), "interaction_s": rep["interaction_s"], "wall_s": rep["wall_s"],
               "episode_success": [t["success"] for t in tr[1:]], "success": float(r["success"]),
               "median_ms": 1e3 * float(r["compute_median_s"])}
        rows.append(row)
        print(f"| {seed} | {row['rollouts']} | {row['interaction_s']:.0f} | {row['wall_s']:.0f} | "
              f"{row['episode_success']} | {row['success']:.0f} | {row['median_ms']:.0f} |")
    med = np.median([r["median_ms"] for r in rows])
    print(f"deployed: {int(w['success'].sum())}/{len(w)}; median ms/step {med:.0f}")
    if args.json:
        what = "report seeds" if args.first_seed >= 100 else "tuning seeds"
        last = args.first_seed + args.seeds - 1
        _result.save(args.json, rows, seeds=f"{args.seeds} {what} ({args.first_seed}-{last})",
                     iterations=args.iterations, horizon=args.horizon, solver=args.solver, workers=args.workers,
                     **({} if args.rti_iterations is None else {"rti_iterations": args.rti_iterations}),
                     **({} if args.rti_first is None else {"rti_first": args.rti_first}))


if __name__ == "__main__":
    main()
