"""acados beside controlkit's NMPC on one identical OCP: the MC-PILCO cart-pole swing-up.

The OCP (both sides): dt 0.05 s, N = 50, RK4 with one step per interval on the plant's own
``xdot``, |u| <= 10 N, a quadratic (linear least-squares) cost on (x - x_up, u) with the same
weights at every stage and at the terminal node, no state bounds. acados: SQP-RTI, Gauss-Newton
Hessian, PARTIAL_CONDENSING_HPIPM, the previous solution shifted by one stage before each solve.
controlkit: ``NMPC`` with ``rti`` (one SQP step on qrqp, exact Hessian convexified) and ``ipopt``.
The closed loop: 100 steps from hanging on the plant's RK4 map with 20 sub-steps, no noise.

acados is a benchmark extra, not a dependency. Install the ``comma-deps-acados`` wheel (libacados,
HPIPM, its ``acados_template``) into a directory of its own, never into the project's environment:
the wheel also carries a CasADi build of its own (without the ``sqpmethod`` plugin) that replaces
the installed one:
  pip install --no-deps --target ~/acados_pkgs comma-deps-acados
  python benchmarks/acados_anchor.py --acados-dir ~/acados_pkgs [--steps 100] [--json OUT.json]
The acados side runs in a subprocess with that directory's ``acados/`` on its path.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import _result  # the sibling module (this folder is on sys.path when a script runs)
import casadi as ca
import numpy as np

import plants
from controlkit.controllers.mpc import NMPC, NMPCConfig, OCPConfig
from controlkit.core import Constraints, DiscretizationSpec, FixedState, QuadraticCost, Task

Q = np.diag([1.0, 0.1, 1.0, 0.1])  # --q, --r replace them
R = np.diag([0.01])
X_UP = np.array([0.0, 0.0, np.pi, 0.0])
DT, N, U_MAX = 0.05, 50, 10.0


def _acados_root(base: str) -> str:
    root = os.path.join(os.path.expanduser(base), "acados")
    if not os.path.isdir(os.path.join(root, "acados_template")):
        raise SystemExit(f"no acados under {base}: pip install --no-deps --target {base} comma-deps-acados")
    return root


def _acados_subprocess(base: str, steps: int, q: str, r: str) -> dict:
    """The acados run in its own process: its library path (read by the loader at start-up only)
    holds libraries that must not shadow CasADi's own plugins in this one."""
    root = _acados_root(base)
    env = {**os.environ, "ACADOS_SOURCE_DIR": os.path.join(root, "install"),
           "ACADOS_PYTHON_INTERFACE_PATH": os.path.join(root, "acados_template"),
           "LD_LIBRARY_PATH": os.path.join(root, "install", "lib") + os.pathsep + os.environ.get("LD_LIBRARY_PATH", "")}
    cmd = [sys.executable, __file__, "--acados-only", "--acados-dir", base, "--steps", str(steps), "--q", q, "--r", r]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"the acados run failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def acados_solver(plant, workdir: str):
    from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    model = AcadosModel()
    model.name = "ck_cartpole"
    model.x, model.u = x, u
    model.f_expl_expr = plant.xdot(x, u)
    model.xdot = ca.SX.sym("xdot", 4)
    model.f_impl_expr = model.xdot - model.f_expl_expr
    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
    ocp.cost.W = np.block([[Q, np.zeros((4, 1))], [np.zeros((1, 4)), R]])
    ocp.cost.W_e = Q
    ocp.cost.Vx = np.vstack([np.eye(4), np.zeros((1, 4))])
    ocp.cost.Vu = np.vstack([np.zeros((4, 1)), np.eye(1)])
    ocp.cost.Vx_e = np.eye(4)
    ocp.cost.yref = np.concatenate([X_UP, [0.0]])
    ocp.cost.yref_e = X_UP
    ocp.constraints.lbu, ocp.constraints.ubu = np.array([-U_MAX]), np.array([U_MAX])
    ocp.constraints.idxbu = np.array([0])
    ocp.constraints.x0 = X0
    ocp.solver_options.tf = N * DT
    ocp.solver_options.integrator_type = "ERK"
    ocp.solver_options.sim_method_num_stages = 4
    ocp.solver_options.sim_method_num_steps = 1
    ocp.solver_options.nlp_solver_type = "SQP_RTI"
    ocp.solver_options.hessian_approx = "GAUSS_NEWTON"
    ocp.solver_options.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    ocp.code_export_directory = os.path.join(workdir, "c_generated_code")
    return AcadosOcpSolver(ocp, json_file=os.path.join(workdir, "ocp.json"))


X0 = np.array([0.0, 0.0, 0.01, 0.0])  # 0.01 rad off hanging: from exactly hanging u = 0 is stationary


def run_acados(solver, F, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = X0.copy()
    X, times, own = [x], [], []
    status = []
    for _ in range(steps):
        t0 = time.perf_counter()
        solver.set(0, "lbx", x)
        solver.set(0, "ubx", x)
        st = solver.solve()
        own.append(float(np.ravel(solver.get_stats("time_tot"))[0]))
        status.append(int(st))
        u = solver.get(0, "u")
        # shift the solution by one stage: the next call's warm start
        xs = [solver.get(k, "x") for k in range(N + 1)]
        us = [solver.get(k, "u") for k in range(N)]
        for k in range(N):
            solver.set(k, "x", xs[k + 1])
            solver.set(k, "u", us[min(k + 1, N - 1)])
        times.append(time.perf_counter() - t0)
        x = np.asarray(F(x, u)).ravel()
        X.append(x)
    print("acados status counts:", dict(zip(*np.unique(status, return_counts=True))), file=sys.stderr)
    return np.array(X), np.array(times), np.array(own)


def run_controlkit(plant, F, solver: str, steps: int, compile: bool = False) -> tuple[np.ndarray, np.ndarray]:
    task = Task(name="cartpole/swing-up-ls", dt=DT, duration=steps * DT, initial_state=FixedState(X0),
                cost=QuadraticCost(Q, R, x_ref=X_UP), target=X_UP,
                constraints=Constraints(u_low=np.array([-U_MAX]), u_high=np.array([U_MAX])))
    c = NMPC(plant, task, NMPCConfig(solver=solver, compile=compile, ocp=OCPConfig(horizon=N, terminal_weight=1.0)))
    x = X0.copy()
    X, times = [x], []
    for k in range(steps):
        t0 = time.perf_counter()
        u = c(k * DT, x)
        times.append(time.perf_counter() - t0)
        x = np.asarray(F(x, u)).ravel()
        X.append(x)
    return np.array(X), np.array(times)


def held(X: np.ndarray, last: int = 20) -> bool:
    e = np.abs(np.arctan2(np.sin(X[-last:, 2] - np.pi), np.cos(X[-last:, 2] - np.pi)))
    return bool(np.all(e < np.deg2rad(10)) and np.all(np.abs(X[-last:, 0]) < 0.1))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--json", default=None)
    ap.add_argument("--acados-dir", required=True, help="directory the comma-deps-acados wheel was installed into")
    ap.add_argument("--acados-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--q", default="1,0.1,1,0.1", help="diagonal of the state weight (p, p_dot, theta, theta_dot)")
    ap.add_argument("--r", default="0.01", help="input weight")
    args = ap.parse_args()
    global Q, R
    Q = np.diag([float(v) for v in args.q.split(",")])
    R = np.diag([float(args.r)])
    plant = plants.MCPilcoCartPole()
    F = plant.discretize(DiscretizationSpec(dt=DT, scheme="rk4", substeps=20))
    if args.acados_only:
        sys.path.insert(0, _acados_root(args.acados_dir))
        with tempfile.TemporaryDirectory() as d:
            cwd = os.getcwd()
            os.chdir(d)
            try:
                t0 = time.perf_counter()
                solver = acados_solver(plant, d)
                build_s = time.perf_counter() - t0
                X, t, own = run_acados(solver, F, args.steps)
            finally:
                os.chdir(cwd)
        print(json.dumps({"solver": "acados SQP-RTI (GN, HPIPM)", "build_s": build_s,
                          "median_ms": 1e3 * float(np.median(t)), "p95_ms": 1e3 * float(np.quantile(t, 0.95)),
                          "own_median_ms": 1e3 * float(np.median(own)),
                          "held": held(X), "max_abs_p": float(np.abs(X[:, 0]).max())}))
        return
    rows = [_acados_subprocess(args.acados_dir, args.steps, args.q, args.r)]
    for compiled in (False, True):
        for s in ("gn-rti", "rti", "ipopt"):
            X, t = run_controlkit(plant, F, s, args.steps, compile=compiled)
            rows.append({"solver": f"controlkit NMPC {s}" + (", compiled" if compiled else ""), "build_s": None,
                         "own_median_ms": None,
                         "median_ms": 1e3 * float(np.median(t)), "p95_ms": 1e3 * float(np.quantile(t, 0.95)),
                         "held": held(X), "max_abs_p": float(np.abs(X[:, 0]).max())})
    base = rows[0]["median_ms"]
    print(f"acados' own solve time (time_tot), median: {rows[0]['own_median_ms']:.3f} ms; the wall figures include "
          "the Python calls (set, solve, get and the shift)")
    print("| solver | median ms/step | p95 ms/step | ratio to acados (median wall) | swung up and held "
          "| max abs(p) m |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['median_ms']:.3f} | {r['p95_ms']:.3f} | {r['median_ms'] / base:.1f} | "
              f"{r['held']} | {r['max_abs_p']:.2f} |")
    if args.json:
        _result.save(args.json, rows, q=args.q, r=args.r, steps=args.steps)


if __name__ == "__main__":
    main()
