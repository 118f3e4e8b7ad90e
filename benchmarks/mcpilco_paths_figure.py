"""Particles of a saved trial under per-step GP draws and under whole-function samples, vs the plant.

Usage: python benchmarks/mcpilco_paths_figure.py RUN_DIR --trial 2 [--particles 100] [--seed 0] [--smoke] --out PNG

Loads the GP the trial optimised on (``trial_KK/gp``) and the policy deployed at that trial, rolls
``--particles`` particles through the model without dropout twice — per-step draws (the paper's)
and `GPFunctionSamples` (``PolicyOptConfig(paths=PathSampling())``) — and draws the cart position and the pole angle of
both against the plant's rollout of that trial. Prints the model success fraction of each.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--trial", type=int, default=2)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--smoke", action="store_true", help="the run is a --smoke run")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from controlkit.controllers.mcpilco import load_policy, particle_rollout
    from controlkit.controllers.mcpilco.experiments import build
    from controlkit.core.trajectory import Trajectory
    from controlkit.models.gp import GPDynamicsModel

    torch.set_num_threads(1)
    run, k = Path(args.run_dir), args.trial
    scenario = json.loads((run / "summary.json").read_text())["scenario"]
    _, task, trainer = build(scenario, smoke_run=args.smoke)
    model = GPDynamicsModel.load(run / f"trial_{k:02d}" / "gp", prior=trainer.prior)
    _, policy = load_policy(run, k)
    plant = Trajectory.load(run / f"trial_{k:02d}" / "rollout.npz")
    gen = torch.Generator().manual_seed(args.seed)
    x0 = torch.as_tensor(task.initial_state.sample(np.random.default_rng(args.seed), args.particles))
    names = tuple(model.states.names)
    t = np.arange(task.n_steps + 1) * task.dt
    policy.eval()
    rows = {}
    with torch.no_grad():
        for label, dyn in (("per-step draws", model), ("function samples", model.draw_paths(args.particles, gen))):
            xs = particle_rollout(dyn, policy, task, x0, gen)[0].numpy()
            rows[label] = (xs, trainer.success.fraction(t, xs, names))
    show = [i for i, n in enumerate(names) if n in ("p", "theta")] or [0, 1]
    fig, axes = plt.subplots(len(rows), len(show), figsize=(4.2 * len(show), 3.0 * len(rows)), squeeze=False,
                             sharex=True)
    for r, (label, (xs, frac)) in enumerate(rows.items()):
        for c, i in enumerate(show):
            a = axes[r, c]
            a.plot(t, xs[:, :, i], color="tab:blue", alpha=0.15, lw=0.8)
            a.plot(plant.t, plant.x[:, i], "k", lw=2, label="plant")
            a.set_title(f"{label}: {names[i]} (model success {frac:.2f})", fontsize=9)
            a.grid(alpha=0.3)
        axes[r, 0].legend(loc="best", fontsize=8)
    for a in axes[-1]:
        a.set_xlabel("t [s]")
    summary = json.loads((run / "summary.json").read_text())
    ok = summary["trials"][k]["success"]
    fig.suptitle(f"{scenario} seed {summary['seed']}, trial {k} (plant: {'success' if ok else 'failure'})")
    fig.tight_layout()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    for label, (_, frac) in rows.items():
        print(f"{label}: model success {frac:.2f}")
    print(f"plant success: {ok}; figure: {out}")


if __name__ == "__main__":
    main()
