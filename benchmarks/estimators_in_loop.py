"""LQR balance from position measurements only, with each estimator, against full-state feedback.

Usage: python benchmarks/estimators_in_loop.py [--seeds N] [--out FILE.json]

Cart-pole (MC-PILCO, dt 0.02 s) and Qube (dt 0.01 s), LQR designed on the RK4 discretisation at
the upright equilibrium, 3 s from a 0.1 rad offset (plus x0 noise), position noise std 2e-3.
Closed-loop cost: sum over the episode of the LQR's own quadratic cost (angles wrapped).
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

import plants
from controlkit.controllers import LQR
from controlkit.core import DiscretizationSpec, GaussianState, MeasurementModel, QuadraticCost, Task
from controlkit.estimators import DifferentiatingFilter, ExtendedKalmanFilter, LinearKalmanFilter, UnscentedKalmanFilter
from controlkit.rollout import rollout
from controlkit.sim import Simulator

CASES = {
    "mcpilco-cartpole": (plants.MCPilcoCartPole(), 0.02, ("p", "theta"), "theta"),
    "qube": (plants.Qube(), 0.01, ("theta", "alpha"), "alpha"),
}


def estimators(plant, spec, m, x_eq):
    Q = np.diag([1e-8, 1e-5, 1e-8, 1e-5])
    P0 = np.diag([1e-4, 1e-3, 1e-4, 1e-3])
    dt = spec.dt
    return {
        "full state (no noise)": None,
        "fd + butter1 (fs/4)": DifferentiatingFilter.finite_difference_lowpass(m, dt, 0.25 / dt, 1),
        "fd + butter2 (10 Hz)": DifferentiatingFilter.finite_difference_lowpass(m, dt, 10.0, 2),
        "first-order 50 rad/s": DifferentiatingFilter.first_order(m, dt),
        "second-order 62.8 rad/s": DifferentiatingFilter.second_order(m, dt),
        "KF (linearised at upright)": LinearKalmanFilter(plant, spec, m, Q, x_op=x_eq, P0=P0),
        "EKF": ExtendedKalmanFilter(plant, spec, m, Q, P0=P0),
        "UKF": UnscentedKalmanFilter(plant, spec, m, Q, P0=P0),
    }


def run(n_seeds: int) -> dict:
    results = {}
    for name, (plant, dt, measured, angle) in CASES.items():
        spec = DiscretizationSpec(dt=dt, scheme="rk4", substeps=4)
        x_eq, u_eq = plant.equilibria()["up"]
        Qc, Rc = np.diag([10.0, 10.0, 0.1, 0.1]), 0.1 * np.eye(1)
        lqr = LQR.from_plant(plant, x_eq, u_eq, Qc, Rc, spec)
        cost = QuadraticCost(Qc, Rc, x_ref=x_eq, angle_indices=plant.states.angles)
        x0 = x_eq.copy()
        x0[plant.states.index(angle)] += 0.1
        task = Task(name=f"{name}/balance", dt=dt, duration=3.0, cost=cost,
                    initial_state=GaussianState(x0, std=[1e-3, 1e-3, 1e-3, 1e-3]))
        m = MeasurementModel(plant.states, measured, noise_std=2e-3)
        full = MeasurementModel(plant.states)
        results[name] = {}
        for est_name, est in estimators(plant, spec, m, x_eq).items():
            sim = Simulator(plant, spec, measurement=full if est is None else m)
            costs, t0 = [], time.perf_counter()
            for seed in range(n_seeds):
                tr = rollout(sim, lqr, task, estimator=est, rng=np.random.default_rng(seed))
                costs.append(tr.total_cost)
            wall = (time.perf_counter() - t0) / n_seeds
            vel = [v for _, v in plant.states.velocity_pairs()]
            vel_rmse = np.sqrt(np.mean((tr.x_hat - tr.x)[:, vel] ** 2, 0)).tolist()
            results[name][est_name] = {"median_cost": float(np.median(costs)), "max_cost": float(np.max(costs)),
                                       "velocity_rmse_last_run": vel_rmse, "seconds_per_episode": wall}
        base = results[name]["full state (no noise)"]["median_cost"]
        for r in results[name].values():
            r["cost_ratio_to_full_state"] = r["median_cost"] / base
    return results


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    res = run(args.seeds)
    for name, rows in res.items():
        print(f"\n{name}: median closed-loop cost over {args.seeds} seeds")
        print("| estimator | median cost | ratio to full state | max cost | velocity RMSE (last run) | s/episode |")
        print("|---|---|---|---|---|---|")
        for est, r in rows.items():
            v = ", ".join(f"{e:.3g}" for e in r["velocity_rmse_last_run"])
            print(f"| {est} | {r['median_cost']:.4g} | {r['cost_ratio_to_full_state']:.3f} | "
                  f"{r['max_cost']:.4g} | {v} | {r['seconds_per_episode']:.3f} |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
