"""Plant physics against independent truths: equilibria, energy, finite differences, LQR."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import plants
from controlkit.controllers import LQR
from controlkit.core import DiscretizationSpec, FixedState, ShapeError, Task
from controlkit.rollout import rollout
from controlkit.sim import Simulator

ALL = [plants.MCPilcoCartPole(), plants.Qube(), plants.BallBalancer(), plants.BallBalancer(simplified=True),
       plants.QuanserCartPole.from_variant("short"), plants.QuanserCartPole.from_variant("long")]
IDS = ["mcpilco", "qube", "bb", "bb-simple", "qcp-short", "qcp-long"]


def _random_state(plant, rng):
    lo = np.where(np.isfinite(plant.states.low), plant.states.low, -2.0)
    hi = np.where(np.isfinite(plant.states.high), plant.states.high, 2.0)
    x = rng.uniform(lo, hi) * 0.5
    if isinstance(plant, plants.BallBalancer):
        x[8:] = rng.uniform(-0.1, 0.1, 2)
    return x


@pytest.mark.parametrize("plant", ALL, ids=IDS)
def test_equilibria_are_fixed_points(plant):
    eq = plant.equilibria()
    assert eq, "every plant declares at least one equilibrium"
    for name, (x, u) in eq.items():
        assert np.max(np.abs(plant.f(x, u))) < 1e-12, name
        for scheme in ("rk4", "cvodes", "semi-implicit-euler"):
            assert np.max(np.abs(plant.step(x, u, 0.01, scheme=scheme) - x)) < 1e-12, (name, scheme)


def _frictionless(plant):
    P = plant.params
    if isinstance(plant, plants.MCPilcoCartPole):
        return type(plant)(P.replace(friction=0.0))
    if isinstance(plant, plants.Qube):
        return type(plant)(P.replace(Dr=0.0, Dp=0.0, km=0.0))  # km = 0 removes back-EMF damping
    return type(plant)(P.replace(Beq=0.0, Bp=0.0, Km=0.0), lagrange_consistent=plant.lagrange_consistent)


ENERGY = [plants.MCPilcoCartPole(), plants.Qube(), plants.QuanserCartPole.from_variant("short-consistent"),
          plants.QuanserCartPole.from_variant("long-consistent")]


@pytest.mark.parametrize("plant", ENERGY, ids=["mcpilco", "qube", "qcp-short", "qcp-long"])
def test_energy_conserved_without_damping(plant):
    """u = 0, damping 0: energy is constant to the integrator's error (CVODES at 1e-12)."""
    free = _frictionless(plant)
    sim = Simulator(free, DiscretizationSpec(dt=0.01, scheme="cvodes", abstol=1e-12, reltol=1e-12))
    x0 = free.equilibria()["down"][0].copy()
    x0[free.states.index("alpha" if isinstance(free, plants.Qube) else "theta")] = 2.5
    x0[free.states.index("theta_dot")] = 1.0
    X = sim.simulate(x0, np.zeros((300, 1)))
    E = free.energy(X)
    scale = np.abs(E).max()
    assert np.max(np.abs(E - E[0])) < 1e-8 * scale
    assert np.ptp(X[:, 1 if not isinstance(free, plants.MCPilcoCartPole) else 2]) > 1.0  # it really swings


@pytest.mark.parametrize("plant", ENERGY, ids=["mcpilco", "qube", "qcp-short", "qcp-long"])
def test_energy_never_increases_with_damping(plant):
    sim = Simulator(plant, DiscretizationSpec(dt=0.01, scheme="cvodes", abstol=1e-12, reltol=1e-12))
    x0 = plant.equilibria()["down"][0].copy()
    x0[plant.states.index("alpha" if isinstance(plant, plants.Qube) else "theta")] = 2.5
    X = sim.simulate(x0, np.zeros((300, 1)))
    E = plant.energy(X)
    assert np.all(np.diff(E) <= 1e-10 * np.abs(E).max())
    assert E[-1] < E[0]


@pytest.mark.parametrize("plant", ENERGY, ids=["mcpilco", "qube", "qcp-short", "qcp-long"])
def test_power_balance(plant):
    """dE/dt along f equals the power of the non-conservative forces (an analytic identity)."""
    rng = np.random.default_rng(0)
    x_sym = None  # noqa: F841
    for _ in range(20):
        x = _random_state(plant, rng)
        u = rng.uniform(-3, 3, 1)
        grad = np.zeros(plant.nx)
        h = 1e-6
        for i in range(plant.nx):
            e = np.zeros(plant.nx)
            e[i] = h
            grad[i] = (plant.energy(x + e) - plant.energy(x - e)) / (2 * h)
        dE = grad @ plant.f(x, u)
        P = plant.params
        if isinstance(plant, plants.MCPilcoCartPole):
            power = (u[0] - P.friction * x[1]) * x[1]
        elif isinstance(plant, plants.Qube):
            tau = P.km * (u[0] - P.km * x[2]) / P.Rm
            power = tau * x[2] - P.Dr * x[2] ** 2 - P.Dp * x[3] ** 2
        else:
            F = float(plant.motor_force(x[2], u[0]))
            power = (F - P.Beq * x[2]) * x[2] - P.Bp * x[3] ** 2
        assert dE == pytest.approx(power, rel=1e-6, abs=1e-8)


@pytest.mark.parametrize("plant", ALL, ids=IDS)
def test_jacobians_match_central_differences(plant):
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, u = _random_state(plant, rng), rng.uniform(-2, 2, plant.nu)
        A, B = plant.linearize(x, u)
        h = 1e-6
        A_fd = np.column_stack([(plant.f(x + h * e, u) - plant.f(x - h * e, u)) / (2 * h) for e in np.eye(plant.nx)])
        B_fd = np.column_stack([(plant.f(x, u + h * e) - plant.f(x, u - h * e)) / (2 * h) for e in np.eye(plant.nu)])
        np.testing.assert_allclose(A, A_fd, rtol=1e-5, atol=1e-6 * max(1, np.abs(A).max()))
        np.testing.assert_allclose(B, B_fd, rtol=1e-5, atol=1e-6 * max(1, np.abs(B).max()))


@pytest.mark.parametrize("scheme", ["rk4", "cvodes", "semi-implicit-euler"])
@pytest.mark.parametrize("plant", ALL[:3], ids=IDS[:3])
def test_discrete_jacobians_match_central_differences(plant, scheme):
    spec = DiscretizationSpec(dt=0.01, scheme=scheme, substeps=2)
    rng = np.random.default_rng(2)
    x, u = _random_state(plant, rng), rng.uniform(-2, 2, plant.nu)
    Ad, Bd = plant.linearize_discrete(x, u, spec)
    h = 1e-6
    Ad_fd = np.column_stack([(plant.step(x + h * e, u, spec) - plant.step(x - h * e, u, spec)) / (2 * h)
                             for e in np.eye(plant.nx)])
    Bd_fd = np.column_stack([(plant.step(x, u + h * e, spec) - plant.step(x, u - h * e, spec)) / (2 * h)
                             for e in np.eye(plant.nu)])
    tol = 1e-5 if scheme != "cvodes" else 1e-4
    np.testing.assert_allclose(Ad, Ad_fd, rtol=tol, atol=tol)
    np.testing.assert_allclose(Bd, Bd_fd, rtol=tol, atol=tol)


@pytest.mark.parametrize("plant", ALL, ids=IDS)
def test_batch_evaluation_matches_single(plant):
    rng = np.random.default_rng(3)
    X = np.array([_random_state(plant, rng) for _ in range(7)])
    U = rng.uniform(-2, 2, (7, plant.nu))
    np.testing.assert_allclose(plant.f_batch(X, U), np.array([plant.f(x, u) for x, u in zip(X, U)]), rtol=1e-14)
    np.testing.assert_allclose(plant.step_batch(X, U, 0.01, substeps=2),
                               np.array([plant.step(x, u, 0.01, substeps=2) for x, u in zip(X, U)]), rtol=1e-13)
    spec = DiscretizationSpec(dt=0.01, substeps=2)
    xn, Ad, Bd = plant.linearize_discrete_batch(X, U, spec)
    np.testing.assert_allclose(xn, plant.step_batch(X, U, spec), rtol=1e-13, atol=1e-15)
    for k in range(7):
        A1, B1 = plant.linearize_discrete(X[k], U[k], spec)
        np.testing.assert_allclose(Ad[k], A1, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(Bd[k], B1, rtol=1e-13, atol=1e-15)
    with pytest.raises(ShapeError, match=r"^U has shape"):
        plant.linearize_discrete_batch(X, U[:3], spec)


def test_rk4_is_fourth_order_and_cvodes_matches_scipy():
    plant = plants.MCPilcoCartPole()
    x0, u = np.array([0.1, 0.0, 2.0, 0.5]), np.array([1.0])
    from . import reference_sims as ref

    truth = solve_ivp(ref.mcpilco_rhs, (0, 0.2), x0, args=(1.0,), method="DOP853", rtol=1e-13, atol=1e-13).y[:, -1]
    errs = [np.abs(plant.step(x0, u, 0.2, scheme="rk4", substeps=n) - truth).max() for n in (8, 16, 32)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), orders
    assert np.abs(plant.step(x0, u, 0.2, scheme="cvodes") - truth).max() < 1e-8


def _lqr_case(plant, dt, angle_name, offset):
    x_eq, u_eq = plant.equilibria()["up"]
    spec = DiscretizationSpec(dt=dt, scheme="rk4", substeps=4)
    Q = np.diag([10.0, 10.0, 0.1, 0.1])
    ctrl = LQR.from_plant(plant, x_eq, u_eq, Q, 0.1 * np.eye(1), spec)
    assert np.all(np.abs(ctrl.closed_loop_poles) < 1)
    x0 = x_eq.copy()
    x0[plant.states.index(angle_name)] += offset
    task = Task(name="balance", dt=dt, duration=8.0, initial_state=FixedState(x0))
    return rollout(Simulator(plant, spec), ctrl, task), x_eq


@pytest.mark.parametrize("plant,dt,angle", [
    (plants.MCPilcoCartPole(), 0.05, "theta"), (plants.Qube(), 0.01, "alpha"),
    (plants.QuanserCartPole.from_variant("short"), 0.01, "theta"),
    (plants.QuanserCartPole.from_variant("long"), 0.01, "theta")], ids=["mcpilco", "qube", "qcp-short", "qcp-long"])
def test_lqr_stabilizes_upright_in_closed_loop(plant, dt, angle):
    traj, x_eq = _lqr_case(plant, dt, angle, 0.15)
    err = traj.x - x_eq
    assert np.linalg.norm(err[-1]) < 1e-2 * np.linalg.norm(err[0])
    # Without feedback the same offset falls over: the test can fail.
    free = Simulator(plant, DiscretizationSpec(dt=dt, scheme="rk4", substeps=4)).simulate(traj.x[0], np.zeros((100, 1)))
    assert np.abs(free[-1] - x_eq).max() > 0.5


@pytest.mark.parametrize("variant", ["short", "long"])
def test_quanser_cartpole_reference_sign_breaks_energy_balance_by_the_predicted_term(variant):
    """The reference's centrifugal sign adds exactly -2 mp pl sin(θ) θ̇² ẋ to dE/dt (documented quirk)."""
    ref_plant = plants.QuanserCartPole.from_variant(variant)
    good = plants.QuanserCartPole.from_variant(variant + "-consistent")
    rng = np.random.default_rng(5)
    P = ref_plant.params
    for _ in range(10):
        x, u = _random_state(ref_plant, rng), rng.uniform(-3, 3, 1)
        h = 1e-6
        grad = np.array([(ref_plant.energy(x + h * e) - ref_plant.energy(x - h * e)) / (2 * h) for e in np.eye(4)])
        extra = grad @ ref_plant.f(x, u) - grad @ good.f(x, u)
        assert extra == pytest.approx(-2 * P.mp * P.pl * np.sin(x[1]) * x[3] ** 2 * x[2], rel=1e-6, abs=1e-9)
