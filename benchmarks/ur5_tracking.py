"""UR5 tracking baselines: computed torque (MuJoCo inverse dynamics + PD) vs MC-PILCO's PD.

Usage: python benchmarks/ur5_tracking.py
"""

from __future__ import annotations

import time

import numpy as np

from controlkit.controllers import ComputedTorque, JointPD
from controlkit.core import FixedState, Task
from controlkit.rollout import rollout
from plants._mujoco import MujocoSimulator
from plants.ur5 import UR5, reference_trajectory, tracking_cost, tracking_rmse


def main() -> None:
    p = UR5()
    ref = reference_trajectory()
    task = Task(name="ur5/tracking", dt=0.02, duration=4.0, initial_state=FixedState(ref[0]))
    rows = []
    ctrls = {"computed torque (Kp 900, Kd 60)": ComputedTorque(p, ref, 0.02, 900.0, 60.0, u_low=p.inputs.low,
                                                               u_high=p.inputs.high),
             "computed torque (Kp 400, Kd 40)": ComputedTorque(p, ref, 0.02, 400.0, 40.0, u_low=p.inputs.low,
                                                               u_high=p.inputs.high),
             "PD, Kp 1, Kd 0.01 (MC-PILCO's exploration)": JointPD(ref, 0.02, 1.0, 0.01, u_low=-np.ones(6),
                                                                 u_high=np.ones(6))}
    for name, c in ctrls.items():
        t0 = time.perf_counter()
        tr = rollout(MujocoSimulator(p), c, task)
        wall = time.perf_counter() - t0
        per_joint = np.sqrt(np.mean((tr.x[:, :6] - ref[:, :6]) ** 2, axis=0))
        rows.append((name, tracking_rmse(tr.x, ref), per_joint, float(tracking_cost(tr.x, ref).sum()), wall))
    print("| controller | joint RMSE [rad] | per joint [rad] | MC-PILCO tracking cost (sum) | wall s |")
    print("|---|---|---|---|---|")
    for name, rmse, pj, cost, wall in rows:
        print(f"| {name} | {rmse:.4f} | {', '.join(f'{v:.3f}' for v in pj)} | {cost:.2f} | {wall:.2f} |")


if __name__ == "__main__":
    main()
