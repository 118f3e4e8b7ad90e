"""Estimators against closed forms, chi-square consistency, and their designs."""

import math

import numpy as np
import pytest
from scipy import stats

import plants
from controlkit.core import ConfigError, DiscretizationSpec, MeasurementModel, ShapeError
from controlkit.estimators import (
    DifferentiatingFilter,
    ExtendedKalmanFilter,
    LinearKalmanFilter,
    UnscentedKalmanFilter,
    rts_smooth,
    zero_phase_states,
)
from controlkit.testing import DoubleIntegrator, ScalarLinear, ScalarLinearParams


def test_scalar_kf_converges_to_riccati_gain():
    a_c, dt, q, r = -0.5, 0.1, 0.02, 0.3
    plant = ScalarLinear(ScalarLinearParams(a=a_c, b=1.0))
    m = MeasurementModel(plant.states, noise_std=math.sqrt(r))
    kf = LinearKalmanFilter(plant, DiscretizationSpec(dt=dt, scheme="euler"), m, [[q]], P0=[[5.0]])
    kf.reset(np.zeros(1))
    rng = np.random.default_rng(0)
    for _ in range(200):
        kf.update(rng.standard_normal(1), np.zeros(1))
    A = 1 + a_c * dt
    c = r - A**2 * r - q
    P_prior = (-c + math.sqrt(c**2 + 4 * q * r)) / 2  # P = A² P R/(P + R) + Q
    K = P_prior / (P_prior + r)
    assert kf._filter.K[0, 0] == pytest.approx(K, rel=1e-10)
    assert kf.P[0, 0] == pytest.approx(P_prior * r / (P_prior + r), rel=1e-10)


def test_linear_kf_is_exact_on_double_integrator_with_offset_free_model():
    plant = DoubleIntegrator()
    m = MeasurementModel(plant.states, ["q"], noise_std=0.01)
    kf = LinearKalmanFilter(plant, DiscretizationSpec(dt=0.1, scheme="rk4"), m, np.eye(2) * 1e-10)
    np.testing.assert_allclose(kf.Ad, [[1, 0.1], [0, 1]], atol=1e-14)
    np.testing.assert_allclose(kf.Bd.ravel(), [0.005, 0.1], atol=1e-14)


def _nees_runs(make, plant, spec, m, Q, P0, x0_mean, n_runs, n_steps, u_fn, seed):
    F = plant.discretize(spec)
    L = np.linalg.cholesky(Q)
    Lp = np.linalg.cholesky(P0)
    nees = np.empty((n_runs, n_steps))
    vel_err = []
    vel_idx = [v for _, v in plant.states.velocity_pairs()]
    rng = np.random.default_rng(seed)
    for i in range(n_runs):
        est = make()
        x = x0_mean + Lp @ rng.standard_normal(plant.nx)
        est.reset(x0_mean, P0)
        u_prev = np.zeros(plant.nu)
        for k in range(n_steps):
            y = m.measure(x, rng)
            xh = est.update(y, u_prev)
            e = x - xh
            nees[i, k] = e @ np.linalg.solve(est.P, e)
            vel_err.append(e[vel_idx])
            u_prev = u_fn(k)
            x = np.asarray(F(x, u_prev)).ravel() + L @ rng.standard_normal(plant.nx)
    return nees, np.sqrt(np.mean(np.square(vel_err), axis=0))


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
@pytest.mark.parametrize("which", ["cartpole", "qube"])
def test_ekf_ukf_nees_within_chi_square_bounds(kind, which):
    if which == "cartpole":
        plant, dt, angle = plants.MCPilcoCartPole(), 0.02, "theta"
        m = MeasurementModel(plant.states, ["p", "theta"], noise_std=[0.003, 0.003])
    else:
        plant, dt, angle = plants.Qube(), 0.01, "alpha"
        m = MeasurementModel(plant.states, ["theta", "alpha"], noise_std=[0.002, 0.002])
    spec = DiscretizationSpec(dt=dt, scheme="rk4", substeps=2)
    Q = np.diag([1e-8, 1e-5, 1e-8, 1e-5])
    P0 = np.diag([1e-4, 1e-3, 1e-4, 1e-3])
    x0 = np.zeros(4)
    x0[plant.states.index(angle)] = 1.0  # a 1 rad swing: nonlinear regime
    cls = ExtendedKalmanFilter if kind == "ekf" else UnscentedKalmanFilter
    n_runs, n_steps = 40, 100
    nees, vel_rmse = _nees_runs(lambda: cls(plant, spec, m, Q, P0=P0), plant, spec, m, Q, P0, x0, n_runs, n_steps,
                                lambda k: np.array([0.5 * np.sin(0.1 * k)]), seed=11)
    nx = plant.nx
    lo, hi = stats.chi2.ppf([0.005, 0.995], n_runs * nx) / n_runs
    avg = nees.mean(0)
    inside = np.mean((avg >= lo) & (avg <= hi))
    assert inside >= 0.9, (inside, avg.min(), avg.max(), lo, hi)
    total_lo, total_hi = stats.chi2.ppf([0.005, 0.995], n_runs * n_steps * nx) / (n_runs * n_steps)
    assert 0.8 * total_lo <= nees.mean() <= 1.2 * total_hi
    assert np.all(vel_rmse < 0.2)


def test_fd_lowpass_gain_at_cutoff_matches_design():
    plant = plants.MCPilcoCartPole()
    m = MeasurementModel(plant.states, ["p", "theta"])
    dt, fc = 1 / 30, 0.25 * 30  # MC-PILCO4PMS: butter(1, 0.5) normalised to Nyquist
    for order in (1, 2):
        f = DifferentiatingFilter.finite_difference_lowpass(m, dt, fc if order == 1 else 3.0, order)
        fcut = fc if order == 1 else 3.0
        diff_gain = 2 * math.sin(math.pi * fcut * dt) / dt  # |(1 - z⁻¹)/dt| on the unit circle
        assert abs(f.frequency_response([fcut])[0]) == pytest.approx(diff_gain / math.sqrt(2), rel=1e-9)
        low = abs(f.frequency_response([0.01])[0])
        assert low == pytest.approx(2 * math.pi * 0.01, rel=1e-3)  # a differentiator at low frequency


def test_reference_filters_match_plants_md_and_zoh_step_response():
    plant = plants.BallBalancer()
    m = MeasurementModel(plant.states, ["theta_x", "theta_y", "x", "y", "plate_a", "plate_b"])
    f1 = DifferentiatingFilter.first_order(m, 0.004)
    np.testing.assert_allclose(f1.b[:2], [50, -50], rtol=1e-12)
    np.testing.assert_allclose(f1.a[:2], [1, -math.exp(-50 * 0.004)], rtol=1e-12)
    assert np.float32(f1.a[1]) == np.float32(-0.8187307715415955)
    # ZOH is exact for a step: the sampled step response of ω² s/(s² + 2ζωs + ω²) is ω² e^{-ζωt} sin(ω_d t)/ω_d.
    cp = plants.QuanserCartPole()
    mc = MeasurementModel(cp.states, ["x", "theta"])
    w, z, dt = 62.8318, 0.9, 0.002
    f2 = DifferentiatingFilter.second_order(mc, dt, w, z)
    f2.reset(np.zeros(4))
    wd = w * math.sqrt(1 - z**2)
    out = [f2.update(np.array([1.0, 0.0]))[2] for _ in range(200)]
    t = np.arange(200) * dt
    np.testing.assert_allclose(out, w**2 * np.exp(-z * w * t) * np.sin(wd * t) / wd, atol=1e-9)


@pytest.mark.parametrize("kind", ["fd-lowpass", "first-order", "second-order"])
def test_filters_start_at_zero_velocity_for_constant_positions(kind):
    plant = plants.Qube()
    m = MeasurementModel(plant.states, ["theta", "alpha"])
    kwargs = {"cutoff_hz": 10.0} if kind == "fd-lowpass" else {}
    f = DifferentiatingFilter.make(kind, m, 0.01, **kwargs)
    f.reset(np.array([0.3, -1.2, 0.0, 0.0]))
    for _ in range(5):
        x = f.update(np.array([0.3, -1.2]))
        np.testing.assert_allclose(x, [0.3, -1.2, 0, 0], atol=1e-12)


def test_bad_inputs():
    plant = plants.Qube()
    m = MeasurementModel(plant.states, ["theta", "alpha"], noise_std=0.01)
    spec = DiscretizationSpec(dt=0.01)
    ekf = ExtendedKalmanFilter(plant, spec, m, np.eye(4) * 1e-6)
    ekf.reset(np.zeros(4))
    with pytest.raises(ShapeError, match="y has shape"):
        ekf.update(np.zeros(3), np.zeros(1))
    ekf.update(np.zeros(2), np.zeros(1))
    x_pred = np.asarray(plant.discretize(spec)(ekf.x, [1.0])).ravel()
    x = ekf.update(np.array([np.nan, 0.0]), np.ones(1))
    assert ekf.n_skipped == 1 and np.all(np.isfinite(x))
    np.testing.assert_allclose(x, x_pred, atol=1e-14)  # the prediction is kept, NaN never propagates
    with pytest.raises(ConfigError, match="positive"):
        ExtendedKalmanFilter(plant, spec, m, -np.eye(4))
    with pytest.raises(ConfigError, match="P0"):
        UnscentedKalmanFilter(plant, spec, m, np.eye(4) * 1e-6, P0=np.diag([1, 1, 1, 0.0]))
    with pytest.raises(ConfigError, match="symmetric"):
        LinearKalmanFilter(plant, spec, m, np.array([[1, 1, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
    with pytest.raises(ConfigError, match="not measured"):
        DifferentiatingFilter.first_order(MeasurementModel(plant.states, ["theta"]), 0.01)
    f = DifferentiatingFilter.first_order(m, 0.01)
    f.reset(np.zeros(4))
    assert np.all(np.isfinite(f.update(np.array([np.inf, 0.0])))) and f.n_skipped == 1
    with pytest.raises(ConfigError, match="Nyquist"):
        DifferentiatingFilter.finite_difference_lowpass(m, 0.01, 60.0)


def test_zero_phase_and_rts_beat_causal_filtering():
    plant = plants.MCPilcoCartPole()
    m = MeasurementModel(plant.states, ["p", "theta"], noise_std=0.003)
    spec = DiscretizationSpec(dt=1 / 30, scheme="rk4", substeps=2)
    rng = np.random.default_rng(3)
    U = rng.uniform(-3, 3, (150, 1))
    from controlkit.sim import Simulator

    X = Simulator(plant, spec).simulate(np.zeros(4), U)
    Y = np.array([m.measure(x, rng) for x in X])
    causal = DifferentiatingFilter.finite_difference_lowpass(m, spec.dt, 7.5, 1)
    causal.reset(X[0])
    Xc = np.array([causal.update(y) for y in Y])
    Xz = zero_phase_states(Y, m, spec.dt, cutoff_hz=4.0)
    rmse = lambda A: np.sqrt(np.mean((A - X)[:, [1, 3]] ** 2, axis=0))
    assert np.all(rmse(Xz) < rmse(Xc))
    kf = LinearKalmanFilter(plant, spec, m, np.diag([1e-8, 1e-4, 1e-8, 1e-4]))
    small = U * 0.05  # near the hanging equilibrium the linear model is accurate
    Xs_true = Simulator(plant, spec).simulate(np.zeros(4), small)
    Ys = np.array([m.measure(x, rng) for x in Xs_true])
    Xs, Ps = rts_smooth(kf, Ys, small, np.zeros(4))
    kf.reset(np.zeros(4))
    Xf = np.array([kf.update(Ys[k], small[k - 1] if k else np.zeros(1)) for k in range(len(Ys))])
    err_s = np.sqrt(np.mean((Xs - Xs_true)[:, [1, 3]] ** 2))
    err_f = np.sqrt(np.mean((Xf - Xs_true)[:, [1, 3]] ** 2))
    assert err_s < err_f
    assert np.all(np.linalg.eigvalsh(Ps[50]) > 0)


@pytest.mark.parametrize("which", ["mcpilco-cartpole", "qube"])
def test_lqr_in_the_loop_with_kalman_estimators_from_positions_only(which):
    """LQR balance from position measurements: Kalman estimators cost within 10 % of full state."""
    import plants
    from controlkit.estimators import ExtendedKalmanFilter, LinearKalmanFilter, UnscentedKalmanFilter

    plant, dt, measured, angle = {"mcpilco-cartpole": (plants.MCPilcoCartPole(), 0.02, ("p", "theta"), "theta"),
                                  "qube": (plants.Qube(), 0.01, ("theta", "alpha"), "alpha")}[which]
    spec = DiscretizationSpec(dt=dt, scheme="rk4", substeps=4)
    x_eq, u_eq = plant.equilibria()["up"]
    from controlkit.controllers import LQR
    from controlkit.core import FixedState, QuadraticCost, Task
    from controlkit.rollout import rollout
    from controlkit.sim import Simulator

    Qc, Rc = np.diag([10.0, 10.0, 0.1, 0.1]), 0.1 * np.eye(1)
    lqr = LQR.from_plant(plant, x_eq, u_eq, Qc, Rc, spec)
    x0 = x_eq.copy()
    x0[plant.states.index(angle)] += 0.1
    task = Task(name="b", dt=dt, duration=3.0, initial_state=FixedState(x0),
                cost=QuadraticCost(Qc, Rc, x_ref=x_eq, angle_indices=plant.states.angles))
    m = MeasurementModel(plant.states, measured, noise_std=2e-3)
    base = rollout(Simulator(plant, spec), lqr, task).total_cost
    Q, P0 = np.diag([1e-8, 1e-5, 1e-8, 1e-5]), np.diag([1e-4, 1e-3, 1e-4, 1e-3])
    ests = {"KF (linearised at upright)": LinearKalmanFilter(plant, spec, m, Q, x_op=x_eq, P0=P0),
            "EKF": ExtendedKalmanFilter(plant, spec, m, Q, P0=P0),
            "UKF": UnscentedKalmanFilter(plant, spec, m, Q, P0=P0)}
    for name in ests:
        sim = Simulator(plant, spec, measurement=m)
        tr = rollout(sim, lqr, task, estimator=ests[name], rng=np.random.default_rng(0))
        assert tr.total_cost < 1.1 * base, name
        assert np.linalg.norm(tr.x[-1] - x_eq) < 0.05, name


def _cv_kf_by_hand(Y, dt, q, r, v0_std, p0):
    """A scalar-channel constant-velocity KF written out (no filterpy), one channel at a time."""
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q**2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
    x, P = np.array([p0, 0.0]), np.diag([r**2, v0_std**2])
    out = []
    for k, y in enumerate(Y):
        if k:
            x, P = F @ x, F @ P @ F.T + Q
        S = P[0, 0] + r**2
        K = P[:, 0] / S
        x = x + K * (y - x[0])
        P = P - np.outer(K, P[0, :])
        out.append(x.copy())
    return np.array(out), K


def test_kinematic_kf_matches_a_hand_written_filter_and_the_riccati_gain():
    from scipy.linalg import solve_discrete_are

    from controlkit.estimators import KinematicKalmanFilter

    p = plants.MCPilcoCartPole()
    dt, q, r = 1 / 30, (8.0, 20.0), (3e-3, 5e-3)
    m = MeasurementModel(p.states, ["p", "theta"], noise_std=r)
    kf = KinematicKalmanFilter(m, dt, accel_std=q, v0_std=0.2)
    rng = np.random.default_rng(0)
    X = np.cumsum(rng.normal(0, 0.05, (120, 4)), axis=0)
    Y = X[:, [0, 2]] + rng.normal(0, 1, (120, 2)) * r
    kf.reset(X[0])
    est = np.array([kf.update(y) for y in Y])
    for j, (pi, vi) in enumerate(((0, 1), (2, 3))):
        ref, K_last = _cv_kf_by_hand(Y[:, j], dt, q[j], r[j], 0.2, X[0, pi])
        np.testing.assert_allclose(est[:, pi], ref[:, 0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(est[:, vi], ref[:, 1], rtol=1e-10, atol=1e-10)
        # after 120 samples the gain is the steady-state (DARE) gain
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Qj = q[j] ** 2 * np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]])
        Pinf = solve_discrete_are(F.T, np.array([[1.0], [0.0]]), Qj, np.array([[r[j] ** 2]]))
        K_inf = Pinf[:, 0] / (Pinf[0, 0] + r[j] ** 2)
        np.testing.assert_allclose(K_last, K_inf, rtol=1e-6)
        G = kf.gains(120)
        np.testing.assert_allclose(G[-1][[j, 2 + j], j], K_inf, rtol=1e-6)
    # the gains do not depend on the data: a filter fed other measurements has the same K
    assert np.allclose(kf.gains(5), KinematicKalmanFilter(m, dt, accel_std=q, v0_std=0.2).gains(5))
    # NaN: skipped, reported, prediction kept (velocity unchanged, position advanced by dt·v)
    before = est[-1]
    after = kf.update(np.array([np.nan, 0.0]))
    assert kf.n_skipped == 1
    assert after[1] == pytest.approx(before[1]) and after[0] == pytest.approx(before[0] + dt * before[1])
    with pytest.raises(ConfigError, match="noise std"):
        KinematicKalmanFilter(MeasurementModel(p.states, ["p", "theta"], noise_std=0.0), dt)
    with pytest.raises(ConfigError, match="accel_std"):
        KinematicKalmanFilter(m, dt, accel_std=-1.0)
    with pytest.raises(ConfigError, match="not measured"):
        KinematicKalmanFilter(MeasurementModel(p.states, ["p"], noise_std=1e-3), dt)
    with pytest.raises(ConfigError, match="n_steps"):
        kf.gains(0)
    with pytest.raises(ShapeError):
        kf.update(np.zeros(3))


def _qube_filters(**kw):
    plant = plants.Qube()
    m = MeasurementModel(plant.states, ["theta", "alpha"], noise_std=0.01)
    return plant, m, {"kf": LinearKalmanFilter, "ekf": ExtendedKalmanFilter, "ukf": UnscentedKalmanFilter}


@pytest.mark.parametrize("which", ["kf", "ekf", "ukf"])
def test_kalman_settings_are_used_and_their_errors_name_them(which):
    """A float dt is the RK4 spec of that dt; the default prior is 1e-4 I; a semi-definite Q is
    accepted; a given P0 is the prior, at construction and at reset; every refusal names its setting."""
    plant, m, cls = _qube_filters()
    Cls = cls[which]
    Q = np.diag([1e-6, 1e-6, 0.0, 1e-6])  # positive semi-definite: allowed for the process noise
    a, b = Cls(plant, 0.01, m, Q), Cls(plant, DiscretizationSpec(dt=0.01), m, Q)
    assert a.spec == b.spec == DiscretizationSpec(dt=0.01)
    np.testing.assert_array_equal(a.P0, 1e-4 * np.eye(4))
    np.testing.assert_array_equal(a.P, 1e-4 * np.eye(4))  # the prior before any reset
    P0 = np.diag([1.0, 2.0, 3.0, 4.0])
    np.testing.assert_array_equal(Cls(plant, 0.01, m, Q, P0=P0).P, P0)
    a.reset(np.zeros(4), P0=2 * P0)
    np.testing.assert_array_equal(a.P, 2 * P0)
    a.reset(np.zeros(4))
    np.testing.assert_array_equal(a.P, 1e-4 * np.eye(4))
    for bad, match in [(dict(Q=np.eye(3)), r"^Q has shape \(3, 3\), expected \(4, 4\)"),
                       (dict(Q=-np.eye(4)), "^Q must be positive semi-definite"),
                       (dict(P0=np.eye(2)), r"^P0 has shape \(2, 2\), expected \(4, 4\)")]:
        with pytest.raises((ConfigError, ShapeError), match=match):
            Cls(plant, 0.01, m, **{"Q": Q, **bad})
    with pytest.raises(ConfigError, match=r"^R \(measurement noise_std²\) must be positive definite"):
        Cls(plant, 0.01, MeasurementModel(plant.states, ["theta", "alpha"], noise_std=0.0), Q)
    with pytest.raises(ShapeError, match=r"^measurement model is for states \('x',\), plant has"):
        Cls(plant, 0.01, MeasurementModel(ScalarLinear().states, ["x"], noise_std=0.1), Q)
    with pytest.raises(ShapeError, match=r"^x0 has shape \(3,\), expected \(4\)"):
        a.reset(np.zeros(3))
    with pytest.raises(ShapeError, match=r"^P0 has shape \(3, 3\), expected \(4, 4\)"):
        a.reset(np.zeros(4), P0=np.eye(3))
    with pytest.raises(ShapeError, match=r"^u has shape \(2,\), expected \(1\)"):
        a.update(np.zeros(2), np.zeros(2))
    with pytest.raises(ShapeError, match=r"for measured outputs \('theta', 'alpha'\)"):
        a.update(np.zeros(3), np.zeros(1))


@pytest.mark.parametrize("which", ["kf", "ekf", "ukf"])
def test_kalman_first_update_corrects_only_and_skipped_measurements_are_counted_and_logged(which, caplog):
    plant, m, cls = _qube_filters()
    Q = np.eye(4) * 1e-6
    fresh = cls[which](plant, 0.01, m, Q)
    reset = cls[which](plant, 0.01, m, Q)
    reset.reset(np.zeros(4))
    y = np.array([0.1, -0.2])
    # no prediction before the first correction, with or without a reset (the input is not applied)
    np.testing.assert_allclose(fresh.update(y, np.array([5.0])), reset.update(y, np.array([0.0])), atol=1e-15)
    x = fresh.update(y, np.array([5.0]))  # the second call predicts with the input
    assert not np.allclose(x, reset.update(y, np.array([0.0])), atol=1e-9)
    with caplog.at_level("WARNING", logger="controlkit.estimators.kalman"):
        fresh.update(np.array([np.nan, 0.0]), np.zeros(1))
        fresh.update(np.array([0.0, np.inf]), np.zeros(1))
    assert fresh.n_skipped == 2
    name = type(fresh).__name__
    assert [r.getMessage() for r in caplog.records] == [
        f"{name}: non-finite measurement [nan, 0.0]; update skipped (1 so far), prediction kept",
        f"{name}: non-finite measurement [0.0, inf]; update skipped (2 so far), prediction kept"]
    fresh.filterpy.x = np.full_like(fresh.filterpy.x, np.nan)  # a diverged mean with a finite covariance
    with pytest.raises(FloatingPointError, match=f"^{name}: the estimate became non-finite"):
        fresh.update(y, np.zeros(1))


def test_linear_kalman_filter_predicts_exactly_at_its_operating_point():
    """The affine model is exact at (x_op, u_op) — both given away from the equilibrium — and its
    Jacobians are the map's: F(x_op + d, u_op + e) ≈ F(x_op, u_op) + Ad d + Bd e."""
    plant, m, _ = _qube_filters()
    x_op, u_op = np.array([0.3, 2.0, 0.5, -1.0]), np.array([1.5])
    kf = LinearKalmanFilter(plant, 0.01, m, np.eye(4) * 1e-6, x_op=x_op, u_op=u_op)
    F = plant.discretize(DiscretizationSpec(dt=0.01))
    kf.reset(x_op)
    kf._predict(u_op)
    np.testing.assert_allclose(kf.x, np.asarray(F(x_op, u_op)).ravel(), atol=1e-12)
    d, e = 1e-4 * np.array([1.0, -2.0, 0.5, 1.0]), np.array([2e-4])
    kf.reset(x_op + d)
    kf._predict(u_op + e)
    np.testing.assert_allclose(kf.x, np.asarray(F(x_op + d, u_op + e)).ravel(), atol=1e-7)
    with pytest.raises(ShapeError, match=r"^x_op has shape \(3,\)"):
        LinearKalmanFilter(plant, 0.01, m, np.eye(4) * 1e-6, x_op=np.zeros(3))
    with pytest.raises(ShapeError, match=r"^u_op has shape \(2,\)"):
        LinearKalmanFilter(plant, 0.01, m, np.eye(4) * 1e-6, u_op=np.zeros(2))


def test_unscented_kalman_filter_defaults_and_kappa_are_the_sigma_points():
    """Defaults α = 0.5, β = 2, κ = 3 - n (Merwe); a different κ moves the prediction."""
    plant, m, _ = _qube_filters()
    Q = np.eye(4) * 1e-6
    default = UnscentedKalmanFilter(plant, 0.05, m, Q)
    explicit = UnscentedKalmanFilter(plant, 0.05, m, Q, alpha=0.5, beta=2.0, kappa=-1.0)
    other = UnscentedKalmanFilter(plant, 0.05, m, Q, kappa=0.0)
    P0 = np.diag([0.3, 0.5, 2.0, 3.0])
    outs = []
    for f in (default, explicit, other):
        f.reset(np.array([0.0, np.pi - 0.3, 0.0, 1.0]), P0=P0)
        f._predict(np.array([2.0]))
        outs.append((f.x, f.P))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    np.testing.assert_array_equal(outs[0][1], outs[1][1])
    assert np.abs(outs[2][1] - outs[0][1]).max() > 1e-6
    wm = default.filterpy.points_fn.Wm
    lam = 0.25 * (4 - 1.0) - 4  # α²(n + κ) - n
    np.testing.assert_allclose(wm[0], lam / (4 + lam))
    np.testing.assert_allclose(default.filterpy.points_fn.Wc[0], lam / (4 + lam) + 1 - 0.25 + 2.0)


def test_kalman_filters_on_a_plant_with_two_inputs_and_on_one_without_equilibria():
    """The EKF's map takes every input (the Ball Balancer's two); the linear KF of a plant that declares
    no equilibrium linearises at the origin with zero input."""
    ball = plants.BallBalancer()
    m = MeasurementModel(ball.states, ["x", "y"], noise_std=1e-3)
    spec = DiscretizationSpec(dt=0.02)
    ekf = ExtendedKalmanFilter(ball, spec, m, np.eye(ball.nx) * 1e-8)
    x0 = 0.01 * np.arange(ball.nx)
    ekf.reset(x0)
    ekf.update(x0[[ball.state_names.index("x"), ball.state_names.index("y")]], np.zeros(2))
    xp = ekf.x.copy()
    ekf._predict(np.array([0.5, -0.7]))
    np.testing.assert_allclose(ekf.x, np.asarray(ball.discretize(spec)(xp, [0.5, -0.7])).ravel(), atol=1e-12)

    class NoEquilibrium(ScalarLinear):
        def equilibria(self):
            return {}

    p = NoEquilibrium()
    kf = LinearKalmanFilter(p, 0.1, MeasurementModel(p.states, ["x"], noise_std=0.1), np.eye(1) * 1e-4)
    np.testing.assert_array_equal(kf.x_op, [0.0])
    np.testing.assert_array_equal(kf.u_op, [0.0])
