"""MC-PILCO on the UR5 (Scenario 6): tracking error per trial against the baselines, figure and video.

Reads run directories of ``controlkit mcpilco ur5 ... --out RUN`` and reports, per trial, the joint
RMSE of the plant rollout against the reference, its tracking cost, and the fit and policy
seconds; beside them the computed-torque controller on MuJoCo's exact model and MC-PILCO's
exploration PD, run here. ``--figure`` draws the joints of the last trial, the PD and the
reference; ``--video`` renders the last trial (left) next to the reference (right); both of the
first run.

Usage: python benchmarks/mcpilco_ur5.py RUN [RUN ...] [--figure OUT.png] [--video OUT.mp4] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np

from controlkit.compare.protocol import held_out
from controlkit.controllers import ComputedTorque, JointPD
from controlkit.core import FixedState, Task, Trajectory
from controlkit.rollout import rollout
from plants._mujoco import MujocoSimulator
from plants.ur5 import UR5, reference_trajectory, tracking_cost, tracking_rmse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--figure", default=None)
    ap.add_argument("--video", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    p, ref = UR5(), reference_trajectory()
    rows = []
    for run in map(Path, args.runs):
        summary = json.loads((run / "summary.json").read_text())
        for t in summary["trials"]:
            tr = Trajectory.load(run / f"trial_{t['trial']:02d}" / "rollout.npz")
            rows.append({"controller": f"MC-PILCO seed {summary['seed']}, trial {t['trial']}",
                         "rmse": tracking_rmse(tr.x, ref), "cost": float(tracking_cost(tr.x, ref).sum()),
                         "interaction_s": t["interaction_s"], "learning_s": t["fit_s"] + t["policy_s"],
                         "steps": t["policy_steps"]})
    run = Path(args.runs[0])
    summary = json.loads((run / "summary.json").read_text())
    task = Task(name="ur5/tracking", dt=0.02, duration=4.0, initial_state=FixedState(ref[0]))
    base = {"computed torque (MuJoCo model, Kp 900, Kd 60)":
            ComputedTorque(p, ref, 0.02, 900.0, 60.0, u_low=p.inputs.low, u_high=p.inputs.high),
            "PD (Kp 1, Kd 0.01, the exploration)": JointPD(ref, 0.02, 1.0, 0.01, u_low=-np.ones(6), u_high=np.ones(6))}
    trajs = {}
    for name, c in base.items():
        trajs[name] = tr = rollout(MujocoSimulator(p), c, task)
        rows.append({"controller": name, "rmse": tracking_rmse(tr.x, ref),
                     "cost": float(tracking_cost(tr.x, ref).sum()), "interaction_s": None, "learning_s": None,
                     "steps": None})
    print("| controller | joint RMSE rad | tracking cost (sum of 201) | interaction s | learning s |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['controller']} | {r['rmse']:.4f} | {r['cost']:.2f} | {r['interaction_s'] or '–'} | "
              f"{'–' if r['learning_s'] is None else round(r['learning_s'])} |")
    last = Trajectory.load(run / f"trial_{summary['trials'][-1]['trial']:02d}" / "rollout.npz")
    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 3, figsize=(12, 5.5), sharex=True)
        pd = trajs["PD (Kp 1, Kd 0.01, the exploration)"]
        for j, ax in enumerate(axes.ravel()):
            ax.plot(last.t, ref[:, j], "k", lw=2, label="reference")
            ax.plot(last.t, last.x[:, j], label=f"MC-PILCO, trial {summary['trials'][-1]['trial']}")
            ax.plot(pd.t, pd.x[:, j], "--", label="PD (exploration)")
            ax.set_title(p.state_names[j])
            ax.grid(alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        for ax in axes[1]:
            ax.set_xlabel("t [s]")
        fig.tight_layout()
        fig.savefig(args.figure, dpi=110)
    if args.video:
        p.save_video(last.x, args.video, reference=ref, width=320, height=240)
    if args.json:
        seeds = sorted(json.loads((Path(r) / "summary.json").read_text())["seed"] for r in args.runs)
        kind = "report seeds" if held_out(seeds) else "seeds"
        _result.save(args.json, rows, runs=len(args.runs), seeds=f"{len(seeds)} {kind} ({', '.join(map(str, seeds))})")


if __name__ == "__main__":
    main()
