"""Online velocity estimators of MC-PILCO4PMS on the cart-pole (positions only, 1/30 s, noise 3e-3).

Usage: python benchmarks/pms_velocity_estimators.py [--seeds 0 1 2 3]

For each seed, one 3 s plant rollout under MC-PILCO's uniform random exploration forces; every
estimator sees the same noisy position measurements. Printed: RMSE of the velocity estimates
against the true velocities (ṗ, θ̇), averaged over the seeds, for MC-PILCO's finite difference +
butter(1, 0.5) and for `KinematicKalmanFilter` at several white-acceleration stds q.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    args = ap.parse_args()
    import numpy as np

    from controlkit.controllers.mcpilco.experiments import build
    from controlkit.estimators import KinematicKalmanFilter
    from controlkit.policies.exploration import UniformRandom
    from controlkit.rollout import rollout

    sim, task, lowpass_trainer = build("cartpole-pms")
    kalman_cfg = build("cartpole-pms-kalman")[2].config.pms
    makers = {"FD + butter(1, 0.5) (cartpole-pms)": lambda: lowpass_trainer._estimator(sim)}
    for q in (3.0, 10.0, 30.0, 100.0, kalman_cfg.kalman_accel_std):
        label = f"Kalman q = {q}" + (" (cartpole-pms-kalman)" if q == kalman_cfg.kalman_accel_std else "")
        makers[label] = lambda q=q: KinematicKalmanFilter(sim.measurement, sim.dt, accel_std=q,
                                                          v0_std=kalman_cfg.kalman_v0_std)
    vel = [1, 3]
    err: dict[str, list] = {k: [] for k in makers}
    for seed in args.seeds:
        traj = rollout(sim, UniformRandom(np.array([10.0]), seed=seed), task, rng=np.random.default_rng(seed),
                       estimator=lowpass_trainer._estimator(sim))
        for label, make in makers.items():
            est = make()
            est.reset(traj.x[0])
            E = np.array([est.update(y) for y in traj.y])
            err[label].append(np.sqrt(((E[:, vel] - traj.x[:, vel]) ** 2).mean(0)))
    print(f"seeds {args.seeds}, {task.n_steps} samples each at dt = {sim.dt:.4f} s, "
          f"noise std {sim.measurement.noise_std}")
    print("| estimator | RMSE ṗ [m/s] | RMSE θ̇ [rad/s] |\n|---|---|---|")
    for label, e in err.items():
        m = np.mean(e, 0)
        print(f"| {label} | {m[0]:.3f} | {m[1]:.3f} |")


if __name__ == "__main__":
    main()
