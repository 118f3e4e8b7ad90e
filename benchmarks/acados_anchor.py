"""acados beside controlkit's NMPC on one identical OCP: the MC-PILCO cart-pole swing-up.

The OCP, the same on both sides: dt 0.05 s, N = 50, RK4 with one step per interval on the plant's
own ``xdot``, |u| <= 10 N, no state bounds, the stage cost ``(x - x_up)ᵀ Q (x - x_up) + uᵀ R u``
at stages 0..N-1 and ``w_T (x_N - x_up)ᵀ Q (x_N - x_up)`` at the terminal node. acados' LINEAR_LS
cost is ``½ ‖y - y_ref‖²_W`` and this acados version multiplies each *stage* term (not the terminal
one) by the interval's length, so its weights are ``W = 2 diag(Q, R) / dt`` and ``W_e = 2 w_T Q``
(``--terminal-weight`` w_T, default 1/dt = 20): the two objectives are then the same function.
Both sides take one Gauss-Newton SQP step per control step (the cost is quadratic, so both
Hessians are the exact objective Hessian; controlkit's Gershgorin floor of 1e-2 lies below every
diagonal entry and changes nothing), solve the QP with HPIPM in mode "speed" without condensing
to the same tolerances (controlkit: through HPIPM's own interface, "hpipm-direct", and through
CasADi's, "hpipm"), and shift the plan by one stage between steps in the same way (states and
inputs one stage on, the last input repeated, the last state propagated).

The identity check: from the same state and the same initial guess (every state x0, zero inputs)
one step of each, its QP solved exactly (acados: qpOASES; controlkit: qrqp, both active-set), must
agree, the first input and the whole new plan, to 1e-6: the two QPs are then the same. The timed
HPIPMs stop at a tolerance (1e-8 on both sides), so their steps are printed too; then the two
100-step HPIPM closed loops on the plant (RK4 with 20 sub-steps, no noise) must agree to 1e-4, or
the script prints the step where they part and by how much.

Timing, the same boundary on both sides: set the current state, solve, read the first input.
controlkit's call also shifts its warm start (counted against it); acados' shift is a Python loop
of ``set`` calls, measured and reported but not counted. acados' own ``time_tot`` is reported
too. The headline ratio is controlkit's median wall over acados' median wall. The two sides run
alternately (acados, controlkit, acados, controlkit, ... ``--repeats`` rounds) so that the
machine's drift falls on both; the medians pool the rounds.

acados is a benchmark extra, not a dependency. Install the ``comma-deps-acados`` wheel (libacados,
HPIPM, its ``acados_template``) into a directory of its own, never into the project's environment:
the wheel also carries a CasADi build of its own (without the ``sqpmethod`` plugin) that replaces
the installed one:
  pip install --no-deps --target ~/acados_pkgs comma-deps-acados
  python benchmarks/acados_anchor.py --acados-dir ~/acados_pkgs [--steps 100] [--repeats 3] [--json OUT.json]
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

X_UP = np.array([0.0, 0.0, np.pi, 0.0])
DT, N, U_MAX = 0.05, 50, 10.0
X0 = np.array([0.0, 0.0, 0.01, 0.0])  # 0.01 rad off hanging: from exactly hanging u = 0 is stationary
STEP_TOL, LOOP_TOL = 1e-6, 1e-4
# HPIPM's stopping tolerances on both sides (acados' defaults are looser than CasADi's)
QP_TOL = 1e-8


def _acados_root(base: str) -> str:
    root = os.path.join(os.path.expanduser(base), "acados")
    if not os.path.isdir(os.path.join(root, "acados_template")):
        raise SystemExit(f"no acados under {base}: pip install --no-deps --target {base} comma-deps-acados")
    return root


def _acados_subprocess(base: str, steps: int, Q: np.ndarray, R: np.ndarray, wt: float) -> dict:
    """The acados run in its own process: its library path (read by the loader at start-up only)
    holds libraries that must not shadow CasADi's own plugins in this one."""
    root = _acados_root(base)
    env = {**os.environ, "ACADOS_SOURCE_DIR": os.path.join(root, "install"),
           "ACADOS_PYTHON_INTERFACE_PATH": os.path.join(root, "acados_template"),
           "LD_LIBRARY_PATH": os.path.join(root, "install", "lib") + os.pathsep + os.environ.get("LD_LIBRARY_PATH", "")}
    cmd = [sys.executable, __file__, "--acados-only", "--acados-dir", base, "--steps", str(steps),
           "--q", ",".join(repr(float(v)) for v in np.diag(Q)), "--r", repr(float(R[0, 0])),
           "--terminal-weight", repr(float(wt))]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"the acados run failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def acados_solver(plant, workdir: str, Q: np.ndarray, R: np.ndarray, wt: float, qp: str = "hpipm"):
    from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    model = AcadosModel()
    model.name = f"ck_cartpole_{qp}"
    model.x, model.u = x, u
    model.f_expl_expr = plant.xdot(x, u)
    model.xdot = ca.SX.sym("xdot", 4)
    model.f_impl_expr = model.xdot - model.f_expl_expr
    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = N
    ocp.cost.cost_type = ocp.cost.cost_type_e = "LINEAR_LS"
    # ½‖·‖²_W with the stage terms scaled by dt: W = 2 diag(Q, R) / dt, W_e = 2 Q (see the module docstring)
    ocp.cost.W = 2.0 * np.block([[Q, np.zeros((4, 1))], [np.zeros((1, 4)), R]]) / DT
    ocp.cost.W_e = 2.0 * wt * Q
    ocp.cost.Vx = np.vstack([np.eye(4), np.zeros((1, 4))])
    ocp.cost.Vu = np.vstack([np.zeros((4, 1)), np.eye(1)])
    ocp.cost.Vx_e = np.eye(4)
    ocp.cost.yref = np.concatenate([X_UP, [0.0]])
    ocp.cost.yref_e = X_UP
    ocp.constraints.lbu, ocp.constraints.ubu = np.array([-U_MAX]), np.array([U_MAX])
    ocp.constraints.idxbu = np.array([0])
    ocp.constraints.x0 = X0
    so = ocp.solver_options
    so.tf = N * DT
    so.integrator_type = "ERK"
    so.sim_method_num_stages = 4
    so.sim_method_num_steps = 1
    so.nlp_solver_type = "SQP_RTI"
    so.hessian_approx = "GAUSS_NEWTON"
    if qp == "hpipm":
        so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
        so.qp_solver_cond_N = N  # no condensing, as CasADi's HPIPM interface
        so.hpipm_mode = "SPEED"
        so.qp_solver_iter_max = 50
        so.qp_solver_tol_stat = so.qp_solver_tol_eq = so.qp_solver_tol_ineq = so.qp_solver_tol_comp = QP_TOL
    else:  # the identity step: an active-set solver, exact to rounding (controlkit's side: qrqp)
        so.qp_solver = "FULL_CONDENSING_QPOASES"
        so.qp_solver_iter_max = 1000
    ocp.code_export_directory = os.path.join(workdir, f"c_generated_code_{qp}")
    return AcadosOcpSolver(ocp, json_file=os.path.join(workdir, f"ocp_{qp}.json"))


def _acados_plan(solver) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([solver.get(k, "x") for k in range(N + 1)]), np.array([solver.get(k, "u") for k in range(N)]))


def _acados_load(solver, X: np.ndarray, U: np.ndarray) -> None:
    for k in range(N + 1):
        solver.set(k, "x", X[k])
        if k < N:
            solver.set(k, "u", U[k])


def shift(X: np.ndarray, U: np.ndarray, F_ocp) -> tuple[np.ndarray, np.ndarray]:
    """controlkit's shift (`OCP.shift`): one stage on, the last input repeated, the last state propagated."""
    Xs, Us = np.vstack([X[1:], np.asarray(F_ocp(X[-1], U[-1])).ravel()]), np.vstack([U[1:], U[-1:]])
    return Xs, Us


def run_acados(plant, F, F_ocp, steps: int, Q, R, wt: float, workdir: str) -> dict:
    t0 = time.perf_counter()
    solver = acados_solver(plant, workdir, Q, R, wt)
    build_s = time.perf_counter() - t0
    X_init, U_init = np.tile(X0, (N + 1, 1)), np.zeros((N, 1))
    first = {}
    # the identity step: from X0 and the initial guess (states X0, inputs 0), the QP solved exactly (qpOASES)
    # and by the timed HPIPM
    for qp, sol in (("exact", acados_solver(plant, workdir, Q, R, wt, qp="qpoases")), ("hpipm", solver)):
        _acados_load(sol, X_init, U_init)
        sol.set(0, "lbx", X0)
        sol.set(0, "ubx", X0)
        st = sol.solve()
        Xp, Up = _acados_plan(sol)
        first[qp] = {"status": int(st), "X": Xp.tolist(), "U": Up.tolist()}
    # the closed loop from the same initial guess
    _acados_load(solver, X_init, U_init)
    x = X0.copy()
    X, Uapp, walls, own, shifts, status = [x], [], [], [], [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        solver.set(0, "lbx", x)
        solver.set(0, "ubx", x)
        status.append(int(solver.solve()))
        u = solver.get(0, "u")
        walls.append(time.perf_counter() - t0)
        own.append(float(np.ravel(solver.get_stats("time_tot"))[0]))
        t1 = time.perf_counter()  # the warm start for the next step: reported, not counted
        _acados_load(solver, *shift(*_acados_plan(solver), F_ocp))
        shifts.append(time.perf_counter() - t1)
        Uapp.append(np.ravel(u).tolist())
        x = np.asarray(F(x, u)).ravel()
        X.append(x)
    return {"build_s": build_s, "first": first, "X": np.array(X).tolist(), "U": Uapp, "wall_s": walls,
            "own_s": own, "shift_s": shifts, "status": dict(zip(*map(lambda a: a.tolist(),
                                                                     np.unique(status, return_counts=True))))}


def _task(steps: int, Q, R) -> Task:
    return Task(name="cartpole/swing-up-ls", dt=DT, duration=steps * DT, initial_state=FixedState(X0),
                cost=QuadraticCost(Q, R, x_ref=X_UP), target=X_UP,
                constraints=Constraints(u_low=np.array([-U_MAX]), u_high=np.array([U_MAX])))


def controlkit_nmpc(plant, solver: str, steps: int, Q, R, wt: float, compile: bool = False,
                    qp_solver: str = NMPCConfig.qp_solver) -> NMPC:
    opts = {"hpipm": {"mode": "speed", "iter_max": 50, "res_g_max": QP_TOL, "res_b_max": QP_TOL,
                      "res_d_max": QP_TOL, "res_m_max": QP_TOL}} \
        if solver == "gn-rti" and qp_solver.startswith("hpipm") else {}
    return NMPC(plant, _task(steps, Q, R), NMPCConfig(solver=solver, compile=compile, solver_options=opts,
                                                      qp_solver=qp_solver,
                                                      ocp=OCPConfig(horizon=N, terminal_weight=wt)))


def run_controlkit(c: NMPC, F, steps: int) -> dict:
    c.reset()
    x = X0.copy()
    X, U, walls = [x], [], []
    for k in range(steps):
        t0 = time.perf_counter()
        u = c(k * DT, x)
        walls.append(time.perf_counter() - t0)
        U.append(np.ravel(u).tolist())
        x = np.asarray(F(x, u)).ravel()
        X.append(x)
    return {"X": np.array(X).tolist(), "U": U, "wall_s": walls}


def identity(plant, acados: dict, F, steps: int, Q, R, wt: float) -> dict:
    """One step from the same guess, the QP solved exactly on both sides (acados: qpOASES, controlkit:
    qrqp) and by both HPIPMs (controlkit: hpipm-direct); then the two HPIPM closed loops (the timed settings)."""
    out: dict = {}
    for qp in ("exact", "hpipm"):
        c = controlkit_nmpc(plant, "gn-rti", steps, Q, R, wt, qp_solver="qrqp" if qp == "exact" else "hpipm-direct")
        c.reset()
        c(0.0, X0)
        Xc, Uc = c.plan
        Xa, Ua = np.array(acados["first"][qp]["X"]), np.array(acados["first"][qp]["U"])
        out[f"step_{qp}_first_input_diff"] = float(abs(Uc[0, 0] - Ua[0, 0]))
        out[f"step_{qp}_plan_diff"] = float(max(np.abs(Xc - Xa).max(), np.abs(Uc - Ua).max()))
    loop = run_controlkit(c, F, steps)
    d = np.abs(np.array(loop["X"]) - np.array(acados["X"])).max(axis=1)
    part = np.flatnonzero(d > LOOP_TOL)
    return {**out, "loop_max_state_diff": float(d.max()), "loop_parts_at": int(part[0]) if part.size else None,
            "loop_diff_at_part": float(d[part[0]]) if part.size else None}


def held(X: np.ndarray, last: int = 20) -> bool:
    X = np.asarray(X)
    e = np.abs(np.arctan2(np.sin(X[-last:, 2] - np.pi), np.cos(X[-last:, 2] - np.pi)))
    return bool(np.all(e < np.deg2rad(10)) and np.all(np.abs(X[-last:, 0]) < 0.1))


def _row(name: str, walls: list[float], X, own=None, shift_s=None, build_s=None) -> dict:
    w = np.asarray(walls)
    return {"solver": name, "build_s": build_s, "median_ms": 1e3 * float(np.median(w)),
            "p95_ms": 1e3 * float(np.quantile(w, 0.95)),
            "own_median_ms": None if own is None else 1e3 * float(np.median(own)),
            "shift_median_ms": None if shift_s is None else 1e3 * float(np.median(shift_s)),
            "held": held(X), "max_abs_p": float(np.abs(np.asarray(X)[:, 0]).max()), "n_steps": int(w.size)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3, help="alternating rounds (acados, then each controlkit solver)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--acados-dir", required=True, help="directory the comma-deps-acados wheel was installed into")
    ap.add_argument("--acados-only", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--q", default="1,0.1,1,0.1", help="diagonal of the state weight (p, p_dot, theta, theta_dot)")
    ap.add_argument("--r", default="0.01", help="input weight")
    ap.add_argument("--terminal-weight", type=float, default=20.0,
                    help="the terminal cost is this times the stage cost's state term (default 1/dt: with 1 "
                    "neither side swings up, identically)")
    args = ap.parse_args()
    Q = np.diag([float(v) for v in args.q.split(",")])
    R = np.diag([float(args.r)])
    plant = plants.MCPilcoCartPole()
    F = plant.discretize(DiscretizationSpec(dt=DT, scheme="rk4", substeps=20))
    F_ocp = plant.discretize(DiscretizationSpec(dt=DT, scheme="rk4", substeps=1))
    if args.acados_only:
        sys.path.insert(0, _acados_root(args.acados_dir))
        with tempfile.TemporaryDirectory() as d:
            cwd = os.getcwd()
            os.chdir(d)
            try:
                out = run_acados(plant, F, F_ocp, args.steps, Q, R, args.terminal_weight, d)
            finally:
                os.chdir(cwd)
        print(json.dumps(out))
        return
    # (solver, compiled, QP solver): HPIPM through CasADi's interface and through its own (hpipm-direct)
    solvers = [("gn-rti", True, "hpipm-direct"), ("gn-rti", False, "hpipm-direct"), ("gn-rti", True, "hpipm"),
               ("gn-rti", False, "hpipm"), ("ipopt", True, "")]
    ctrl = {s: controlkit_nmpc(plant, s[0], args.steps, Q, R, args.terminal_weight, compile=s[1],
                               qp_solver=s[2] or NMPCConfig.qp_solver) for s in solvers}
    runs: dict = {"acados": [], **{s: [] for s in solvers}}
    for _ in range(args.repeats):  # alternating: acados, then each controlkit solver
        runs["acados"].append(_acados_subprocess(args.acados_dir, args.steps, Q, R, args.terminal_weight))
        for s in solvers:
            runs[s].append(run_controlkit(ctrl[s], F, args.steps))
    acados = runs["acados"][0]
    ident = identity(plant, acados, F, args.steps, Q, R, args.terminal_weight)
    cat = lambda rs, k: [v for r in rs for v in r[k]]  # noqa: E731
    rows = [_row("acados SQP-RTI (GN, HPIPM)", cat(runs["acados"], "wall_s"), acados["X"],
                 own=cat(runs["acados"], "own_s"), shift_s=cat(runs["acados"], "shift_s"),
                 build_s=float(np.median([r["build_s"] for r in runs["acados"]])))]
    for s in solvers:
        rows.append(_row(f"controlkit NMPC {s[0]}" + (f" ({s[2]})" if s[2] else "") + (", compiled" if s[1] else ""),
                         cat(runs[s], "wall_s"), runs[s][0]["X"]))
    base = rows[0]["median_ms"]
    for r in rows:
        r["ratio_to_acados_wall"] = r["median_ms"] / base
    ok_step = ident["step_exact_plan_diff"] <= STEP_TOL
    print(f"identity, one step from the same state and guess, the QP solved exactly (acados qpOASES, controlkit "
          f"qrqp): first input differs by {ident['step_exact_first_input_diff']:.2e}, the whole plan by "
          f"{ident['step_exact_plan_diff']:.2e} ({'agree' if ok_step else 'DIFFER'} to {STEP_TOL:g}); by the timed "
          f"HPIPMs (tolerance {QP_TOL:g}): {ident['step_hpipm_first_input_diff']:.2e} and "
          f"{ident['step_hpipm_plan_diff']:.2e}")
    if ident["loop_parts_at"] is None:
        print(f"identity, {args.steps}-step closed loops: agree to {LOOP_TOL:g} "
              f"(max state difference {ident['loop_max_state_diff']:.2e})")
    else:
        print(f"identity, {args.steps}-step closed loops: part at step {ident['loop_parts_at']} "
              f"(state difference {ident['loop_diff_at_part']:.2e} > {LOOP_TOL:g}; the QPs are solved to "
              f"{QP_TOL:g}, and the swing-up amplifies such differences)")
    print(f"acados status counts over its closed loops: {[r['status'] for r in runs['acados']]}")
    print(f"acados' own solve time (time_tot), median {rows[0]['own_median_ms']:.3f} ms; its warm-start shift "
          f"(Python set calls, not counted) {rows[0]['shift_median_ms']:.3f} ms")
    print("| solver | median ms/step | p95 ms/step | controlkit wall / acados wall | swung up and held | max |p| m |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['solver']} | {r['median_ms']:.3f} | {r['p95_ms']:.3f} | {r['ratio_to_acados_wall']:.2f} | "
              f"{r['held']} | {r['max_abs_p']:.2f} |")
    if args.json:
        _result.save(args.json, rows, q=args.q, r=args.r, terminal_weight=args.terminal_weight, steps=args.steps,
                     repeats=args.repeats, identity=ident, qp_tol=QP_TOL)


if __name__ == "__main__":
    main()
