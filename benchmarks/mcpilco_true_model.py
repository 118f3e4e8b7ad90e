"""MC-PILCO's policy optimisation on the plant's own dynamics (no GP): is a failure the model's or the optimiser's?

Usage: python benchmarks/mcpilco_true_model.py SCENARIO [--steps 300] [--duration S] [--upright]
           [--stages 1,1.5 | --stages none] [--scales theta_dot=3,alpha_dot=3 | --scales none] [--policy rbf|linear]
           [--lr X] [--seed 0]

The particles step through the scenario simulator's discrete map (compiled CasADi, its gradient by
CasADi's reverse mode; an RK4 map of 4 sub-steps where the simulator integrates with CVODES) plus
1e-3 white noise, with the scenario's `fast` first-trial settings but no early stop and ``--steps``
steps (each horizon stage gets as many). The policy is then run on the simulator from 5 initial
states; the script prints the optimised particle cost, the plant costs and the success rule's verdicts.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--duration", type=float, default=None, help="task horizon [s] (default: the scenario's)")
    ap.add_argument("--upright", action="store_true", help="start at the upright (std 0.05) instead of hanging")
    ap.add_argument("--stages", default=None,
                    help="horizon curriculum, e.g. 1,1.5,2, or 'none' (default: the scenario's, shorter than the task)")
    ap.add_argument("--scales", default=None, help="policy state scales name=s,... or 'none' (default: the scenario's)")
    ap.add_argument("--policy", choices=("rbf", "linear"), default="rbf")
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco.experiments import PRESETS, build
    from controlkit.core import GaussianState
    from controlkit.core.plant import DiscretizationSpec
    from controlkit.models.casadi_torch import CasadiTorch
    from controlkit.policies import LinearPolicy, RBFPolicy

    if args.scenario not in PRESETS:
        raise SystemExit(f"unknown scenario {args.scenario!r}; expected one of {list(PRESETS)}")
    sim, task, trainer = build(args.scenario, fast_run=True, duration=args.duration)
    names = tuple(sim.plant.states.names)
    if args.upright:
        up = np.array(task.target, dtype=np.float64)
        task = dataclasses.replace(task, initial_state=GaussianState(up, std=0.05))
    spec = sim.spec if sim.spec.scheme != "cvodes" else DiscretizationSpec(dt=sim.spec.dt, scheme="rk4", substeps=4)
    step = CasadiTorch(sim.plant.discretize(spec), compile=True)

    class PlantDynamics:
        """The simulator's map in place of the GP (what `optimize_policy` calls)."""

        n_outputs = len(names)
        states = sim.plant.states

        def sample(self, x, u, eps):
            return step(x, u) + 1e-3 * eps

    pcfg = trainer.config.policy
    if args.scales is not None:
        pairs = () if args.scales == "none" else tuple((kv.split("=")[0], float(kv.split("=")[1]))
                                                      for kv in args.scales.split(","))
        pcfg = dataclasses.replace(pcfg, state_scales=pairs)
    u_max = float(task.constraints.u_high[0])
    gen = torch.Generator().manual_seed(args.seed)
    policy = (RBFPolicy(sim.plant.states, u_max, pcfg, generator=gen) if args.policy == "rbf"
              else LinearPolicy(sim.plant.states, u_max, generator=gen))
    base = trainer.config.first_policy_opt
    if args.stages is None:
        stages = tuple(h for h in base.horizon_stages if h < task.duration)
    else:
        stages = () if args.stages == "none" else tuple(float(v) for v in args.stages.split(","))
    ocfg = dataclasses.replace(base, max_steps=args.steps, stall=None,
                               horizon_stages=stages, horizon_stage_steps=args.steps,
                               **({"lr": args.lr} if args.lr is not None else {}),
                               **({"p_dropout": 0.0} if args.policy == "linear" else {}))
    t0 = time.perf_counter()
    log = trainer.optimize_policy(PlantDynamics(), policy, task, ocfg, np.random.default_rng(args.seed),
                                  torch.Generator().manual_seed(args.seed + 1))
    wall = time.perf_counter() - t0
    policy.eval()
    rng = np.random.default_rng(1000 + args.seed)
    plant_costs, oks = [], []
    for _ in range(5):
        x = task.initial_state.sample(rng, 1)[0]
        X, total = [x], 0.0
        with torch.no_grad():
            for k in range(task.n_steps):
                u = policy(torch.as_tensor(x[None]), k).numpy()[0]
                total += float(task.cost.at(k)(x, u))
                x = sim.step(x, u)
                X.append(x)
        X = np.array(X)
        plant_costs.append(total)
        oks.append(bool(trainer.success(_traj(X, task, names))))
    hs = log.get("horizon_steps", np.full(log["steps"], task.n_steps))
    full = log["cost"][hs == task.n_steps]
    out = {"scenario": args.scenario, "duration": task.duration, "upright": args.upright, "stages": list(stages),
           "scales": [list(p) for p in pcfg.state_scales], "policy": args.policy, "lr": ocfg.lr,
           "steps": int(log["steps"]), "first_full_cost": float(full[0]), "best_full_cost": float(full.min()),
           "plant_costs": [round(c, 3) for c in plant_costs], "successes": int(sum(oks)), "wall_s": round(wall, 1)}
    print(out)
    return out


def _traj(X, task, names):
    import numpy as np

    from controlkit.core import Trajectory

    n = X.shape[0]
    return Trajectory(t=np.arange(n) * task.dt, x=X, u=np.zeros((n - 1, 1)), state_names=names, input_names=("u",))


if __name__ == "__main__":
    main()
