"""NMPC: equals LQR where it must, warm starts, failures and fallbacks, a closed-loop swing-up."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import plants
from controlkit.controllers import LQR
from controlkit.controllers.mpc import NMPC, OCP, NMPCConfig, OCPConfig
from controlkit.core import ConfigError, Constraints, DiscretizationSpec, FixedState, QuadraticCost, SolverError, Task
from controlkit.metrics import evaluate
from controlkit.rollout import rollout
from controlkit.scenarios import build
from controlkit.sim import Simulator
from controlkit.testing import DoubleIntegrator


def _di_task(dt=0.1, u_max=100.0, x_box=None):
    c = Constraints(u_low=-np.full(1, u_max), u_high=np.full(1, u_max),
                    **({} if x_box is None else {"x_low": -np.asarray(x_box), "x_high": np.asarray(x_box)}))
    return Task(name="di", dt=dt, duration=2.0, initial_state=FixedState([1.0, 0.0]),
                cost=QuadraticCost(np.diag([1.0, 0.1]), np.eye(1) * 0.01), constraints=c)


@pytest.mark.parametrize("solver", ["ipopt", "sqp", "rti", "gn-rti"])
def test_long_horizon_nmpc_with_inactive_constraints_is_lqr(solver):
    plant, task = DoubleIntegrator(), _di_task()
    c = NMPC(plant, task, NMPCConfig(solver=solver, tol=1e-10, ocp=OCPConfig(horizon=150)))
    lqr = LQR.from_plant(plant, np.zeros(2), np.zeros(1), np.diag([1.0, 0.1]), np.eye(1) * 0.01,
                         DiscretizationSpec(dt=0.1), clip=False)
    for x in (np.array([0.3, -0.2]), np.array([-0.05, 0.4])):
        c.reset()
        # RK4 is exact on the double integrator, so the two problems are the same: u0 = -K x
        np.testing.assert_allclose(c(0.0, x), lqr(0.0, x), rtol=1e-5, atol=1e-7)
        assert not c.step_info["failed"] and c.step_info["solve_s"] > 0


@pytest.mark.parametrize(("field", "bad", "rule"), [
    ("horizon", 0, "an integer >= 1"), ("substeps", 0, "an integer >= 1"),
    ("terminal_weight", -1.0, "a finite number >= 0"), ("slack_l1", 0.0, "a finite number > 0"),
    ("slack_l2", 0.0, "a finite number > 0")])
def test_ocp_settings_out_of_range_are_refused_by_name(field, bad, rule):
    with pytest.raises(ConfigError, match=rf"^{field} must be {rule}, got {bad}$"):
        OCPConfig(**{field: bad})
    OCPConfig(**{field: {"horizon": 1, "substeps": 1}.get(field, 0.0 if field == "terminal_weight" else 1e-9)})


def test_the_ocp_of_a_two_input_plant_has_two_inputs_per_stage_and_their_cost():
    b = build("ball-balancer/stabilize-50hz")  # 10 states, 2 motor voltages, 8 softly bounded states
    ocp = OCP(b.plant, b.task, OCPConfig(horizon=3))
    assert ocp.iu.shape == (3, 2) and ocp.ix.shape == (4, 10) and ocp.nw == 4 * 10 + 3 * 2 + 4 * ocp.ns
    x, u = np.zeros(10), np.array([0.0, 1.5])
    np.testing.assert_allclose(float(ocp.stage(x, u)), float(b.task.cost.numpy(x[None], u[None])[0]), rtol=1e-12)


def test_the_ocp_refuses_a_task_without_a_cost_or_with_a_time_varying_one():
    from controlkit.core.costs import SaturatingTrackingCost

    plant, task = DoubleIntegrator(), _di_task()
    with pytest.raises(ConfigError, match=r"task 'di' has no cost; the NMPC minimises task.cost"):
        OCP(plant, dataclasses.replace(task, cost=None))
    tracking = SaturatingTrackingCost(2, 1, lengthscales=[1.0, 1.0], reference=np.zeros((task.n_steps + 1, 2)))
    with pytest.raises(ConfigError, match=r"task 'di' has a time-varying cost; this NMPC takes regulation tasks"):
        OCP(plant, dataclasses.replace(task, cost=tracking))


def test_the_ocp_predicts_with_its_scheme_and_substeps_and_takes_its_bounds_from_the_task_or_the_plant():
    import casadi as ca

    plant, task = DoubleIntegrator(), _di_task(u_max=3.0)
    x, u, dt = np.array([0.4, -1.0]), np.array([2.0]), 0.1
    F = OCP(plant, task, OCPConfig(horizon=5, scheme="euler", substeps=2)).F
    # two Euler half steps of p'' = u: p + v dt + u dt²/4, v + u dt (RK4 would give u dt²/2)
    np.testing.assert_allclose(np.asarray(F(x, u)).ravel(), [0.4 - 0.1 + 2.0 * dt**2 / 4, -1.0 + 2.0 * dt], rtol=1e-12)
    ocp = OCP(plant, task, OCPConfig(horizon=5))
    np.testing.assert_array_equal(ocp.u_low, [-3.0])
    np.testing.assert_array_equal(ocp.u_high, [3.0])  # the task's input limits
    free = dataclasses.replace(task, constraints=Constraints())
    np.testing.assert_array_equal(OCP(plant, free, OCPConfig(horizon=5)).u_low, plant.inputs.low)  # the plant's
    np.testing.assert_array_equal(OCP(plant, free, OCPConfig(horizon=5)).u_high, plant.inputs.high)
    # a state bounded on one side only is softly bounded all the same; an unbounded one is not
    one_sided = dataclasses.replace(task, constraints=Constraints(x_low=np.array([-np.inf, -np.inf]),
                                                                  x_high=np.array([1.0, np.inf])))
    soft = OCP(plant, one_sided, OCPConfig(horizon=5))
    np.testing.assert_array_equal(soft.soft, [0])
    assert soft.ns == 1 and soft.x_high.tolist() == [1.0]
    # the softened rows, x_k + s_k >= x_low and x_k - s_k <= x_high, at every stage and at the end
    w = np.random.default_rng(1).normal(size=soft.nw)
    g = np.asarray(soft.g_of(w, np.zeros(2), np.zeros((2, 5)))).ravel()
    N, blk = soft.N, 2 + 2 * soft.ns
    rows = [g[2 + k * blk + 2:2 + (k + 1) * blk] for k in range(N)] + [g[2 + N * blk:]]
    for k, r in enumerate(rows):
        xk, sk = w[soft.ix[k]][soft.soft], w[soft.is_[k]]
        np.testing.assert_allclose(r, np.concatenate([xk + sk, xk - sk]), rtol=1e-14, err_msg=f"stage {k}")
    assert soft.lbg[-2] == -np.inf and soft.ubg[-2] == np.inf and soft.ubg[-1] == 1.0
    xs, us = ca.SX.sym("x", 3), ca.SX.sym("u", 1)
    wrong = ca.Function("wrong", [xs, us], [xs])  # three states for a two-state plant
    with pytest.raises(ConfigError, match=r"model wrong must map \(x \(2\), u \(1\)\) to x_next \(2\)"):
        OCP(plant, task, model=wrong)


def test_reset_clears_the_warm_start_and_the_plan_is_shifted():
    plant, task = DoubleIntegrator(), _di_task()
    c = NMPC(plant, task, NMPCConfig(solver="ipopt", ocp=OCPConfig(horizon=20)))
    assert c.plan is None
    c(0.0, np.array([1.0, 0.0]))
    X, U = c.plan
    assert X.shape == (21, 2) and U.shape == (20, 1)
    shifted = c.ocp.shift(c._w)
    np.testing.assert_array_equal(shifted[c.ocp.ix[0]], X[1])
    np.testing.assert_array_equal(shifted[c.ocp.iu[:-1].ravel()], U[1:].ravel())
    # on any plan: every stage moved one on, the last input repeated, the last state propagated by
    # the plant (the double integrator's exact step, RK4 being exact on it)
    w = np.random.default_rng(0).normal(size=c._w.shape)
    s = c.ocp.shift(w)
    Xw, Uw = w[c.ocp.ix], w[c.ocp.iu]
    np.testing.assert_array_equal(s[c.ocp.ix[:-1]], Xw[1:])
    np.testing.assert_array_equal(s[c.ocp.iu[:-1]], Uw[1:])
    np.testing.assert_array_equal(s[c.ocp.iu[-1]], Uw[-1])
    (p, v), (u,), dt = Xw[-1], Uw[-1], 0.1
    np.testing.assert_allclose(s[c.ocp.ix[-1]], [p + v * dt + 0.5 * u * dt**2, v + u * dt], rtol=1e-12)
    c.reset(seed=3)
    assert c.plan is None


def test_a_failed_solve_is_reported_and_falls_back_to_the_previous_plan():
    plant = plants.MCPilcoCartPole()
    task = plants.mcpilco_cartpole.swing_up_task()
    good = NMPC(plant, task, NMPCConfig(solver="ipopt", ocp=OCPConfig(horizon=30)))
    bad = NMPC(plant, task, NMPCConfig(solver="ipopt", max_iter=1, ocp=OCPConfig(horizon=30)))
    x = np.array([0.0, 0.0, 0.3, 0.0])  # (hanging exactly at rest with a zero guess is a stationary point)
    assert np.all(bad(0.0, x) == 0.0) and bad.step_info["failed"]  # no plan yet: the box centre
    assert "Maximum_Iterations" in bad.step_info["status"]
    good(0.0, x)
    X, U = good.plan
    bad._w, bad._lam_x, bad._lam_g = good._w, good._lam_x, good._lam_g
    u = bad(0.05, X[1])
    assert bad.step_info["failed"] and u == pytest.approx(U[1])
    strict = NMPC(plant, task, NMPCConfig(solver="ipopt", max_iter=1, raise_on_fail=True, ocp=OCPConfig(horizon=30)))
    with pytest.raises(SolverError, match="failed"):
        strict(0.0, x)


def test_soft_state_bounds_have_slacks_and_hold_when_feasible():
    plant, task = DoubleIntegrator(), _di_task(x_box=[1.2, 0.3])
    ocp = OCP(plant, task, OCPConfig(horizon=30))
    assert ocp.ns == 2 and ocp.is_.shape == (31, 2)
    c = NMPC(plant, task, NMPCConfig(solver="ipopt", ocp=OCPConfig(horizon=30)))
    tr = rollout(Simulator(plant, 0.1), c, task)
    assert np.abs(tr.x[:, 1]).max() <= 0.3 + 1e-3  # the speed limit holds (soft, 1e-3 tolerance)
    free = rollout(Simulator(plant, 0.1), NMPC(plant, _di_task(), NMPCConfig(ocp=OCPConfig(horizon=30))), _di_task())
    assert np.abs(free.x[:, 1]).max() > 0.35  # ...and is active


@pytest.mark.parametrize(("solver", "seeds"), [("rti", (1, 2)), ("ipopt", (0, 2))])
def test_nmpc_swings_up_the_mcpilco_cartpole(solver, seeds):
    # a regression check on seeds that swing up; the rates over more seeds are measured in
    # benchmarks/mpc_cartpole.py (not every seed swings up within 5 s with N = 50)
    b = build("mcpilco-cartpole/swing-up")
    task = dataclasses.replace(b.task, duration=5.0)
    c = NMPC(b.plant, task, NMPCConfig(solver=solver, ocp=OCPConfig(horizon=50)))
    for seed in seeds:
        tr = rollout(b.sim, c, task, rng=np.random.default_rng(seed), seed=seed)
        assert evaluate(tr, task, ["success"])["success"] == 1.0, (solver, seed)
        assert tr.info["iterations"].shape == (task.n_steps,) and tr.info["failed"].dtype == bool


def test_ipopt_resumes_from_its_unconverged_cold_start_iterate():
    X_UP = np.array([0.0, 0.0, np.pi, 0.0])
    task = Task(name="ls-swing", dt=0.05, duration=5.0, initial_state=FixedState([0.0, 0.0, 0.01, 0.0]),
                cost=QuadraticCost(np.diag([10.0, 0.1, 10.0, 0.1]), np.diag([0.01]), x_ref=X_UP), target=X_UP,
                constraints=Constraints(u_low=np.array([-10.0]), u_high=np.array([10.0])))
    c = NMPC(plants.MCPilcoCartPole(), task, NMPCConfig(solver="ipopt", max_iter=60, ocp=OCPConfig(horizon=50)))
    x = np.array([0.0, 0.0, 0.01, 0.0])
    failed = []
    for _ in range(5):  # the same state: each call continues where the capped one stopped
        c(0.0, x)
        failed.append(c.step_info["failed"])
    assert failed[0] and not failed[-1]
    c.reset()
    c(0.0, x)
    assert c.step_info["failed"]  # reset forgets the iterate: a cold start again


def test_compiled_nlp_cache_keys_and_a_missing_compiler(monkeypatch, tmp_path):
    """The cache key names the problem (horizon, options, compiler); without a compiler compile=True says so.

    Nothing is compiled here (the default suite never compiles); `test_compiled_nmpc_equals_the_virtual_machine`
    (slow) compiles."""
    from controlkit.controllers.mpc import codegen

    task = plants.mcpilco_cartpole.swing_up_task()
    plant = plants.MCPilcoCartPole()

    def nlp(n):
        o = NMPC(plant, task, NMPCConfig(solver="rti", ocp=OCPConfig(horizon=n))).ocp
        return {"x": o.w, "p": o.p, "f": o.J, "g": o.g}

    a, b = nlp(4), nlp(5)
    k = codegen.problem_key(a, "ipopt", {"x": 1}, "cc")
    assert k == codegen.problem_key(nlp(4), "ipopt", {"x": 1}, "cc")
    keys = {k, codegen.problem_key(b, "ipopt", {"x": 1}, "cc"), codegen.problem_key(a, "ipopt", {"x": 2}, "cc"),
            codegen.problem_key(a, "sqpmethod", {"x": 1}, "cc"), codegen.problem_key(a, "ipopt", {"x": 1}, "gcc")}
    assert len(keys) == 5
    monkeypatch.setenv("CONTROLKIT_CACHE", str(tmp_path))
    assert codegen.cache_dir() == tmp_path / "nlp"
    monkeypatch.setattr(codegen, "c_compiler", lambda: None)
    with pytest.raises(ConfigError, match="C compiler"):
        NMPC(plant, task, NMPCConfig(solver="ipopt", compile=True, ocp=OCPConfig(horizon=4)))
    with pytest.raises(ConfigError, match="compile"):
        NMPCConfig(compile="yes")
    assert not (tmp_path / "nlp").exists()


@pytest.mark.slow
def test_compiled_nmpc_equals_the_virtual_machine(monkeypatch, tmp_path):
    """Compiled NLP functions give the same closed loop as CasADi's virtual machine; a second build loads
    the cached library instead of compiling."""
    import time

    monkeypatch.setenv("CONTROLKIT_CACHE", str(tmp_path))
    task = dataclasses.replace(plants.mcpilco_cartpole.swing_up_task(), duration=1.0)
    plant = plants.MCPilcoCartPole()
    sim = Simulator(plant, DiscretizationSpec(dt=task.dt, scheme="rk4", substeps=4))
    for solver in ("ipopt", "rti", "gn-rti"):
        cfg = NMPCConfig(solver=solver, ocp=OCPConfig(horizon=6))
        comp = NMPC(plant, task, dataclasses.replace(cfg, compile=True))
        assert comp.library and Path(comp.library).parent == tmp_path / "nlp"
        t0 = time.perf_counter()
        again = NMPC(plant, task, dataclasses.replace(cfg, compile=True))
        assert time.perf_counter() - t0 < 1.0 and again.library == comp.library
        a = rollout(sim, comp, task, rng=np.random.default_rng(0))
        b = rollout(sim, NMPC(plant, task, cfg), task, rng=np.random.default_rng(0))
        np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-12)
        assert a.info["iterations"].tolist() == b.info["iterations"].tolist()


def test_rti_with_a_convexification_margin_keeps_the_swing_up():
    """Eigenvalues clipped to 0 leave qrqp a semi-definite QP: on this seed RTI then fails 84 steps and
    loses the swing-up; with a margin of 1e-3 it swings up with no failed step."""
    b = build("mcpilco-cartpole/swing-up")
    task = dataclasses.replace(b.task, duration=5.0)
    cfg = NMPCConfig(solver="rti", ocp=OCPConfig(horizon=50))
    bare = rollout(b.sim, NMPC(b.plant, task, dataclasses.replace(cfg, convexify_margin=0.0)), task,
                   rng=np.random.default_rng(5))
    tr = rollout(b.sim, NMPC(b.plant, task, dataclasses.replace(cfg, convexify_margin=1e-3)), task,
                 rng=np.random.default_rng(5))
    assert bare.info["failed"].sum() > 20 and not task.success(bare)
    assert tr.info["failed"].sum() == 0 and task.success(tr)


def test_nested_solver_options_change_only_their_keys():
    from controlkit.controllers.mpc.nmpc import NMPCConfig, _merge, _solver_options

    cfg = NMPCConfig(solver="ipopt", max_iter=7, solver_options={"ipopt": {"hessian_approximation": "limited-memory"},
                                                                 "print_time": True})
    _, base = _solver_options(cfg)
    opts = _merge(base, cfg.solver_options)
    assert opts["ipopt"]["hessian_approximation"] == "limited-memory"
    assert opts["ipopt"]["max_iter"] == 7 and opts["ipopt"]["print_level"] == 0  # kept, not replaced
    assert opts["print_time"] is True and base["print_time"] is False  # the defaults are not mutated


@pytest.mark.parametrize("solver", ["ipopt", "gn-rti"])
def test_an_identical_problem_reuses_the_built_solver_and_closes_the_same_loop(solver):
    from controlkit.controllers.mpc import nmpc as nmpc_module

    b = build("mcpilco-cartpole/swing-up")
    task = dataclasses.replace(b.task, duration=1.0)
    cfg = NMPCConfig(solver=solver, ocp=OCPConfig(horizon=30))
    nmpc_module._BUILT.clear()
    first = NMPC(b.plant, task, cfg)
    built = first.rti if solver == "gn-rti" else first.solver
    ref = rollout(b.sim, first, task, rng=np.random.default_rng(5), seed=5)
    rollout(b.sim, first, task, rng=np.random.default_rng(6), seed=6)  # the solver has run another episode
    again = NMPC(plants.MCPilcoCartPole(), task, cfg)  # another plant object, the same problem
    assert (again.rti if solver == "gn-rti" else again.solver) is built
    tr = rollout(b.sim, again, task, rng=np.random.default_rng(5), seed=5)
    np.testing.assert_array_equal(tr.x, ref.x)  # bit for bit: no state is carried in the shared solver
    np.testing.assert_array_equal(tr.u, ref.u)
    lim = dataclasses.replace(task.constraints, u_low=task.constraints.u_low / 2, u_high=task.constraints.u_high / 2)
    changed = [NMPC(plants.MCPilcoCartPole.from_variant(None, pole_mass=0.75), task, cfg),  # the dynamics
               NMPC(b.plant, dataclasses.replace(task, constraints=lim), cfg),  # a bound
               NMPC(b.plant, task, dataclasses.replace(cfg, tol=1e-5, hessian_floor=2e-2))]  # a setting
    for c in changed:
        assert (c.rti if solver == "gn-rti" else c.solver) is not built
