"""The Gauss-Newton real-time iteration on the stage-structured QP (solver "gn-rti")."""

import dataclasses
import os
import re

import casadi as ca
import numpy as np
import pytest

import plants
from controlkit.controllers.mpc import NMPC, OCP, NMPCConfig, OCPConfig
from controlkit.controllers.mpc.rti import StageQP, _gershgorin
from controlkit.core import ConfigError, Constraints, FixedState, QuadraticCost, Task
from controlkit.metrics import evaluate
from controlkit.rollout import rollout
from controlkit.scenarios import build


def _boxed_cartpole_task(p_max=0.3):
    """Balance from 0.4 rad off upright with the cart boxed in: the (soft) track bound is active."""
    x_up = np.array([0.0, 0.0, np.pi, 0.0])
    return Task(name="boxed", dt=0.05, duration=2.0, initial_state=FixedState([0.0, 0.0, np.pi - 0.4, 0.0]),
                cost=QuadraticCost(np.diag([1.0, 0.1, 10.0, 0.1]), np.diag([0.01]), x_ref=x_up), target=x_up,
                constraints=Constraints(u_low=np.array([-10.0]), u_high=np.array([10.0]),
                                        x_low=np.array([-p_max, -np.inf, -np.inf, -np.inf]),
                                        x_high=np.array([p_max, np.inf, np.inf, np.inf])))


def test_gershgorin_lift_makes_every_block_positive_definite_and_keeps_dominant_ones():
    rng = np.random.default_rng(0)
    sizes, floor = [3, 5, 2], 1e-2
    blocks = [rng.normal(size=(m, m)) for m in sizes]
    blocks = [b + b.T for b in blocks]
    blocks[2] = np.array([[4.0, 1.0], [1.0, 3.0]])  # already dominant by more than the floor
    H = ca.SX.sym("h", sum(sizes), sum(sizes))
    fn = ca.Function("g", [H], [_gershgorin(H, sizes, floor)])
    full = np.zeros((10, 10))
    o = 0
    for b in blocks:
        full[o:o + len(b), o:o + len(b)] = b
        o += len(b)
    out = np.asarray(fn(full))
    o = 0
    for b in blocks:
        m = len(b)
        lifted = out[o:o + m, o:o + m]
        assert np.linalg.eigvalsh(lifted).min() >= floor - 1e-12
        np.testing.assert_array_equal(lifted - np.diag(np.diag(lifted)), b - np.diag(np.diag(b)))  # only the diagonal
        o += m
    np.testing.assert_array_equal(out[8:, 8:], blocks[2])


@pytest.mark.parametrize("hpipm,qp_solver", [("hpipm", "qrqp"), ("hpipm", "osqp"), ("hpipm-direct", "qrqp")])
def test_hpipm_takes_the_same_step_as_a_general_qp_solver(hpipm, qp_solver):
    """HPIPM (Riccati, stage structure, the terminal slacks moved to stage N-1; through CasADi or its own
    OCP-QP interface) against qrqp / OSQP on the whole sparse QP, with the track bound active, from a
    perturbed plan."""
    plant, task = plants.MCPilcoCartPole(), _boxed_cartpole_task()
    ocp = OCP(plant, task, OCPConfig(horizon=12))
    assert ocp.ns == 1
    rng = np.random.default_rng(1)
    x0 = np.array([0.25, 0.5, np.pi - 0.4, 0.0])
    w = ocp.initial_guess(x0) + 0.05 * rng.normal(size=ocp.nw)
    w[ocp.iu] = np.clip(w[ocp.iu], -10, 10)
    w[ocp.is_] = np.abs(w[ocp.is_])
    a, sa = StageQP(ocp, qp_solver=hpipm).step(w, x0)
    b, sb = StageQP(ocp, qp_solver=qp_solver).step(w, x0)
    assert sa["success"] and sb["success"]
    np.testing.assert_allclose(a, b, atol=1e-5)
    assert np.abs(a - b).max() > 0  # (two solvers, not one)


@pytest.mark.parametrize("qp_solver", ["qrqp", "hpipm", "hpipm-direct"])
def test_the_real_time_iteration_has_the_nlp_solution_as_its_fixed_point(qp_solver):
    """Repeated at one state, the iteration converges to IPOPT's local solution (KKT point), soft bounds included."""
    plant, task = plants.MCPilcoCartPole(), _boxed_cartpole_task(p_max=0.15)
    cfg = OCPConfig(horizon=20)
    x0 = np.array([0.0, 0.0, np.pi - 0.4, 0.0])
    ref = NMPC(plant, task, NMPCConfig(solver="ipopt", tol=1e-10, max_iter=500, ocp=cfg))
    ref(0.0, x0)
    assert not ref.step_info["failed"]
    w_star = ref._w
    X, _ = ref.plan
    assert np.abs(X[:, 0]).max() > 0.149  # the track bound is active
    qp = StageQP(ref.ocp, qp_solver=qp_solver)
    stay, st = qp.step(w_star, x0)
    assert st["success"]
    np.testing.assert_allclose(stay, w_star, atol=1e-5)  # no step away from a KKT point (IPOPT: tol 1e-10)
    if not qp_solver.startswith("hpipm"):
        return  # from the perturbed plan below qrqp and OSQP stop at their iteration caps (1000) on most QPs
    w = w_star.copy()
    w[ref.ocp.iu] += 0.3  # a perturbed plan comes back
    for _ in range(30):
        w, st = qp.step(w, x0)
        assert st["success"]
    np.testing.assert_allclose(w, w_star, atol=1e-5)


def test_a_learned_model_linearised_outside_casadi_takes_the_same_step_as_the_expanded_model():
    """`LearnedModel`: the QP data from the model's values and Jacobians at the plan equal those CasADi
    derives from the expanded map (track bound and terminal soft bound active), and so do the closed loops."""
    from controlkit.controllers.mpc import LearnedModel

    plant, task = plants.MCPilcoCartPole(), _boxed_cartpole_task()
    cfg = OCPConfig(horizon=12)
    spec = OCP(plant, task, cfg).spec
    F = plant.discretize(spec)

    def lin(X, U):  # the plant's values and Jacobians at the stages: a second route to the QP data
        return plant.linearize_discrete_batch(X, U, spec)

    a_ocp, b_ocp = OCP(plant, task, cfg, model=F), OCP(plant, task, cfg, model=LearnedModel(F, lin))
    rng = np.random.default_rng(3)
    x0 = np.array([0.25, 0.5, np.pi - 0.4, 0.0])
    w = a_ocp.initial_guess(x0) + 0.05 * rng.normal(size=a_ocp.nw)
    w[a_ocp.iu] = np.clip(w[a_ocp.iu], -10, 10)
    w[a_ocp.is_] = np.abs(w[a_ocp.is_])
    qa, qb = StageQP(a_ocp), StageQP(b_ocp)
    da, db = qa._qp_data(w, x0), qb._qp_data(w, x0)
    for name, x, y in zip(("h", "g", "a", "lba", "uba", "lbx", "ubx"), da, db):
        np.testing.assert_allclose(np.asarray(ca.densify(y)), np.asarray(ca.densify(x)), rtol=1e-10, atol=1e-10,
                                   err_msg=name)
    (wa, sa), (wb, sb) = qa.step(w, x0), qb.step(w, x0)
    assert sa["success"] and sb["success"]
    np.testing.assert_allclose(wb, wa, atol=1e-9)
    wc, sc = StageQP(b_ocp, qp_solver="hpipm-direct").step(w, x0)  # the linearisation's inputs reach HPIPM's blocks
    assert sc["success"]
    np.testing.assert_allclose(wc, wa, atol=1e-6)
    np.testing.assert_allclose(b_ocp.shift(wa), a_ocp.shift(wa), atol=1e-12)
    ncfg = NMPCConfig(solver="gn-rti", ocp=cfg)
    sim = build("mcpilco-cartpole/balance").sim
    ta = rollout(sim, NMPC(plant, task, ncfg, model=F), task, rng=np.random.default_rng(0))
    tb = rollout(sim, NMPC(plant, task, ncfg, model=LearnedModel(F, lin)), task, rng=np.random.default_rng(0))
    np.testing.assert_allclose(tb.u, ta.u, atol=1e-7)
    with pytest.raises(ConfigError, match="^LearnedModel.linearize must be callable, got ndarray"):
        LearnedModel(F, np.zeros(3))
    with pytest.raises(ConfigError, match="^LearnedModel.function must be a casadi.Function, got function"):
        LearnedModel(lin, lin)
    assert np.abs(ta.u).max() > 1.0  # (a loop that acts)


@pytest.mark.parametrize("qp_solver", ["hpipm", "hpipm-direct"])
def test_gn_rti_swings_up_the_mcpilco_cartpole_without_a_failed_step(qp_solver):
    b = build("mcpilco-cartpole/swing-up")
    task = dataclasses.replace(b.task, duration=5.0)
    c = NMPC(b.plant, task, NMPCConfig(solver="gn-rti", qp_solver=qp_solver, ocp=OCPConfig(horizon=50)))
    for seed in (0, 1):
        tr = rollout(b.sim, c, task, rng=np.random.default_rng(seed), seed=seed)
        assert evaluate(tr, task, ["success"])["success"] == 1.0, seed
        assert not tr.info["failed"].any()


def test_gn_rti_reports_a_failed_qp_and_falls_back_to_the_shifted_plan():
    plant, task = plants.MCPilcoCartPole(), plants.mcpilco_cartpole.swing_up_task()
    cfg = NMPCConfig(solver="gn-rti", ocp=OCPConfig(horizon=20))
    good = NMPC(plant, task, cfg)
    bad = NMPC(plant, task, dataclasses.replace(cfg, solver_options={"hpipm": {"mode": "speed", "iter_max": 1}}))
    x = np.array([0.0, 0.0, 0.3, 0.0])
    assert np.all(bad(0.0, x) == 0.0) and bad.step_info["failed"]  # no plan yet: the box centre
    # HPIPM's own status (1: its iteration cap), not an exception: the QP is not set to raise on failure
    assert bad.step_info["status"] == "1" and bad.step_info["iterations"] == 1
    good(0.0, x)
    X, U = good.plan
    bad._w = good._w
    u = bad(0.05, X[1])
    assert bad.step_info["failed"] and u == pytest.approx(U[1])


def test_gn_rti_settings_are_checked():
    with pytest.raises(ConfigError, match="qp_solver"):
        NMPCConfig(solver="gn-rti", qp_solver="gurobi")
    with pytest.raises(ConfigError, match="hessian_floor"):
        NMPCConfig(solver="gn-rti", hessian_floor=0.0)
    with pytest.raises(ConfigError, match="hessian_floor"):
        NMPCConfig(solver="gn-rti", hessian_floor=float("nan"))


def test_more_gauss_newton_iterations_per_step_converge_the_first_solve_to_ipopts():
    """rti_first_iterations from the constant guess reaches IPOPT's local solution; the later calls
    run rti_iterations each (counted in step_info)."""
    plant, task = plants.MCPilcoCartPole(), _boxed_cartpole_task(p_max=0.15)
    cfg = OCPConfig(horizon=20)
    x0 = np.array([0.0, 0.0, np.pi - 0.4, 0.0])
    ref = NMPC(plant, task, NMPCConfig(solver="ipopt", tol=1e-10, max_iter=500, ocp=cfg))
    u_ref = ref(0.0, x0)
    one = NMPC(plant, task, NMPCConfig(solver="gn-rti", ocp=cfg))
    many = NMPC(plant, task, NMPCConfig(solver="gn-rti", ocp=cfg, rti_iterations=2, rti_first_iterations=40))
    one(0.0, x0)
    u_many = many(0.0, x0)
    assert not many.step_info["failed"] and many.step_info["iterations"] >= 40
    np.testing.assert_allclose(u_many, u_ref, atol=1e-4)
    np.testing.assert_allclose(many._w, ref._w, atol=1e-4)  # the whole plan
    assert np.abs(one._w - ref._w).max() > 1e-1  # one iteration from the constant guess is far from it
    many(task.dt, x0)
    assert 2 <= many.step_info["iterations"] < 40  # later calls: rti_iterations QPs
    with pytest.raises(ConfigError, match="rti_iterations"):
        NMPCConfig(rti_iterations=0)


def _small_stage_qp(**kwargs):
    plant, task = plants.MCPilcoCartPole(), _boxed_cartpole_task()
    ocp = OCP(plant, task, OCPConfig(horizon=8))
    x0 = np.array([0.1, 0.0, np.pi - 0.3, 0.0])
    return ocp, StageQP(ocp, **kwargs), ocp.initial_guess(x0), x0


def test_a_step_reports_the_qp_solvers_own_status_and_iterations():
    for solver in ("hpipm", "qrqp"):
        _, qp, w, x0 = _small_stage_qp(qp_solver=solver)
        assert qp.qp_solver == solver and qp.library is None  # built as asked; not compiled unless asked
        w_next, info = qp.step(w, x0)
        st = qp._qp.stats()
        assert info["success"] and info["return_status"] == str(st["return_status"]) != ""
        assert info["iter_count"] == int(st["iter_count"]) > 1


def test_a_qp_solver_exception_is_a_failed_step_with_its_last_line_as_status():
    """A QP solver that raises (non-finite data from a diverged plan) gives a NaN plan of the same
    shape, no iterations and the exception's last line, cut to 80 characters."""
    _, qp, w, x0 = _small_stage_qp()

    def raising(**_):
        raise RuntimeError("Error in Function::call\nfrom the QP solver\n" + "the last line " + "x" * 100)

    qp._qp = raising
    w_next, info = qp.step(w, x0)
    assert w_next.shape == w.shape and w_next.dtype == w.dtype and np.all(np.isnan(w_next))
    last = "the last line " + "x" * 100
    assert info == {"success": False, "iter_count": 0, "return_status": "exception: " + last[:80]}


@pytest.mark.parametrize("floor", [0.0, -1.0, float("inf"), float("nan"), "0.1"])
def test_stage_qp_refuses_a_bad_hessian_floor_or_solver(floor):
    plant, task = plants.MCPilcoCartPole(), _boxed_cartpole_task()
    ocp = OCP(plant, task, OCPConfig(horizon=4))
    with pytest.raises(ConfigError, match=r"the Hessian floor must be a number > 0, got "):
        StageQP(ocp, floor=floor)
    with pytest.raises(ConfigError, match=r"qp_solver must be one of \['hpipm', .*got 'gurobi'"):
        StageQP(ocp, qp_solver="gurobi")


def test_after_a_failed_qp_resimulate_restarts_from_the_models_prediction_of_the_shifted_inputs():
    """on_failure="resimulate": the failed step applies the shifted plan's input, as "shift" does, and
    the next plan holds the same inputs with states simulated by the prediction model from x̂."""
    plant, task = plants.MCPilcoCartPole(), plants.mcpilco_cartpole.swing_up_task()
    cfg = NMPCConfig(solver="gn-rti", ocp=OCPConfig(horizon=20))
    good = NMPC(plant, task, cfg)
    x = np.array([0.0, 0.0, 0.3, 0.0])
    good(0.0, x)
    x_hat = good.plan[0][1] + np.array([0.05, -0.1, 0.2, 0.3])  # the plant went elsewhere than planned
    fail = {"hpipm": {"mode": "speed", "iter_max": 1}}
    plans = {}
    for mode in ("shift", "resimulate"):
        bad = NMPC(plant, task, dataclasses.replace(cfg, solver_options=fail, on_failure=mode))
        bad._w = good._w.copy()
        u = bad(0.05, x_hat)
        assert bad.step_info["failed"] and u == pytest.approx(good.plan[1][1])
        plans[mode] = bad.plan
    (Xs, Us), (Xr, Ur) = plans["shift"], plans["resimulate"]
    np.testing.assert_array_equal(Us, Ur)
    ocp = OCP(plant, task, cfg.ocp)
    sim = [x_hat]
    for k in range(ocp.N):
        sim.append(np.asarray(ocp.F(sim[-1], Ur[k])).ravel())
    np.testing.assert_allclose(Xr, np.array(sim), rtol=1e-12, atol=1e-12)
    assert np.abs(Xs - np.array(sim)).max() > 0.05  # the shifted plan's states are not the prediction
    with pytest.raises(ConfigError, match="on_failure"):
        NMPCConfig(on_failure="restart")


def test_hpipm_direct_takes_qrqps_step_where_the_hessian_couples_states_and_inputs():
    """A stage cost with a state-input term (HPIPM's S blocks), with the track bound active."""
    from controlkit.core.costs import StageFunction

    class Coupled(StageFunction):  # (p, p_dot, theta - pi, theta_dot) and u, with a u * theta_dot term
        def _expr(self, x, u, ops):
            return x[0] ** 2 + 0.1 * x[1] ** 2 + (x[2] - np.pi) ** 2 + 0.1 * x[3] ** 2 + 0.05 * u[0] ** 2 \
                + 0.2 * u[0] * x[3] + 0.1 * u[0] * x[0]

    plant, boxed = plants.MCPilcoCartPole(), _boxed_cartpole_task()
    task = dataclasses.replace(boxed, cost=Coupled(4, 1))
    ocp = OCP(plant, task, OCPConfig(horizon=12))
    x0 = np.array([0.25, 0.5, np.pi - 0.4, 0.0])
    rng = np.random.default_rng(4)
    w = ocp.initial_guess(x0) + 0.05 * rng.normal(size=ocp.nw)
    w[ocp.is_] = np.abs(w[ocp.is_])
    ref = StageQP(ocp, qp_solver="qrqp")
    H = np.asarray(ca.densify(ref._qp_data(w, x0)[0]))
    assert np.abs(H[ocp.nx:ocp.nx + ocp.nu, :ocp.nx]).max() > 0.05  # u_0 and x_0 are coupled
    (a, sa), (c, sc) = StageQP(ocp, qp_solver="hpipm-direct").step(w, x0), ref.step(w, x0)
    assert sa["success"] and sc["success"]
    np.testing.assert_allclose(a, c, atol=1e-6)


def test_hpipm_direct_reports_hpipms_status_refuses_non_finite_data_and_other_options():
    """The direct interface: HPIPM's own status and iteration count (its cap: status 1), NaN data from a
    diverged plan kept from HPIPM (a NaN plan, no iterations), and options it does not take refused."""
    ocp, qp, w, x0 = _small_stage_qp(qp_solver="hpipm-direct")
    assert qp.qp_solver == "hpipm-direct" and qp.library is None
    w_next, info = qp.step(w, x0)
    assert info["success"] and info["return_status"] == "0" and 1 < info["iter_count"] < 50
    capped = StageQP(ocp, qp_solver="hpipm-direct", qp_options={"hpipm": {"iter_max": 1}})
    _, info = capped.step(w, x0)
    assert info == {"success": False, "return_status": "1", "iter_count": 1}
    bad = w.copy()
    bad[ocp.iu[2]] = np.nan
    w_nan, info = qp.step(bad, x0)
    assert w_nan.shape == w.shape and np.all(np.isnan(w_nan))
    assert info == {"success": False, "iter_count": 0, "return_status": "non-finite QP data"}
    w_again, info = qp.step(w, x0)  # and the next finite QP is solved as before
    assert info["success"] and np.array_equal(w_again, w_next)
    with pytest.raises(ConfigError, match=r"takes only HPIPM's own options \(under 'hpipm'\), got \['print_time'\]"):
        StageQP(ocp, qp_solver="hpipm-direct", qp_options={"print_time": False})
    with pytest.raises(ConfigError, match=r"unknown HPIPM option\(s\) \['tol'\]"):
        StageQP(ocp, qp_solver="hpipm-direct", qp_options={"hpipm": {"tol": 1e-3}})
    with pytest.raises(ConfigError, match=r"HPIPM mode must be one of \['speed_abs', 'speed', 'balance', 'robust'\]"):
        StageQP(ocp, qp_solver="hpipm-direct", qp_options={"hpipm": {"mode": "fast"}})


def test_hpipm_ocp_qp_solves_a_box_and_general_constrained_lq_problem_as_a_dense_qp_solver():
    """`HpipmOcpQp` on its own: a random LQ problem with input bounds, a general constraint on (x, u) and
    a cross term S, solved in place, against qrqp on the same problem written as one dense QP."""
    from controlkit.controllers.mpc.hpipm import HpipmOcpQp

    rng = np.random.default_rng(0)
    N, nx, nu = 6, 2, 1
    A = [np.eye(nx) + 0.3 * rng.normal(size=(nx, nx)) for _ in range(N)]
    B = [rng.normal(size=(nx, nu)) for _ in range(N)]
    b = [0.1 * rng.normal(size=nx) for _ in range(N)]
    Q = [np.diag([1.0 + k, 0.5]) for k in range(N + 1)]
    S = [0.05 * rng.normal(size=(nu, nx)) for _ in range(N)]
    r = [rng.normal(size=nu) for _ in range(N)]
    q = [rng.normal(size=nx) for _ in range(N + 1)]
    C, D = [np.array([[1.0, 0.5]]) for _ in range(N)], [np.array([[0.2]]) for _ in range(N)]
    x0, umax = np.array([0.3, -0.1]), 0.3
    gmax = [0.3] * N
    def col(m):  # column-major
        return np.asarray(m, dtype=float).ravel(order="F").copy()

    hp = HpipmOcpQp([nx] * (N + 1), [nu] * N + [0], [nx] + [0] * N, [nu] * N + [0], [1] * N + [0],
                    {"res_g_max": 1e-10, "res_b_max": 1e-10, "res_d_max": 1e-10, "res_m_max": 1e-10})
    lbu = [np.array([-umax]) for _ in range(N)]
    hp.bind_data({"A": [col(a) for a in A], "B": [col(v) for v in B], "b": b, "Q": [col(v) for v in Q],
                  "S": [col(v) for v in S] + [None], "R": [np.array([0.1])] * N + [None], "q": q, "r": r + [None],
                  "idxbx": [np.arange(nx, dtype=np.int32)] + [None] * N, "lbx": [x0.copy()] + [None] * N,
                  "ubx": [x0.copy()] + [None] * N, "idxbu": [np.zeros(1, dtype=np.int32)] * N + [None],
                  "lbu": lbu + [None], "ubu": [np.array([umax])] * N + [None],
                  "C": [col(v) for v in C] + [None], "D": [col(v) for v in D] + [None],
                  "lg": [np.array([-v]) for v in gmax] + [None], "ug": [np.array([v]) for v in gmax] + [None]})
    U, X = [np.zeros(nu) for _ in range(N)] + [np.zeros(0)], [np.zeros(nx) for _ in range(N + 1)]
    hp.bind_solution(U, X)
    assert hp.solve()[0] == 0
    opti = ca.Opti("conic")
    xs, us = [opti.variable(nx) for _ in range(N + 1)], [opti.variable(nu) for _ in range(N)]
    J = 0.5 * ca.bilin(Q[N], xs[N], xs[N]) + ca.dot(q[N], xs[N])
    for k in range(N):
        J += (0.5 * ca.bilin(Q[k], xs[k], xs[k]) + 0.05 * us[k] ** 2 + ca.dot(q[k], xs[k]) + ca.dot(r[k], us[k])
              + ca.mtimes([us[k].T, S[k], xs[k]]))
        opti.subject_to(xs[k + 1] == A[k] @ xs[k] + B[k] @ us[k] + b[k])
        opti.subject_to(opti.bounded(-umax, us[k], umax))
        opti.subject_to(opti.bounded(-gmax[k], C[k] @ xs[k] + D[k] @ us[k], gmax[k]))
    opti.subject_to(xs[0] == x0)
    opti.minimize(J)
    opti.solver("qrqp", {"print_iter": False, "print_header": False, "print_info": False})
    sol = opti.solve()
    Ur, Xr = np.array([float(sol.value(v)) for v in us]), np.array([sol.value(v) for v in xs])
    np.testing.assert_allclose(np.concatenate(U[:N]), Ur, atol=1e-7)
    np.testing.assert_allclose(np.array(X), Xr, atol=1e-7)
    g = np.array([(C[k] @ Xr[k] + D[k] @ Ur[k:k + 1])[0] for k in range(N)])
    assert np.isclose(np.abs(Ur).max(), umax) and np.isclose(np.abs(g).max(), 0.3)  # both kinds are active
    lbu[2][0] = -0.1  # data are read where they lie, at every solve (u_2 was at -0.3)
    hp.solve()
    assert U[2][0] >= -0.1 - 1e-9 and not np.allclose(np.concatenate(U[:N]), Ur, atol=1e-4)


def test_hpipm_direct_shared_across_threads_gives_each_its_own_step():
    """A built solver is shared by the controllers of one process (`NMPC`'s cache); two threads
    solving different QPs on it at once each get their own sequential answer."""
    import threading

    ocp, qp, w, x0 = _small_stage_qp(qp_solver="hpipm-direct")
    rng = np.random.default_rng(5)
    plans = [w + 0.05 * rng.normal(size=w.size) for _ in range(2)]
    for p in plans:
        p[ocp.is_] = np.abs(p[ocp.is_])
    expected = [qp.step(p, x0)[0] for p in plans]
    wrong = []

    def work(i):
        for _ in range(150):
            got, info = qp.step(plans[i], x0)
            if not (info["success"] and np.array_equal(got, expected[i])):
                wrong.append(i)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not np.allclose(expected[0], expected[1]) and wrong == []


def test_an_hpipm_build_not_checked_before_is_solved_in_a_child_process_first_and_refused_if_it_fails(monkeypatch):
    """A casadi release may ship another HPIPM, whose `d_ocp_qp_set_all` takes another number of
    arrays: a call with the wrong count crashes the process. Such a build is first solved in a child
    process against the KKT system; a failure there refuses the direct interface with a clear error."""
    import subprocess
    import sys

    from controlkit.controllers.mpc import hpipm

    assert hpipm._self_test_in_subprocess() is None  # this build passes its own self-test
    import casadi

    def not_here():
        raise AssertionError("a known build is self-tested")

    with monkeypatch.context() as m:  # a known build is used as it is, without a child process
        m.setattr(hpipm, "_verdicts", {})
        m.setattr(hpipm, "_self_test_in_subprocess", not_here)
        hpipm._check_build(os.path.join(os.path.dirname(casadi.__file__), "libhpipm.so"))
    wrong = subprocess.run([sys.executable, "-c", "import controlkit.controllers.mpc.hpipm as h; "
                            "h._SET_ALL_ARRAYS = 25; h.self_test()"], capture_output=True, text=True)
    assert wrong.returncode != 0 and "ok" not in wrong.stdout  # the signature of another release is caught
    monkeypatch.setattr(hpipm, "_lib", None)
    monkeypatch.setattr(hpipm, "KNOWN_BUILDS", {})
    monkeypatch.setattr(hpipm, "_verdicts", {})
    monkeypatch.setattr(hpipm, "_self_test_in_subprocess", lambda: "its self-test exited with -11")
    with pytest.raises(ConfigError, match=r"HPIPM build .* is not one controlkit's direct interface knows, and its "
                                          r"self-test exited with -11; use qp_solver='hpipm'"):
        hpipm.hpipm_library()
    with pytest.raises(ConfigError, match="use qp_solver='hpipm'"):  # and so is a QP built on it
        hpipm.HpipmOcpQp([2, 2], [1, 0], [0, 0], [0, 0], [0, 0])
    monkeypatch.setattr(hpipm, "_self_test_in_subprocess", lambda: None)
    monkeypatch.setattr(hpipm, "_verdicts", {})
    assert hpipm.hpipm_library() is not None  # an unknown build that passes is used


def test_the_hpipm_self_test_passes_on_this_build_and_fails_when_the_binding_does_not_solve(monkeypatch, capsys):
    """The self-test the child process runs, in this process (this build is a known one, so a crash
    cannot happen here): it prints ok, and it fails when the binding returns no solution."""
    from controlkit.controllers.mpc import hpipm

    hpipm.self_test()
    assert capsys.readouterr().out.strip() == "ok"
    monkeypatch.setattr(hpipm.HpipmOcpQp, "solve", lambda self: (0, 0))  # "solved", nothing written
    with pytest.raises(SystemExit) as exc:
        hpipm.self_test()
    assert exc.value.code == 1
    assert re.fullmatch(r"status 0, differs from the KKT solution by \d\.\de[+-]\d+", capsys.readouterr().out.strip())


def test_hpipm_is_loaded_once_and_a_casadi_package_without_it_is_named(monkeypatch, tmp_path):
    import casadi

    from controlkit.controllers.mpc import hpipm

    monkeypatch.setattr(hpipm, "_lib", None)  # loaded afresh here (an earlier test may have loaded it)
    assert hpipm.hpipm_library() is hpipm.hpipm_library()  # one handle, typed once
    monkeypatch.setattr(hpipm, "_lib", None)
    monkeypatch.setattr(casadi, "__file__", str(tmp_path / "__init__.py"))  # a casadi build without HPIPM
    for check in (True, False):
        with pytest.raises(ConfigError, match=rf"HPIPM could not be loaded from the casadi package \(no libhpipm.so "
                                              rf"in {tmp_path}\); use qp_solver='qrqp' or 'osqp'"):
            hpipm.hpipm_library(check=check)
    (tmp_path / "libhpipm.so").write_bytes(b"not a shared library")
    with pytest.raises(ConfigError, match=r"HPIPM could not be loaded from the casadi package \(.*libblasfeo.so"):
        hpipm.hpipm_library(check=False)


def test_the_child_self_test_names_how_a_wrong_build_failed(monkeypatch):
    """What the refusal says comes from the child: its exit status (a crash: the signal) and the last
    line it wrote to stderr, or that it did not finish."""
    import subprocess

    from controlkit.controllers.mpc import hpipm

    real = subprocess.run
    wrong = "import controlkit.controllers.mpc.hpipm as h; h._SET_ALL_ARRAYS = 25; h.self_test()"
    monkeypatch.setattr(subprocess, "run", lambda cmd, **kw: real([*cmd[:-1], wrong], **kw))
    why = hpipm._self_test_in_subprocess()
    assert re.fullmatch(r"its self-test exited with -?[1-9]\d*(: .+)?", why), why
    fails = "import sys; sys.stderr.write('first\\nHPIPM: bad size\\n'); sys.exit(3)"
    monkeypatch.setattr(subprocess, "run", lambda cmd, **kw: real([*cmd[:-1], fails], **kw))
    assert hpipm._self_test_in_subprocess() == "its self-test exited with 3: HPIPM: bad size"
    quiet = "print('not ok')"
    monkeypatch.setattr(subprocess, "run", lambda cmd, **kw: real([*cmd[:-1], quiet], **kw))
    assert hpipm._self_test_in_subprocess() == "its self-test exited with 0"

    def hangs(cmd, **kw):
        assert kw["timeout"] == 120
        raise subprocess.TimeoutExpired(cmd, kw["timeout"])

    monkeypatch.setattr(subprocess, "run", hangs)
    assert hpipm._self_test_in_subprocess() == "its self-test did not finish in 120 s"


def test_hpipm_ocp_qp_refuses_sizes_and_arrays_that_do_not_fit_before_hpipm_reads_them():
    """HPIPM reads and writes as many values as the stage sizes say: a short array or an index out of
    range would be read past its end, so each is refused with the field and stage named."""
    from controlkit.controllers.mpc.hpipm import HpipmOcpQp

    with pytest.raises(ConfigError, match=r"HPIPM's nu must be whole numbers >= 0, got \[1, -1, 0\]"):
        HpipmOcpQp([2, 2, 2], [1, -1, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0])
    with pytest.raises(ConfigError, match=r"HPIPM bounds more variables than a stage has: nbx \[3, 0, 0\] of nx"):
        HpipmOcpQp([2, 2, 2], [1, 1, 0], [3, 0, 0], [0, 0, 0], [0, 0, 0])
    qp = HpipmOcpQp([2, 2, 2], [1, 1, 0], [2, 0, 0], [1, 1, 0], [0, 0, 0])
    good = {"A": [np.zeros(4)] * 2, "B": [np.zeros(2)] * 2, "b": [np.zeros(2)] * 2, "Q": [np.zeros(4)] * 3,
            "S": [np.zeros(2)] * 2 + [None], "R": [np.zeros(1)] * 2 + [None], "q": [np.zeros(2)] * 3,
            "r": [np.zeros(1)] * 2 + [None], "idxbx": [np.arange(2, dtype=np.int32), None, None],
            "lbx": [np.zeros(2), None, None], "ubx": [np.zeros(2), None, None],
            "idxbu": [np.zeros(1, dtype=np.int32)] * 2 + [None], "lbu": [np.zeros(1)] * 2 + [None],
            "ubu": [np.zeros(1)] * 2 + [None]}
    qp.bind_data(good)
    with pytest.raises(ConfigError, match=r"HPIPM field 'A' of stage 1 has 3 values, expected 4"):
        qp.bind_data({**good, "A": [np.zeros(4), np.zeros(3)]})
    with pytest.raises(ConfigError, match=r"HPIPM field 'lbu' of stage 0 has 0 values, expected 1"):
        qp.bind_data({**good, "lbu": [None, np.zeros(1), None]})
    with pytest.raises(ConfigError, match=r"HPIPM field 'idxbx' of stage 0 must be int32 indices in 0\.\.1, "
                                          r"got \[0, 2\]"):
        qp.bind_data({**good, "idxbx": [np.array([0, 2], dtype=np.int32), None, None]})
    with pytest.raises(ConfigError, match=r"unknown HPIPM stage field\(s\) \['Z'\]"):
        qp.bind_data({**good, "Z": []})
    with pytest.raises(ConfigError, match=r"HPIPM field 'x' of stage 2 has 1 values, expected 2"):
        qp.bind_solution([np.zeros(1), np.zeros(1), None], [np.zeros(2), np.zeros(2), np.zeros(1)])
    with pytest.raises(ConfigError, match=r"HPIPM field 'u' of stage 0 has 2 values, expected 1"):
        qp.bind_solution([np.zeros(2), np.zeros(1), None], [np.zeros(2)] * 3)
    with pytest.raises(RuntimeError, match="bind_data and bind_solution come before solve"):
        qp.solve()  # data bound, no solution arrays yet
    with pytest.raises(RuntimeError, match="bind_data and bind_solution come before solve"):
        HpipmOcpQp([2, 2], [1, 0], [0, 0], [0, 0], [0, 0]).solve()
    no_data = HpipmOcpQp([2, 2], [1, 0], [0, 0], [0, 0], [0, 0])
    no_data.bind_solution([np.zeros(1), np.zeros(0)], [np.zeros(2), np.zeros(2)])
    with pytest.raises(RuntimeError, match="bind_data and bind_solution come before solve"):
        no_data.solve()  # solution arrays, no data
    with pytest.raises(ConfigError, match=r"HPIPM field 'idxbu' of stage 1 must be int32 indices in 0\.\.0, "
                                          r"got \[1\]"):
        qp.bind_data({**good, "idxbu": [np.zeros(1, dtype=np.int32), np.ones(1, dtype=np.int32), None]})
    with pytest.raises(ConfigError, match=r"HPIPM's stage data must be contiguous float64 \(indices int32\) arrays"):
        qp.bind_data({**good, "A": [np.zeros(8)[::2], np.zeros(4)]})  # float64, not contiguous
    with pytest.raises(ConfigError, match=r"HPIPM's stage data must be contiguous float64 \(indices int32\) arrays"):
        qp.bind_data({**good, "b": [np.zeros(2, dtype=np.float32), np.zeros(2)]})
    want = r"HPIPM's stage sizes need N\+1 entries each, N >= 1"
    with pytest.raises(ConfigError, match=want):
        HpipmOcpQp([2], [0], [0], [0], [0])  # N = 0
    with pytest.raises(ConfigError, match=want):
        HpipmOcpQp([2, 2, 2], [1, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0])
    for k, name in enumerate(("nx", "nu", "nbx", "nbu", "ng")):
        sizes = [[2, 2], [1, 0], [0, 0], [0, 0], [0, 0]]
        sizes[k] = [sizes[k][0], 1.5]
        with pytest.raises(ConfigError, match=rf"HPIPM's {name} must be whole numbers >= 0, got \[\d, 1\.5\]"):
            HpipmOcpQp(*sizes)
    with pytest.raises(ConfigError, match=r"unknown HPIPM option\(s\) \['tol'\]; expected some of \[.*'mode'.*\]"):
        HpipmOcpQp([2, 2], [1, 0], [0, 0], [0, 0], [0, 0], {"tol": 1e-6})
    one = HpipmOcpQp([2, 2], [1, 0], [0, 0], [0, 0], [0, 0])  # N = 1 is a problem; no bounds: no index fields
    one.bind_data({"A": [np.eye(2).ravel()], "B": [np.ones(2)], "b": [np.zeros(2)], "Q": [np.eye(2).ravel()] * 2,
                   "S": [np.zeros(2), None], "R": [np.ones(1), None], "q": [np.zeros(2), np.ones(2)],
                   "r": [np.zeros(1), None]})
    u, x = [np.zeros(1), np.zeros(0)], [np.zeros(2), np.zeros(2)]
    one.bind_solution(u, x)
    # min ½|x0|² + ½u² + ½|x1|² + 1ᵀx1 with x1 = x0 + u·1, x0 free: u = -1/2, x0 = -1/4, x1 = -3/4
    assert one.solve()[0] == 0
    assert np.allclose(u[0], -0.5) and np.allclose(x[0], -0.25) and np.allclose(x[1], -0.75)
