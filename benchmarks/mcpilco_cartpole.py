"""MC-PILCO Scenario 1 (cart-pole swing-up, SE+P(2)) over several seeds.

Usage: python benchmarks/mcpilco_cartpole.py [--seeds 0 1 2] [--fast] [--prior] [--trials 5]
                                             [--out DIR] [--jobs 2]

Records per trial the success rate (rule in controlkit.controllers.mcpilco.scenarios), the
interaction time to first success and the wall-clock per trial; each seed's run directory stays
under DIR for inspection (plots in DIR/seed_N/plots).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_seed(args: tuple[int, str, bool, bool, int, str]) -> dict:
    seed, scenario, fast, prior, trials, out = args
    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco.scenarios import build

    sim, task, trainer = build(scenario, fast_run=fast, prior=prior, n_trials=trials)
    t0 = time.perf_counter()
    res = trainer.fit(sim, task, seed=seed, run_dir=Path(out) / f"seed_{seed}", resume=True, progress=False)
    return {"seed": seed, "trials": res.trials, "wall_s": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--scenario", default="cartpole-se-p2")
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--prior", action="store_true")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", default="mcpilco_bench")
    args = ap.parse_args()
    jobs = [(s, args.scenario, args.fast, args.prior, args.trials, args.out) for s in args.seeds]
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as ex:
            runs = list(ex.map(run_seed, jobs))
    else:
        runs = [run_seed(j) for j in jobs]
    n = args.trials
    print(f"\n{args.scenario} ({'fast' if args.fast else 'paper'} schedule{', physics prior' if args.prior else ''}), "
          f"seeds {args.seeds}")
    print("| trial | success rate | median policy s | median steps | median fit s |\n|---|---|---|---|---|")
    import numpy as np

    for k in range(n):
        rows = [r["trials"][k] for r in runs if len(r["trials"]) > k]
        rate = np.mean([bool(t["success"]) for t in rows])
        print(f"| {k} | {rate:.2f} ({sum(bool(t['success']) for t in rows)}/{len(rows)}) | "
              f"{np.median([t['policy_s'] for t in rows]):.1f} | {np.median([t['policy_steps'] for t in rows]):.0f} | "
              f"{np.median([t['fit_s'] for t in rows]):.2f} |")
    first = []
    for r in runs:
        hits = [t["interaction_s"] for t in r["trials"] if t["success"]]
        first.append(hits[0] if hits else None)
    print("interaction time to first success [s]:", first)
    print("wall-clock per seed [s]:", [round(r["wall_s"], 1) for r in runs])
    Path(args.out).mkdir(exist_ok=True)
    (Path(args.out) / "results.json").write_text(json.dumps(runs, indent=2))
    from controlkit.compare.plots import plot_success_over_trials

    plot_success_over_trials([{"trials": r["trials"]} for r in runs], Path(args.out) / "success_over_trials.png")


if __name__ == "__main__":
    main()
