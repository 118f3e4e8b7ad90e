"""How much of the Qube's 5.0 is reachable on the course report's setting, on the true model.

The report's Qube episode: 500 steps of 0.01 s from hanging, reward exp(-(...)) · 0.01 per step, at
most 5.0. For each seed this runs NMPC-IPOPT (N = 100) in closed loop on the simulator, then solves
the whole 500-step problem once (the same cost, the simulator's own discretisation), warm-started
from that closed loop (without the reference's arm-limit walls, which act only beyond |θ| = 1.5 rad:
the plan's largest |θ| is printed), and reports the reward of the optimal plan on the model: a local optimum of
the whole episode, so the best any controller can reach from this start, as far as a local solver
can tell. Its open-loop replay on the simulator is reported too: the upright is unstable, so a plan
replayed without feedback falls.

Usage: python benchmarks/qube_report_bound.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from controlkit.controllers.mpc import NMPC, NMPCConfig, OCPConfig
from controlkit.core import load_scenario
from controlkit.metrics import evaluate
from controlkit.rollout import rollout
from controlkit.scenarios import build


class _OpenLoop:
    def __init__(self, U: np.ndarray, dt: float) -> None:
        self.U, self.dt = U, dt

    def reset(self, *, seed: int | None = None) -> None:
        pass

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        return self.U[min(round(t / self.dt), len(self.U) - 1)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    sc = load_scenario("qube/swing-up").replace(name="qube/swing-up-report", dt=0.01, substeps=2,
                                                task_kwargs={"duration": 5.0})
    b = build(sc)
    task, sim = b.task, b.sim
    N, spec = task.n_steps, sim.spec
    print("| seed | NMPC N = 100, closed loop | whole-episode plan on the model | plan replayed open loop | "
          "max |θ| of the plan | IPOPT iterations | solve s |")
    print("|---|---|---|---|---|---|---|")
    for s in range(args.seeds):
        x0 = task.initial_state.sample(np.random.default_rng(1000 + s))
        cl = NMPC(sim.plant, task, NMPCConfig(solver="ipopt", ocp=OCPConfig(horizon=100)))
        tr = rollout(sim, cl, task, x0=x0, rng=np.random.default_rng(0))
        full = NMPC(sim.plant, task, NMPCConfig(solver="ipopt", max_iter=3000,
                                                ocp=OCPConfig(horizon=N, scheme=spec.scheme, substeps=spec.substeps)))
        ocp = full.ocp
        w0 = ocp.initial_guess(x0)
        X, U = np.asarray(tr.x), np.asarray(tr.u)
        w0[ocp.ix], w0[ocp.iu] = X[: N + 1], U[:N]
        t0 = time.perf_counter()
        sol = full.solver(x0=w0, p=x0, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg)
        solve_s = time.perf_counter() - t0
        st = full.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        Xo, Uo = w[ocp.ix].reshape(N + 1, -1), w[ocp.iu].reshape(N, -1)
        planned = float(np.sum(task.reward.numpy(Xo[:N], Uo)))
        arm = float(np.max(np.abs(Xo[:, 0])))
        replay = rollout(sim, _OpenLoop(Uo, task.dt), task, x0=x0, rng=np.random.default_rng(0))
        r_cl = evaluate(tr, task, ["task_reward"])["task_reward"]
        r_ol = evaluate(replay, task, ["task_reward"])["task_reward"]
        status = "" if st["success"] else f" ({st['return_status']})"
        print(f"| {s} | {r_cl:.4f} | {planned:.4f}{status} | {r_ol:.4f} | {arm:.2f} | {st['iter_count']} "
              f"| {solve_s:.1f} |", flush=True)


if __name__ == "__main__":
    main()
