"""Reference mode against independent step-by-step implementations of PLANTS.md (float64)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import plants
from controlkit.sim import Simulator

from . import reference_sims as ref


def _max_rel_err(a, b):
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))


def test_qube_reference_full_horizon_with_limiter():
    """600 control steps of Qube-100 with large voltages that drive the arm into the limiter."""
    plant = plants.Qube()
    sim = Simulator.reference(plant)
    rng = np.random.default_rng(1)
    # Slow square wave of ±4..6 V (beyond the ±5 V clip) pushes the arm past ±1.5 rad.
    U = np.repeat(rng.choice([-6.0, -4.0, 4.0, 6.0], size=30), 20)[:, None]
    x0 = np.array([0.01, -0.02, 0.0, 0.0])
    X = sim.simulate(x0, U)
    x = x0.copy()
    hit_limiter = 0
    for k in range(U.shape[0]):
        hit_limiter += abs(x[0]) > 1.5
        x = ref.qube_ctrl_step(x, U[k, 0])
        assert _max_rel_err(X[k + 1], x) < 1e-9, f"step {k}: {X[k + 1]} vs {x}"
    assert hit_limiter > 10, "the test sequence must exercise the action limiter"


def test_qube_limiter_replaces_action():
    x = np.array([1.7, 0.0, 1.0, 0.0])  # beyond 1.5 rad, moving outwards: wall voltage -4 V
    sim = Simulator.reference(plants.Qube())
    assert np.allclose(sim.step(x, [3.0]), ref.qube_ctrl_step(x, 3.0), rtol=1e-12, atol=1e-14)
    assert ref.qube_limiter(1.7, 1.0, 3.0) == pytest.approx(-4.0)


def test_round_to_float32_matches_numpy():
    """The CasADi float32 rounding equals NumPy's cast, including ties, powers of two and signs."""
    import casadi as ca

    from plants.qube import round_to_float32

    v = ca.SX.sym("v")
    f = ca.Function("r", [v], [round_to_float32(v)])
    rng = np.random.default_rng(0)
    vals = np.concatenate([rng.uniform(-5, 5, 20000), 10.0 ** rng.uniform(-30, 30, 2000),
                           [0.0, -0.0, 1.0, 2.0, 4.0, 0.5, -0.25, 5.0, -5.0, 1e-30]])
    two = 2.0 ** np.arange(-20, 3)
    ties = np.concatenate([two * (1 + 2.0**-24), two * (1 + 3 * 2.0**-24), two * (1 - 2.0**-25)])  # halfway cases
    vals = np.concatenate([vals, ties, -ties, np.nextafter(two, 0), np.nextafter(two, 10)])
    got = np.array(f.map(vals.size)(vals[None, :])).ravel()
    want = vals.astype(np.float32).astype(np.float64)
    assert np.array_equal(got, want), vals[got != want][:5]


def test_qube_reference_limiter_active_cosine():
    """A 6 V cosine from rest drives the arm into the wall: 200 steps agree to 1e-12 (relative).

    The wall voltage is the float32-rounded one (see `plants.qube.action_limiter`); the same run with
    an unrounded wall voltage parts from controlkit by more than 1e-9, so this test sees the rounding.
    """
    sim = Simulator.reference(plants.Qube())
    U = 6.0 * np.cos(np.pi * 0.01 * np.arange(200))[:, None]
    X = sim.simulate(np.zeros(4), U)

    def run(limiter):
        x, out, walls = np.zeros(4), [], 0
        for k in range(U.shape[0]):
            th, al, thd, ald = x
            for _ in range(2):
                V = limiter(th, thd, U[k, 0])
                walls += V != min(max(U[k, 0], -5.0), 5.0)
                thdd, aldd = ref.qube_acc((th, al, thd, ald), V)
                ald += 0.005 * aldd
                thd += 0.005 * thdd
                al += 0.005 * ald
                th += 0.005 * thd
            x = np.array([th, al, thd, ald])
            out.append(x)
        return np.array(out), walls

    Xr, walls = run(ref.qube_limiter)
    assert walls > 20, "the command must hit the wall"
    assert max(_max_rel_err(X[k + 1], Xr[k]) for k in range(len(Xr))) < 1e-12

    def unrounded(th, thd, a):
        if (th > 1.5 and thd > 0) or (th < -1.5 and thd < 0):
            force = 20.0 * (max(th - 1.75, 0) - max(th - 1.5, 0) - max(-th - 1.75, 0) + max(-th - 1.5, 0))
            if force != 0:
                return min(max(force, -5.0), 5.0)
        return min(max(a, -5.0), 5.0)

    assert np.max(np.abs(X[1:] - run(unrounded)[0])) > 1e-9


@pytest.mark.parametrize("simplified", [False, True])
def test_ball_balancer_reference_full_horizon_dead_zone(simplified):
    plant = plants.BallBalancer(simplified=simplified)
    sim = Simulator.reference(plant)
    rng = np.random.default_rng(2)
    # Mix of small (dead-zone) and large (clipped) voltages, switching every 25 steps.
    U = np.repeat(rng.uniform(-7, 7, size=(40, 2)) * rng.choice([0.04, 1.0], size=(40, 1)), 25, axis=0)
    s0 = np.array([0.0, 0.0, 0.05, -0.08, 0.0, 0.0, 0.01, -0.02])
    X = sim.simulate(plant.complete_state(s0), U)
    s, plate = s0.copy(), np.zeros(2)
    in_dead_zone = 0
    for k in range(U.shape[0]):
        in_dead_zone += np.any((ref.bb_effective(U[k]) == 0) & (U[k] != 0))
        s, plate = ref.bb_step(s, plate, U[k], simplified=simplified)
        assert _max_rel_err(X[k + 1], np.concatenate([s, plate])) < 1e-9, f"step {k}"
    assert in_dead_zone > 50


@pytest.mark.parametrize("variant", ["short", "long"])
def test_quanser_cartpole_reference_full_horizon(variant):
    """10000 steps (20 s): resonant 3 V excitation for 10 s, then an unclipped 30 V pulse.

    The inputs keep the pendulum in the regime the reference scheme integrates stably; with
    violent inputs (pole spinning at 400 rad/s, 0.8 rad per step) the explicit scheme itself is
    unstable and both implementations amplify last-bit differences.
    """
    plant = plants.QuanserCartPole.from_variant(variant)
    sim = Simulator.reference(plant)
    p = ref.qcp_params(variant == "long")
    t = np.arange(10000) * 0.002
    f = np.sqrt(9.81 / (p["pl"] * 4 / 3)) / (2 * np.pi)
    U = (3 * np.sin(2 * np.pi * f * t) * (t < 10) + 30 * (np.abs(t - 12) < 0.01))[:, None]
    x0 = np.array([0.0, 0.02, 0.0, 0.0])
    X = sim.simulate(x0, U)
    x = x0.copy()
    worst = 0.0
    for k in range(U.shape[0]):
        x = ref.qcp_step(x, U[k, 0], p)
        worst = max(worst, _max_rel_err(X[k + 1], x))
    assert worst < 1e-9, worst
    assert np.abs(U).max() > 24  # beyond the action space: not clipped by the reference


def test_mcpilco_cartpole_reference_against_tight_ode():
    """60 ZOH samples of 0.05 s, random forces: CVODES reference vs DOP853 at rtol 1e-13."""
    plant = plants.MCPilcoCartPole()
    sim = Simulator.reference(plant)
    rng = np.random.default_rng(4)
    U = rng.uniform(-10, 10, size=(60, 1))
    x0 = np.array([0.0, 0.0, 0.01, 0.0])
    X = sim.simulate(x0, U)
    x = x0.copy()
    for k in range(60):
        sol = solve_ivp(ref.mcpilco_rhs, (0.0, 0.05), x, args=(U[k, 0],), method="DOP853",
                        rtol=1e-13, atol=1e-13)
        x = sol.y[:, -1]
        assert np.max(np.abs(X[k + 1] - x)) < 1e-6, f"step {k}: {X[k + 1] - x}"
