"""GP-MPC: the GP's posterior mean in CasADi equals the torch model; NMPC on it learns a swing-up."""

import numpy as np
import pytest
import torch

from controlkit.controllers.mpc import NMPC, NMPCConfig, OCPConfig
from controlkit.controllers.registry import load_controller
from controlkit.core import ConfigError, DiscretizationSpec
from controlkit.data.features import DeltaTarget, NextStateTarget, VelocityTarget
from controlkit.models import GPConfig, GPDynamicsModel, GPLinearization, KernelConfig, PhysicsPrior, gp_mean_function
from controlkit.scenarios import build


@pytest.fixture(scope="module")
def data():
    b = build("mcpilco-cartpole/swing-up")
    F = b.plant.discretize(DiscretizationSpec(dt=0.05, scheme="rk4", substeps=2))
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(80, 4)), rng.uniform(-10, 10, (80, 1))
    Xn = np.stack([np.asarray(F(x, u)).ravel() for x, u in zip(X, U)])
    return b, X, U, Xn


CASES = [("se", "delta", False, {}), ("se", "delta", True, {}), ("poly", "velocity", False, {}),
         ("se+poly", "velocity", True, {}),
         ("se+poly", "next", False, {"symmetry": "odd"}), ("se", "next", True, {}),
         ("se", "velocity", False, {"drop": ("p",)})]


def _fitted(data, kind, target, prior, extra):
    b, X, U, Xn = data
    st = b.plant.states
    T = {"delta": DeltaTarget(st), "velocity": VelocityTarget(st, 0.05), "next": NextStateTarget(st)}[target]
    cfg = GPConfig(kernel=KernelConfig(kind=kind), max_iters=15, **({"symmetry": "odd"} if "symmetry" in extra else {}))
    m = GPDynamicsModel(st, 1, T, cfg, drop_inputs=extra.get("drop", ()),
                        prior=PhysicsPrior(b.plant, DiscretizationSpec(dt=0.05, scheme="rk4")) if prior else None)
    m.fit(X, U, Xn)
    return m


@pytest.mark.parametrize(("kind", "target", "prior", "extra"), CASES)
def test_casadi_gp_mean_equals_the_torch_prediction(data, kind, target, prior, extra):
    m = _fitted(data, kind, target, prior, extra)
    f = gp_mean_function(m)
    rng = np.random.default_rng(1)
    Xt, Ut = rng.normal(size=(25, 4)), rng.uniform(-10, 10, (25, 1))
    want = m.predict(torch.as_tensor(Xt), torch.as_tensor(Ut))[0].numpy()
    got = np.asarray(f.map(25)(Xt.T, Ut.T)).T
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    # its Jacobian (what IPOPT uses) against torch autograd through the GP
    x0 = torch.as_tensor(Xt[:1]).requires_grad_(True)
    u0 = torch.as_tensor(Ut[:1])
    J_t = torch.autograd.functional.jacobian(lambda x: m.predict(x, u0)[0][0], x0)[:, 0, :].numpy()
    J_c = np.asarray(f.jacobian()(Xt[0], Ut[0], np.zeros(4))[0])
    np.testing.assert_allclose(J_c, J_t, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize(("kind", "target", "prior", "extra"), CASES)
def test_the_batched_casadi_mean_and_the_numpy_linearisation_equal_the_one_point_function(data, kind, target,
                                                                                            prior, extra):
    """``points = P`` evaluates P columns at once; `GPLinearization` gives the same values and the
    Jacobians CasADi differentiates out of the one-point function."""
    m = _fitted(data, kind, target, prior, extra)
    f1, f25 = gp_mean_function(m), gp_mean_function(m, points=25)
    rng = np.random.default_rng(2)
    Xt, Ut = rng.normal(size=(25, 4)), rng.uniform(-10, 10, (25, 1))
    one = np.stack([np.asarray(f1(x, u)).ravel() for x, u in zip(Xt, Ut)])
    np.testing.assert_allclose(np.asarray(f25(Xt.T, Ut.T)).T, one, rtol=1e-12, atol=1e-12)
    F, Fx, Fu = GPLinearization(m)(Xt, Ut)
    np.testing.assert_allclose(F, one, rtol=1e-10, atol=1e-10)
    import casadi as ca

    x, u = ca.MX.sym("x", 4), ca.MX.sym("u", 1)
    jac = ca.Function("j", [x, u], [ca.jacobian(f1(x, u), x), ca.jacobian(f1(x, u), u)])
    for p in range(25):
        jx, ju = jac(Xt[p], Ut[p])
        np.testing.assert_allclose(Fx[p], np.asarray(jx), rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(Fu[p], np.asarray(ju), rtol=1e-8, atol=1e-9)
    with pytest.raises(ValueError, match=r"expected X \(P, 4\) and U \(P, 1\)"):
        GPLinearization(m)(Xt, Ut[:3])


def test_the_casadi_mean_is_named_as_documented_and_refuses_what_it_cannot_build(data):
    b, X, U, Xn = data
    st = b.plant.states
    m = GPDynamicsModel(st, 1, DeltaTarget(st), GPConfig(kernel=KernelConfig(kind="se"), max_iters=5))
    for build_from in (gp_mean_function, GPLinearization):
        with pytest.raises(RuntimeError, match=r"^the model is not fitted; call fit\(X, U, X_next\) first$"):
            build_from(m)
    m.fit(X, U, Xn)
    f = gp_mean_function(m)
    assert (f.name(), f.name_in(), f.name_out()) == ("gp_mean", ["x", "u"], ["x_next"])
    for bad in (0, -2, 1.5):
        with pytest.raises(ConfigError, match="^points"):
            gp_mean_function(m, points=bad)
    np.testing.assert_allclose(np.asarray(f(x=X[0], u=U[0])["x_next"]).ravel(), np.asarray(f(X[0], U[0])).ravel())

    class OwnTarget:  # a target form gp_mean_function does not know
        pass

    m.target = OwnTarget()
    with pytest.raises(TypeError, match="^no CasADi form for the target OwnTarget$"):
        gp_mean_function(m)
    with pytest.raises(TypeError, match="^no linearisation for the target OwnTarget$"):
        GPLinearization(m)
    m.prior = PhysicsPrior(b.plant, DiscretizationSpec(dt=0.05, scheme="rk4"))  # the prior's target path
    for build_from, what in ((gp_mean_function, "CasADi form"), (GPLinearization, "linearisation")):
        with pytest.raises(TypeError, match=f"^no {what} for the target OwnTarget$"):
            build_from(m)


def test_nmpc_on_an_explicit_model_equals_the_plant_nmpc(data):
    b = data[0]
    task = build("mcpilco-cartpole/balance").task
    cfg = NMPCConfig(solver="ipopt", ocp=OCPConfig(horizon=10))
    F = b.plant.discretize(DiscretizationSpec(dt=task.dt, scheme="rk4"))
    x = np.array([0.05, 0.0, np.pi + 0.1, 0.0])
    np.testing.assert_allclose(NMPC(b.plant, task, cfg, model=F)(0.0, x), NMPC(b.plant, task, cfg)(0.0, x),
                               rtol=1e-10, atol=1e-12)
    import casadi as ca

    xs = ca.SX.sym("x", 4)
    with pytest.raises(Exception, match="must map"):
        NMPC(b.plant, task, cfg, model=ca.Function("e", [xs], [ca.sumsqr(xs)]))


def test_gp_mpc_kind_learns_through_the_loop_and_saves_the_gp(tmp_path):
    bal = build("mcpilco-cartpole/balance")
    factory = load_controller("gp-mpc").build({"horizon": 6, "iterations": 1, "episode_steps": 10,
                                                "gp_drop_inputs": ["p"], "nmpc": {"solver": "ipopt", "max_iter": 20}})
    assert factory.check(bal.plant, bal.sim, bal.task) is None
    learner = factory(bal.plant, bal.sim, bal.task, np.random.default_rng(0))
    c, rep = learner.fit(bal.sim, bal.task, rng=np.random.default_rng(0), run_dir=tmp_path)
    assert [t["plant_steps"] for t in rep.trials] == [10, 20]
    assert (tmp_path / "iter_001" / "model" / "config.json").is_file()
    x = bal.task.initial_state.mean + np.array([0.0, 0.0, 0.1, 0.0])
    u = c(0.0, x)
    assert u.shape == (1,) and np.isfinite(u).all() and c.step_info["iterations"] >= 1 and abs(u[0]) > 0
    # the NLP predicts with the trained GP's mean (torch and CasADi agree), not with the nominal plant
    gp = rep.extra["model"]
    g = np.random.default_rng(1)
    Xq = bal.task.initial_state.mean + g.normal(scale=[0.2, 0.5, 0.2, 0.5], size=(20, 4))
    Uq = g.uniform(-5, 5, (20, 1))
    in_nlp = np.stack([np.asarray(c.ocp.F(x, u)).ravel() for x, u in zip(Xq, Uq)])
    mean_fn = gp_mean_function(gp)
    np.testing.assert_allclose(in_nlp, np.stack([np.asarray(mean_fn(x, u)).ravel() for x, u in zip(Xq, Uq)]),
                               rtol=1e-10, atol=1e-12)
    with torch.no_grad():
        mu, _ = gp.predict(torch.as_tensor(Xq), torch.as_tensor(Uq))
    # torch's prediction is another formula of the same mean: its rounding, amplified by the 20-point
    # kernel matrix's conditioning, reached 1.3e-7 when other tests ran first in the process; the
    # plant differs from it by over 1e-3 (below)
    np.testing.assert_allclose(in_nlp, mu.numpy(), rtol=1e-6, atol=1e-6)
    nominal = bal.plant.discretize(DiscretizationSpec(dt=bal.task.dt, scheme="rk4"))
    plant_next = np.stack([np.asarray(nominal(x, u)).ravel() for x, u in zip(Xq, Uq)])
    assert np.abs(in_nlp - plant_next).max() > 1e-3  # 20 transitions of data: a GP, not the plant
    # resumed: the stored run is complete, the same GP comes back
    c2, rep2 = learner.fit(bal.sim, bal.task, rng=np.random.default_rng(0), run_dir=tmp_path)
    np.testing.assert_allclose(c2(0.0, x), u, rtol=1e-9, atol=1e-12)


def test_gp_mpc_real_time_iteration_is_the_same_with_the_numpy_or_the_casadi_linearisation():
    """``gp_linearize``: the GP mean's Jacobians from NumPy or from CasADi's expanded graph, the same
    controller (to the QP solver's accuracy) over a closed loop."""
    b = build("mcpilco-cartpole/swing-up")
    base = {"horizon": 15, "iterations": 0, "gp_drop_inputs": ["p"]}
    learner = load_controller("gp-mpc").build(base)(b.plant, b.sim, b.task, np.random.default_rng(0))
    _, rep = learner.fit(b.sim, b.task, rng=np.random.default_rng(0))
    gp = rep.extra["model"]
    other = load_controller("gp-mpc").build({**base, "gp_linearize": "casadi"})(b.plant, b.sim, b.task,
                                                                                   np.random.default_rng(0))
    fast, ref = learner.controller(gp, b.task, 0, b.plant), other.controller(gp, b.task, 0, b.plant)
    assert fast.ocp.linearize is not None and ref.ocp.linearize is None
    x = b.task.initial_state.mean.copy()
    for k in range(15):
        u = fast(k * b.task.dt, x)
        np.testing.assert_allclose(u, ref(k * b.task.dt, x), atol=1e-6)
        x = np.asarray(b.plant.discretize(DiscretizationSpec(dt=b.task.dt, scheme="rk4"))(x, u)).ravel()
    assert np.abs(x - b.task.initial_state.mean).max() > 0.05  # (the loop moved)
    with pytest.raises(Exception, match="gp_linearize must be 'numpy' or 'casadi'"):
        load_controller("gp-mpc").build({**base, "gp_linearize": "torch"})(b.plant, b.sim, b.task,
                                                                           np.random.default_rng(0))


def test_casadi_gp_mean_with_delta_states_equals_the_torch_prediction():
    """The Ball Balancer's mixed target (speed integration + Δx for the plate angles) in CasADi."""
    import plants

    p = plants.make_plant("ball-balancer")
    rng = np.random.default_rng(0)
    X, U = 0.1 * rng.normal(size=(60, 10)), rng.uniform(-5, 5, (60, 2))
    Xn = X + 0.01 * rng.normal(size=X.shape)
    T = VelocityTarget(p.states, 0.02, delta=("plate_a", "plate_b"))
    m = GPDynamicsModel(p.states, 2, T, GPConfig(kernel=KernelConfig(kind="se+poly", degree=1), max_iters=10))
    m.fit(X, U, Xn)
    f = gp_mean_function(m)
    Xt, Ut = 0.1 * rng.normal(size=(15, 10)), rng.uniform(-5, 5, (15, 2))
    want = m.predict(torch.as_tensor(Xt), torch.as_tensor(Ut))[0].numpy()
    np.testing.assert_allclose(np.asarray(f.map(15)(Xt.T, Ut.T)).T, want, rtol=1e-10, atol=1e-10)


def test_gp_mpc_learns_the_change_of_states_without_a_velocity():
    from controlkit.controllers.registry import load_controller

    b = build("ball-balancer/stabilize-50hz")
    learner = load_controller("gp-mpc").build({})(b.plant, b.sim, b.task, np.random.default_rng(0))
    assert learner._new_model(b.sim, 0).target.delta == ("plate_a", "plate_b")
    cart = build("mcpilco-cartpole/swing-up")
    assert learner._new_model(cart.sim, 0).target.delta == ()  # every state paired: speed integration alone


def test_gp_mpc_learns_the_change_of_states_without_a_velocity_and_its_casadi_mean_agrees():
    """The Ball Balancer's hidden plate angles have no velocity: the GP learns their change (speed
    integration for the rest), and the CasADi mean used by the NMPC equals the torch prediction."""
    import torch

    from controlkit.controllers.registry import load_controller
    from controlkit.models.gp_casadi import gp_mean_function

    b = build("ball-balancer/stabilize-50hz")
    learner = load_controller("gp-mpc").build({})(b.plant, b.sim, b.task, np.random.default_rng(0))
    model = learner._new_model(b.sim, 0)
    assert model.target.delta == ("plate_a", "plate_b")
    rng = np.random.default_rng(1)
    X = rng.normal(0, 0.05, (40, b.sim.nx))
    U = rng.uniform(-1, 1, (40, b.sim.nu))
    Xn = X + 0.01 * rng.normal(size=X.shape)
    model.fit(X, U, Xn)
    F = gp_mean_function(model)
    x, u = X[:3], U[:3]
    # noise targets collapse some outputs' lengthscales: those take the difference form |a - b|²
    # in the torch cross-kernel (the expansion would cancel), and must in CasADi too
    assert model.posterior.fast.direct
    # at training points and beside them: plate_b moved by 1e-8..1e-6 rad puts the collapsed
    # outputs' scaled distances near 1, where the kernel is neither 1 nor 0
    near = np.repeat(x, 3, axis=0)
    near[:, 9] += np.tile([1e-8, 1e-7, 1e-6], 3)
    x, u = np.concatenate([x, near]), np.concatenate([u, np.repeat(u, 3, axis=0)])
    want = model.predict(torch.as_tensor(x), torch.as_tensor(u))[0].numpy()
    got = np.stack([np.asarray(F(x[i], u[i])).ravel() for i in range(len(x))])
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-10)
    x0 = torch.as_tensor(x[:1]).requires_grad_(True)
    J_t = torch.autograd.functional.jacobian(lambda z: model.predict(z, torch.as_tensor(u[:1]))[0][0], x0)[:, 0, :]
    J_c = np.asarray(F.jacobian()(x[0], u[0], np.zeros(b.sim.nx))[0])
    np.testing.assert_allclose(J_c, J_t.numpy(), rtol=1e-6, atol=1e-8)
    # the NumPy linearisation of the real-time iteration takes the same difference form
    import casadi as ca

    V, Fx, Fu = GPLinearization(model)(x, u)
    np.testing.assert_allclose(V, got, rtol=1e-10, atol=1e-12)
    xs, us = ca.MX.sym("x", b.sim.nx), ca.MX.sym("u", b.sim.nu)
    jac = ca.Function("j", [xs, us], [ca.jacobian(F(xs, us), xs), ca.jacobian(F(xs, us), us)])
    for p in range(len(x)):
        jx, ju = jac(x[p], u[p])
        np.testing.assert_allclose(Fx[p], np.asarray(jx), rtol=1e-8, atol=1e-9)
        np.testing.assert_allclose(Fu[p], np.asarray(ju), rtol=1e-8, atol=1e-9)
