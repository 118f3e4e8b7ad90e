"""Learned-model sampling MPC (the Quanser course report's experiment): returns against plant steps.

For each problem, one learning run (``--seed``): ``random_steps`` of random inputs, then
``--iterations`` MPC episodes on an NN ensemble refitted after each; every episode's return (the
scenario's reference reward summed, when it has one), total cost and success are logged against
the plant steps used. The final controller (MPC on the last model) is then evaluated on
``--eval-seeds`` fresh initial states of the scenario.

Usage: python benchmarks/learned_mpc.py [--only cartpole|qube|quanser|quanser-4s|qube-report|ball-balancer]
       [--iterations 15] [--optimizer random|cem|mppi|abc|cannon] [--model ensemble|gp] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

from controlkit.controllers.sampling.learned import LearnedMPC, LearnedMPCConfig
from controlkit.core import load_scenario
from controlkit.metrics import evaluate
from controlkit.rollout import rollout
from controlkit.scenarios import build

torch.set_num_threads(1)

# scenario, MPC horizon [steps], other LearnedMPCConfig settings
PROBLEMS = {
    "cartpole": ("mcpilco-cartpole/swing-up", 15, {}),
    "qube": ("qube/swing-up", 15, {}),
    "quanser": ("quanser-cartpole/swing-up-saturating", 25, {}),
    # the course report's Qube setting: Qube-100 at 0.01 s (its 2 sub-steps), 500-step episodes, return ≤ 5.0
    "qube-report": (load_scenario("qube/swing-up").replace(name="qube/swing-up-report", dt=0.01, substeps=2,
                                                           task_kwargs={"duration": 5.0}), 30, {}),
    # a longer episode, so the swing-up's first second weighs less in the fraction of the maximum (400 here;
    # the course report quotes its cart-pole returns as fractions of 4000)
    "quanser-4s": (load_scenario("quanser-cartpole/swing-up-saturating").replace(
        name="quanser-cartpole/swing-up-saturating-4s", task_kwargs={"duration": 4.0, "cost": "saturating"}), 25, {}),
    # the plate's servos integrate: a 1 s horizon of 10 knots (CEM; MPPI and H <= 40 leave the ball off
    # centre on the true model)
    "ball-balancer": ("ball-balancer/stabilize-50hz", 50, {"knots": 10, "optimizer": "cem"}),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=sorted(PROBLEMS), default=None)
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--random-steps", type=int, default=500)
    ap.add_argument("--budget", type=int, default=300)
    ap.add_argument("--optimizer", default=None, help="the sampling optimiser (default: the problem's; mppi)")
    ap.add_argument("--model", choices=["ensemble", "gp"], default="ensemble")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-seeds", type=int, default=10)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = {}
    for key, (name, horizon, extra) in PROBLEMS.items():
        if args.only and key != args.only:
            continue
        b = build(name)
        name = b.scenario.name
        extra = dict(extra, **({"optimizer": args.optimizer} if args.optimizer else {}))
        cfg = LearnedMPCConfig(iterations=args.iterations, random_steps=args.random_steps, budget=args.budget,
                               horizon=horizon, model=args.model, **extra)
        t0 = time.perf_counter()
        ctl, rep = LearnedMPC(cfg).fit(b.sim, b.task, seed=args.seed, progress=True)
        wall = time.perf_counter() - t0
        max_ret = float(b.task.n_steps * b.task.reward.numpy(b.task.target, np.zeros(b.sim.nu))) \
            if b.task.reward is not None and b.task.target is not None else None
        print(f"\n{name}: learning {wall:.0f} s, {rep.plant_steps} plant steps "
              f"({rep.interaction_s:.1f} s of interaction)")
        print("| iteration | plant steps | return | total cost | success |")
        print("|---|---|---|---|---|")
        for r in rep.trials[1:]:
            ret = "–" if r["return"] is None else f"{r['return']:.3f}"
            print(f"| {r['iteration']} | {r['plant_steps']} | {ret} | {r['total_cost']:.2f} | {r['success']:.0f} |")
        evals = []
        for s in range(args.eval_seeds):
            tr = rollout(b.sim, ctl, b.task, rng=np.random.default_rng(1000 + s), seed=s, estimator=b.estimator())
            evals.append(evaluate(tr, b.task, ["success", "total_cost"]
                                  + (["task_reward"] if b.task.reward is not None else [])))
        succ = sum(e["success"] for e in evals)
        ret = [e.get("task_reward", np.nan) for e in evals]
        print(f"final controller on {args.eval_seeds} new initial states: success {succ:.0f}/{args.eval_seeds}, "
              f"return {np.mean(ret):.3f}" + (f" of at most {max_ret:.3f}" if max_ret else ""))
        first = next((r["plant_steps"] for r in rep.trials[1:] if r["success"] == 1.0), None)
        out[name] = {"optimizer": cfg.optimizer, "model": cfg.model, "plant_steps": rep.plant_steps,
                     "learning_s": wall, "first_success_steps": first,
                     "log": rep.trials, "eval_success": succ, "eval_return_mean": float(np.mean(ret)),
                     "max_return": max_ret}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
