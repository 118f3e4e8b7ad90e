"""Warm-started vs fresh GP refits along saved MC-PILCO runs.

Usage: python benchmarks/gp_restart.py RUN_DIR [RUN_DIR ...]   (run dirs of benchmarks/mcpilco_cartpole.py)

For each trial k >= 1 of each run, the data the loop had before trial k is refitted three ways with
the run's GP settings: warm (the chain of warm starts from the exploration fit on, as the loop did
before ``fresh_restart``), fresh (from the initial hyperparameters), and both (the default now:
per output, the higher marginal likelihood). Printed: the marginal likelihoods and the one-step
RMSE of the Δv targets on the plant rollout of trial k, which none of the fits saw.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    args = ap.parse_args()
    import numpy as np
    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco.config import MCPilcoConfig
    from controlkit.core.signals import signals_from_json
    from controlkit.core.trajectory import Trajectory
    from controlkit.data import TransitionDataset, VelocityTarget
    from controlkit.models import GPDynamicsModel

    print("| run | trial | N | MLL warm | MLL fresh | MLL both | RMSE warm | RMSE fresh | RMSE both |")
    print("|---|---|---|---|---|---|---|---|---|")
    for run in args.runs:
        run = Path(run)
        cfg = json.loads((run / "config.json").read_text())
        if cfg.get("prior"):
            print(f"skipping {run}: physics-prior runs need the prior object")
            continue
        states = signals_from_json(cfg["states"])
        gp_cfg = MCPilcoConfig.from_dict(cfg["config"]).gp
        expl = Trajectory.load(run / "exploration.npz")
        dt = float(expl.t[1])
        summary = json.loads((run / "summary.json").read_text())
        n_done = len(summary["trials"])
        data = [TransitionDataset(expl.y[:-1], expl.u, expl.y[1:])]
        data += [TransitionDataset.load(run / f"trial_{k:02d}" / "data.npz") for k in range(n_done - 1)]

        def model(**kw):
            return GPDynamicsModel(states, 1, VelocityTarget(states, dt), dataclasses.replace(gp_cfg, **kw))

        def rmse(m, traj):
            with torch.no_grad():
                X, U, Xn = (torch.as_tensor(a) for a in (traj.y[:-1], traj.u, traj.y[1:]))
                mu, _ = m.predict_outputs(X, U)
                return np.sqrt(((m.target.targets(X, Xn) - mu) ** 2).mean(0).numpy())

        warm, both = model(fresh_restart=False), model()
        for k in range(n_done):
            now = data[k].arrays()
            warm.fit(*now)  # the chain of warm starts the loop made: exploration, trial 0, ...
            both.fit(*now)
            if k == 0:
                continue
            traj = Trajectory.load(run / f"trial_{k:02d}" / "rollout.npz")
            fresh = model(warm_start=False).fit(*now)
            fmt = lambda a: ", ".join(f"{v:.3g}" for v in a)  # noqa: E731
            print(f"| {run.name} | {k} | {len(now[0])} | {fmt(warm.marginal_log_likelihood())} | "
                  f"{fmt(fresh.marginal_log_likelihood())} | {fmt(both.marginal_log_likelihood())} | "
                  f"{fmt(rmse(warm, traj))} | {fmt(rmse(fresh, traj))} | {fmt(rmse(both, traj))} |")


if __name__ == "__main__":
    main()
