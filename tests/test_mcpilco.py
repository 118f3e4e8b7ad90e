"""MC-PILCO: objective gradients, the schedule, dropout, determinism, resume, load/apply, scenarios."""

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch

import plants
from controlkit.cli import main
from controlkit.controllers.mcpilco import (
    MCPilco,
    MCPilcoConfig,
    PathSampling,
    PlateauSchedule,
    PMSConfig,
    PolicyOptConfig,
    StallStop,
    load_policy,
    particle_rollout,
)
from controlkit.controllers.mcpilco.config import policy_opt_from_dict
from controlkit.controllers.mcpilco.experiments import PRESETS, build
from controlkit.core import ConfigError, MeasurementModel, ShapeError, Trajectory, UnknownNameError
from controlkit.data import TransitionDataset, VelocityTarget
from controlkit.estimators import DifferentiatingFilter, KinematicKalmanFilter
from controlkit.estimators.batched import BatchedDifferentiatingFilter, BatchedKinematicKalman
from controlkit.models import GPConfig, GPDynamicsModel, KernelConfig
from controlkit.policies import RBFPolicy, RBFPolicyConfig
from controlkit.sim import Simulator

torch.set_default_dtype(torch.float64)


def _tiny_model():
    p = plants.MCPilcoCartPole()
    sim = Simulator.reference(p)
    rng = np.random.default_rng(0)
    U = rng.uniform(-10, 10, (15, 1))
    X = sim.simulate(np.zeros(4), U)
    m = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                        GPConfig(kernel=KernelConfig(kind="se+poly"), max_iters=10)).fit(X[:-1], U, X[1:])
    return p, m


def test_particle_objective_gradcheck():
    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.15)
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=3), generator=torch.Generator().manual_seed(0))
    policy.eval()
    x0 = torch.tensor(np.random.default_rng(1).normal(0, 0.1, (3, 4)))
    noise = torch.randn(task.n_steps, 3, 2, generator=torch.Generator().manual_seed(2))
    names = ["weights", "centers", "log_lengthscales"]
    params = tuple(getattr(policy, n).detach().clone().requires_grad_() for n in names)

    def J(*ps):
        def pol(x, k, dropout_mask=None):
            return torch.func.functional_call(policy, dict(zip(names, ps)), (x, k))

        return particle_rollout(model, pol, task, x0, noise=noise)[2].mean()

    assert torch.autograd.gradcheck(J, params, eps=1e-6, atol=1e-6)


def test_particle_cost_of_a_tracking_task_is_evaluated_per_step():
    from controlkit.core import SaturatingTrackingCost

    p, model = _tiny_model()
    base = plants.mcpilco_cartpole.swing_up_task(duration=0.25)
    ref = np.random.default_rng(3).normal(size=(base.n_steps + 1, 4))
    cost = SaturatingTrackingCost(4, 1, lengthscales=[0.4, np.inf, 0.8, np.inf], reference=ref)
    task = dataclasses.replace(base, cost=cost)
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=3), generator=torch.Generator().manual_seed(0))
    policy.eval()
    x0 = torch.tensor(np.random.default_rng(1).normal(0, 0.1, (4, 4)))
    xs, us, total = particle_rollout(model, policy, task, x0, torch.Generator().manual_seed(2))
    X = xs.detach().numpy()
    by_hand = sum(1 - np.exp(-((X[k, :, 0] - ref[k, 0]) / 0.4) ** 2 - ((X[k, :, 2] - ref[k, 2]) / 0.8) ** 2)
                  for k in range(task.n_steps))
    np.testing.assert_allclose(total.detach().numpy(), by_hand, rtol=1e-12)


def _feed(sched, costs, std=1.0):
    for c in costs:
        sched.update(c, std)
        if sched.stop:
            break
    return sched


def test_schedule_on_synthetic_costs():
    cfg = PolicyOptConfig(max_steps=10_000, lr=0.01, lr_min=0.0025, min_steps=20, n_s=30, sigma_s=0.08,
                          p_dropout=0.25, p_dropout_reduction=0.125)
    flat = _feed(PlateauSchedule(cfg), [5.0] * 10_000)
    # plateaus at steps 50, 80, 110: lr 0.005, 0.0025, 0.00125 (< lr_min: stop)
    assert [e["step"] for e in flat.events] == [50, 80, 110]
    assert [e["lr"] for e in flat.events] == pytest.approx([0.005, 0.0025, 0.00125])
    assert [e["p_dropout"] for e in flat.events] == pytest.approx([0.125, 0.0, 0.0])
    assert flat.stop and flat.steps == 110
    steep = _feed(PlateauSchedule(cfg), list(np.linspace(100, 0, 300)), std=0.01)
    assert not steep.events and steep.lr == 0.01
    capped = _feed(PlateauSchedule(dataclasses.replace(cfg, max_steps=40)), [1.0] * 100)
    assert capped.stop and capped.steps == 40 and not capped.events
    # a decline of 0.01 per step with standard error 0.02: 0.5 SE per step keeps |s| above σ_s = 0.08
    # after min_steps (no plateau in SE units); in raw cost units |s| <= 0.01: plateaus as when flat
    slow = list(5.0 - 0.01 * np.arange(400))
    assert not _feed(PlateauSchedule(cfg), slow, std=0.02).events
    raw = _feed(PlateauSchedule(cfg), slow, std=1.0)  # the same decline in units of a larger error: plateaus
    assert [e["step"] for e in raw.events] == [50, 80, 110] and raw.stop


def test_stall_stop_on_synthetic_costs():
    stall = StallStop(steps=100, tol=0.005, spread=0.02)
    cfg = PolicyOptConfig(max_steps=5000, min_steps=50, n_s=10_000, stall=stall)
    # converging: 10 + 5·exp(-j/20) gains < 0.05 over 100 steps once 5·exp(-(j-100)/20) < 0.05, j ≈ 192
    j = np.arange(5000)
    f = 10 + 5 * np.exp(-j / 20)
    conv = _feed(PlateauSchedule(cfg), list(f))
    expect = next(k + 1 for k in range(100, 5000) if f[k - 100] - f[k] < 0.005 * f[k])
    assert conv.stop and conv.steps == expect and conv.events[-1]["stall"]
    # a lucky early best (9.0) and then a long plateau at 11 (median 22 % above it), then a drop:
    # the plateau must not stop it (the swing-up is found later)
    plateau = [13.0] * 20 + [9.0] + [11.0] * 600 + list(9.0 - np.linspace(0, 1, 200)) + [8.0] * 300
    pl = _feed(PlateauSchedule(cfg), plateau)
    assert pl.steps > 821 and pl.stop and pl.events[-1]["stall"]
    # a flat plateau at the best is converged: stops once min_steps and the window have passed
    flat = _feed(PlateauSchedule(cfg), [5.0] * 1000)
    assert flat.steps == 101 and flat.stop
    # off by default
    assert not _feed(PlateauSchedule(dataclasses.replace(cfg, stall=None)), [5.0] * 1000).stop
    # with the success gate: converged but predicted to fail -> keeps going; predicted to succeed -> stops
    gated = dataclasses.replace(cfg, stall=dataclasses.replace(stall, min_success=0.9))
    sched = PlateauSchedule(gated)
    for q in [0.5] * 400 + [0.95] * 10:
        sched.update(5.0, 1.0, q)
        if sched.stop:
            break
    assert sched.steps == 401 and sched.events[-1]["stall"]
    never = PlateauSchedule(gated)
    for _ in range(1000):
        never.update(5.0, 1.0)  # no quality given: the gate stays shut
    assert not never.stop
    # a callable gate is evaluated only while the other conditions hold, at most every gate_every steps
    calls = []

    def lazy():
        calls.append(sched.steps)
        return 0.95 if len(calls) >= 3 else 0.5

    sched = PlateauSchedule(dataclasses.replace(gated, stall=dataclasses.replace(gated.stall, gate_every=25)))
    for c in [9.0] * 50 + list(9.0 - np.linspace(0, 4, 100)) + [5.0] * 1000:  # converged from step ~250
        sched.update(c, 1.0, lazy)
        if sched.stop:
            break
    first = calls[0]
    assert first > 150 and calls == [first, first + 25, first + 50] and sched.stop and sched.steps == first + 50
    assert sched.gate_evaluations == 3
    with pytest.raises(ConfigError, match="common_random_numbers"):
        PolicyOptConfig(stall=StallStop(steps=5, gate="dropout-free"))
    with pytest.raises(ConfigError, match="stall.gate"):
        StallStop(steps=5, gate="always")
    for bad in ({"gate_every": 0}, {"min_success": 1.5}, {"steps": 0}, {"tol": -1.0}):
        with pytest.raises(ConfigError, match="stall"):
            StallStop(**{"steps": 5, **bad})
    with pytest.raises(ConfigError, match="StallStop"):
        PolicyOptConfig(stall=200)


def test_policy_opt_settings_saved_in_the_flat_form_of_earlier_releases_still_load():
    flat = {**{k: v for k, v in dataclasses.asdict(PolicyOptConfig()).items() if k not in ("stall", "paths")},
            "monitor_units": "sem", "stall_steps": 200, "stall_tol": 0.005, "stall_spread": 0.02,
            "stall_min_success": 0.9, "stall_gate": "step", "stall_gate_every": 20, "stall_anneal": False,
            "sampling": "paths", "n_path_features": 64}
    cfg = policy_opt_from_dict(flat)
    assert cfg.stall == StallStop(steps=200, min_success=0.9) and cfg.paths == PathSampling(n_features=64)
    assert policy_opt_from_dict({**flat, "stall_steps": None, "sampling": "per-step"}).stall is None
    assert policy_opt_from_dict(dataclasses.asdict(cfg)) == cfg  # the current form round-trips
    for removed, value in (("monitor_units", "cost"), ("stall_anneal", True)):
        with pytest.raises(ConfigError, match=removed):
            policy_opt_from_dict({**flat, removed: value})


def test_rbf_policy_equals_the_direct_formula_and_masks_apply():
    """u = u_max tanh(Σ_i w_i m_i exp(-½ |(φ(x) - c_i)/ℓ|²) / u_max), φ = [p, ṗ, θ̇, cos θ, sin θ],
    with the (P, n, d) difference tensor written out in numpy."""
    p = plants.MCPilcoCartPole()
    policy = RBFPolicy(p.states, 7.0, RBFPolicyConfig(n_basis=30), generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        policy.log_lengthscales.copy_(torch.linspace(-0.5, 0.5, 5))
    x = torch.randn(9, 4, generator=torch.Generator().manual_seed(4)) * 2
    mask = (torch.rand(9, 30, generator=torch.Generator().manual_seed(5)) > 0.3).double() / 0.7
    xn = x.numpy()
    phi = np.column_stack([xn[:, 0], xn[:, 1], xn[:, 3], np.cos(xn[:, 2]), np.sin(xn[:, 2])])
    c = policy.centers.detach().numpy()
    ell = np.exp(policy.log_lengthscales.detach().numpy())
    act = np.exp(-0.5 * (((phi[:, None, :] - c[None]) / ell) ** 2).sum(-1))
    w = policy.weights.detach().numpy()
    for m in (None, mask):
        a = act if m is None else act * m.numpy()
        expected = 7.0 * np.tanh(a @ w.T / 7.0)
        got = policy(x, dropout_mask=m).detach().numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)


def test_rbf_policy_state_scales_divide_the_named_states():
    """A policy with state_scales (ṗ / 2, θ̇ / 8) equals the unscaled policy (same generator, same
    parameters) evaluated on the states divided by hand; bad scales and names raise."""
    p = plants.MCPilcoCartPole()
    cfg = RBFPolicyConfig(n_basis=12, state_scales=(("p_dot", 2.0), ("theta_dot", 8.0)))
    scaled = RBFPolicy(p.states, 7.0, cfg, generator=torch.Generator().manual_seed(3))
    plain = RBFPolicy(p.states, 7.0, RBFPolicyConfig(n_basis=12), generator=torch.Generator().manual_seed(3))
    x = torch.randn(9, 4, generator=torch.Generator().manual_seed(4)) * 5
    x_by_hand = x.clone()
    x_by_hand[:, 1] /= 2.0
    x_by_hand[:, 3] /= 8.0
    torch.testing.assert_close(scaled(x), plain(x_by_hand), rtol=1e-12, atol=1e-12)
    assert not torch.allclose(scaled(x), plain(x))
    # the saved config round-trips through JSON (lists of lists) to the same frozen config
    assert RBFPolicyConfig(**json.loads(json.dumps(dataclasses.asdict(cfg)))) == cfg
    with pytest.raises(UnknownNameError, match="x_dot"):
        RBFPolicy(p.states, 7.0, RBFPolicyConfig(state_scales=(("x_dot", 2.0),)),
                  generator=torch.Generator().manual_seed(0))
    with pytest.raises(ConfigError, match="angle"):
        RBFPolicy(p.states, 7.0, RBFPolicyConfig(state_scales=(("theta", 2.0),)),
                  generator=torch.Generator().manual_seed(0))
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="p_dot"):
            RBFPolicyConfig(state_scales=(("p_dot", bad),))
    with pytest.raises(ConfigError, match="twice"):
        RBFPolicyConfig(state_scales=(("p_dot", 2.0), ("p_dot", 3.0)))
    with pytest.raises(ConfigError, match="pairs"):
        RBFPolicyConfig(state_scales=("p_dot",))


def test_dropout_only_in_training():
    p = plants.MCPilcoCartPole()
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=20), generator=torch.Generator().manual_seed(0))
    x = torch.randn(5, 4, generator=torch.Generator().manual_seed(1))
    policy.p_dropout = 0.5
    policy.train()
    a, b = policy(x), policy(x)
    assert not torch.allclose(a, b)
    policy.eval()
    torch.testing.assert_close(policy(x), policy(x))
    from controlkit.controllers.policy import PolicyController

    policy.train()
    ctrl = PolicyController(policy, 0.05)
    ctrl.reset()
    u1, u2 = ctrl(0.0, x[0].numpy()), ctrl(0.0, x[0].numpy())
    assert np.array_equal(u1, u2) and not policy.training
    assert np.all(np.abs(policy(x).detach().numpy()) <= 10.0)


def test_particle_filter_matches_numpy_filter():
    p = plants.MCPilcoCartPole()
    m = MeasurementModel(p.states, ["p", "theta"], noise_std=0.0)
    f = DifferentiatingFilter.finite_difference_lowpass(m, 1 / 30, 7.5, 1)
    pf = BatchedDifferentiatingFilter(f, [0, 2], [1, 3], np.zeros(2))
    X = np.cumsum(np.random.default_rng(0).normal(0, 0.1, (20, 4)), axis=0)
    f.reset(X[0])
    z = pf.reset(torch.tensor(X[:1, [0, 2]]))
    for k in range(20):
        ref = f.update(X[k, [0, 2]])
        est, z = pf.step(z, torch.tensor(X[k : k + 1]), torch.zeros(1, 2))
        np.testing.assert_allclose(est[0].numpy(), ref, rtol=1e-12, atol=1e-12)


def test_particle_kalman_matches_the_plant_kalman_filter():
    p = plants.MCPilcoCartPole()
    m = MeasurementModel(p.states, ["p", "theta"], noise_std=(3e-3, 4e-3))
    kf = KinematicKalmanFilter(m, 1 / 30, accel_std=(10.0, 30.0), v0_std=0.1)
    pk = BatchedKinematicKalman(kf, 25)
    rng = np.random.default_rng(1)
    X = np.cumsum(rng.normal(0, 0.1, (25, 3, 4)), axis=0)  # 3 particles
    E = rng.standard_normal((25, 3, 2))
    z = pk.reset(torch.tensor(X[0][:, [0, 2]]))
    refs = []
    for i in range(3):
        kf.reset(X[0, i])
        refs.append([kf.update(X[k, i, [0, 2]] + m.noise_std * E[k, i]) for k in range(25)])
    for k in range(25):
        est, z = pk.step(z, torch.tensor(X[k]), torch.tensor(E[k]))
        for i in range(3):
            np.testing.assert_allclose(est[i].numpy(), refs[i][k], rtol=1e-10, atol=1e-12)
    with pytest.raises(IndexError):
        pk.step(z, torch.tensor(X[0]), torch.tensor(E[0]))


def _run(tmp, name="cartpole-se-p2", trials=2, resume=False, seed=3):
    sim, task, trainer = build(name, smoke_run=True, n_trials=trials)
    return trainer.fit(sim, task, seed=seed, run_dir=tmp, resume=resume, progress=False)[1]


def _strip(trials):
    return [{k: v for k, v in t.items() if not k.endswith("_s") or k == "interaction_s"} for t in trials]


def test_seeded_runs_are_bit_identical(tmp_path):
    a = _run(tmp_path / "a")
    b = _run(tmp_path / "b")
    assert _strip(a.trials) == _strip(b.trials)
    for (ka, va), (kb, vb) in zip(a.policy.state_dict().items(), b.policy.state_dict().items()):
        assert ka == kb and torch.equal(va, vb)
    c = _run(tmp_path / "c", seed=4)
    assert _strip(c.trials) != _strip(a.trials)


def test_resume_after_crash_equals_uninterrupted(tmp_path):
    full = _run(tmp_path / "full", trials=2)
    part = _run(tmp_path / "crash", trials=1)
    assert len(part.trials) == 1
    # a crash in the middle of trial 1 leaves a half-written directory behind
    (tmp_path / "crash" / "trial_01").mkdir()
    (tmp_path / "crash" / "trial_01" / "policy.pt").write_bytes(b"garbage")
    resumed = _run(tmp_path / "crash", trials=2, resume=True)
    assert _strip(resumed.trials) == _strip(full.trials)
    for va, vb in zip(full.policy.state_dict().values(), resumed.policy.state_dict().values()):
        assert torch.equal(va, vb)
    summary = json.loads((tmp_path / "crash" / "summary.json").read_text())
    assert [t["trial"] for t in summary["trials"]] == [0, 1]


def _limited_count(traj, i, limit):
    """Transitions of ``traj`` in which state ``i`` reaches ``limit`` at either end, one by one."""
    return sum(abs(traj.y[k, i]) >= limit or abs(traj.y[k + 1, i]) >= limit for k in range(traj.n_steps))


def test_data_limits_leave_out_exactly_the_transitions_that_reach_them(tmp_path):
    """A run with ``data_limits`` on the cart position fits its GP on the transitions that stay inside
    them, counts those left out per rollout, and explores exactly as the unlimited run does."""
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=1)
    free = trainer.fit(sim, task, seed=3, run_dir=tmp_path / "free", progress=False)[1]
    expl = Trajectory.load(tmp_path / "free" / "exploration.npz")
    limit = float(np.quantile(np.abs(expl.y[:, 0]), 0.6))  # about half the transitions reach it
    cfg = dataclasses.replace(trainer.config, data_limits=(("p", limit),))
    res = MCPilco(cfg, success=trainer.success).fit(sim, task, seed=3, run_dir=tmp_path / "lim", progress=False)[1]
    assert free.trials[0]["left_out"] == 0
    assert np.array_equal(Trajectory.load(tmp_path / "lim" / "exploration.npz").y, expl.y)
    summary = json.loads((tmp_path / "lim" / "summary.json").read_text())
    n_expl = _limited_count(expl, 0, limit)
    n_roll = _limited_count(res.rollouts[0], 0, limit)
    assert 0 < n_expl < expl.n_steps and summary["exploration_left_out"] == n_expl
    assert res.trials[0]["left_out"] == n_roll
    X, _, Xn = TransitionDataset.load(tmp_path / "lim" / "trial_00" / "data.npz").arrays()
    assert len(X) == expl.n_steps + res.rollouts[0].n_steps - n_expl - n_roll
    assert np.all(np.abs(X[:, 0]) < limit) and np.all(np.abs(Xn[:, 0]) < limit)
    # a limit that every transition reaches, a state the plant does not have, malformed pairs
    with pytest.raises(ConfigError, match="every transition"):
        MCPilco(dataclasses.replace(cfg, data_limits=(("p", 1e-12),))).fit(sim, task, seed=3, progress=False)
    with pytest.raises(UnknownNameError, match="cart"):
        MCPilco(dataclasses.replace(cfg, data_limits=(("cart", 1.0),))).fit(sim, task, seed=3, progress=False)
    for bad, match in (((("x", 0.0),), "positive"), ((("x", 1.0), ("x", 2.0)), "twice"), ((("x",),), "pairs"),
                       ((("x", float("nan")),), "positive")):
        with pytest.raises(ConfigError, match=match):
            MCPilcoConfig(data_limits=bad)
    # Scenario 5's preset leaves out the slider's stops in both schedules; Scenario 1 keeps every transition
    for fast_run in (False, True):
        assert build("mujoco-cartpole", fast_run=fast_run)[2].config.data_limits == (("x", 4.9),)
    assert build("cartpole-se-p2", fast_run=True)[2].config.data_limits == ()
    assert MCPilcoConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_load_and_apply_reproduces_saved_rollout(tmp_path):
    res = _run(tmp_path / "r", trials=1)
    ctrl, _ = load_policy(tmp_path / "r")
    tr = Trajectory.load(tmp_path / "r" / "trial_00" / "rollout.npz")
    ctrl.reset()
    U = np.array([ctrl(tr.t[k], tr.y[k]) for k in range(tr.n_steps)])
    np.testing.assert_array_equal(U, tr.u)
    sim, task, _ = build("cartpole-se-p2", smoke_run=True)
    X = sim.simulate(tr.x[0], U)
    np.testing.assert_allclose(X, tr.x, rtol=1e-12, atol=1e-14)
    assert float(np.sum(task.cost.numpy(X[:-1], U))) == pytest.approx(res.trials[0]["rollout_cost"], rel=1e-12)


@pytest.mark.parametrize("scenario", sorted(PRESETS))
def test_smoke_each_scenario_from_the_cli(scenario, tmp_path, capsys):
    out = tmp_path / scenario
    assert main(["mcpilco", scenario, "--seed", "1", "--out", str(out), "--smoke", "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["scenario"] == scenario and s["seed"] == 1 and len(s["trials"]) == 2
    for t in s["trials"]:
        for key in ("particle_cost", "rollout_cost", "success", "interaction_s", "fit_s", "policy_s", "policy_steps"):
            assert key in t
        assert np.isfinite(t["particle_cost"]) and np.isfinite(t["rollout_cost"])
    assert (out / "plots" / "cost_per_step.png").exists()
    assert main(["mcpilco", scenario, "--seed", "1", "--out", str(out), "--smoke", "--quiet"]) == 2


def test_cli_exploration_override_reaches_the_run(tmp_path):
    out = tmp_path / "sin"
    args = ["mcpilco", "cartpole-se-p2", "--seed", "1", "--smoke", "--quiet", "--trials", "1"]
    assert main([*args, "--out", str(out), "--exploration", "sinusoids"]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["exploration"] == "sinusoids"
    u = np.load(out / "exploration.npz")["u"][:, 0]
    # smooth: uniform draws on [-10, 10] have E|du| = 20/3
    assert np.all(np.abs(u) <= 10.0) and np.mean(np.abs(np.diff(u))) < 3.0
    # argparse's choices: one line, exit status 2
    assert main([*args, "--out", str(tmp_path / "bad"), "--exploration", "chirp"]) == 2
    assert not (tmp_path / "bad").exists()


def test_cli_drop_inputs_reaches_the_gp(tmp_path, capsys):
    """--drop-inputs p: the run's config and its saved GP leave the cart position out, and the GP's
    prediction does not move with p (a translation-invariant model); an unknown state is an error."""
    out = tmp_path / "nop"
    args = ["mcpilco", "cartpole-se-p2", "--seed", "1", "--smoke", "--quiet", "--trials", "1"]
    assert main([*args, "--out", str(out), "--drop-inputs", "p"]) == 0
    assert json.loads((out / "config.json").read_text())["config"]["drop_inputs"] == ["p"]
    model = GPDynamicsModel.load(out / "trial_00" / "gp")
    x = torch.tensor([[0.0, 0.3, 2.0, -1.0], [0.7, 0.3, 2.0, -1.0]], dtype=torch.float64)
    mean, var = model.predict(x, torch.full((2, 1), 1.5, dtype=torch.float64))
    torch.testing.assert_close((mean - x)[0], (mean - x)[1], rtol=0, atol=1e-12)  # same increment at both p
    torch.testing.assert_close(var[0], var[1], rtol=0, atol=1e-12)
    assert main([*args, "--out", str(tmp_path / "bad"), "--drop-inputs", "cart"]) == 2
    assert "'cart'" in capsys.readouterr().err and not (tmp_path / "bad" / "summary.json").exists()


def test_cli_state_scales_reach_the_saved_policy(tmp_path, capsys):
    """--state-scales p_dot=2 theta_dot=8: the run's config and its saved policy divide those states
    (the policy equals an unscaled one fed the divided states); 'none' clears a preset's scales; a
    malformed pair or an unknown state exits 2 with one line and writes no run."""
    from controlkit.controllers.mcpilco.rundir import load_policy

    out = tmp_path / "scaled"
    args = ["mcpilco", "cartpole-se-p2", "--seed", "1", "--smoke", "--quiet", "--trials", "1"]
    assert main([*args, "--out", str(out), "--state-scales", "p_dot=2", "theta_dot=8"]) == 0
    assert json.loads((out / "config.json").read_text())["config"]["policy"]["state_scales"] == [
        ["p_dot", 2.0], ["theta_dot", 8.0]]
    _, policy = load_policy(out)
    plain = RBFPolicy(plants.MCPilcoCartPole().states, policy.squash.u_max.numpy(),
                      dataclasses.replace(policy.config, state_scales=()), generator=torch.Generator())
    plain.load_state_dict({k: v for k, v in policy.state_dict().items() if k != "state_inv_scale"})
    x = torch.tensor([[0.3, 1.0, 4.0, -12.0], [-0.2, 2.5, -1.0, 6.0]], dtype=torch.float64)
    with torch.no_grad():
        torch.testing.assert_close(policy(x), plain(x / torch.tensor([1.0, 2.0, 1.0, 8.0], dtype=torch.float64)),
                                   rtol=1e-12, atol=1e-12)
    assert build("mujoco-cartpole", fast_run=True, state_scales=())[2].config.policy.state_scales == ()
    for bad, cause in (("theta_dot", "STATE=S"), ("theta_dot=fast", "STATE=S"), ("cart=2", "'cart'"),
                       ("p_dot=0", "positive")):
        assert main([*args, "--out", str(tmp_path / "bad"), "--state-scales", bad]) == 2
        err = capsys.readouterr().err
        assert cause in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "bad" / "summary.json").exists()


def test_cli_data_limits_reach_the_run(tmp_path, capsys):
    """--data-limits p=0.09: the run's config holds the limit and its summary counts the transitions
    that reach it; 'none' clears a preset's limits; a malformed pair or an unknown state exits 2 with
    one line and writes no run."""
    out = tmp_path / "lim"
    args = ["mcpilco", "cartpole-se-p2", "--seed", "1", "--smoke", "--quiet", "--trials", "1"]
    assert main([*args, "--out", str(out), "--data-limits", "p=0.09"]) == 0
    assert json.loads((out / "config.json").read_text())["config"]["data_limits"] == [["p", 0.09]]
    summary = json.loads((out / "summary.json").read_text())
    expl = Trajectory.load(out / "exploration.npz")
    assert summary.get("exploration_left_out", 0) == _limited_count(expl, 0, 0.09)
    rollout = Trajectory.load(out / "trial_00" / "rollout.npz")
    assert summary["trials"][0]["left_out"] == _limited_count(rollout, 0, 0.09)
    assert summary.get("exploration_left_out", 0) + summary["trials"][0]["left_out"] > 0
    assert build("mujoco-cartpole", fast_run=True, data_limits=())[2].config.data_limits == ()
    for bad, cause in (("p", "STATE=L"), ("p=far", "STATE=L"), ("cart=1", "'cart'"), ("p=-1", "positive")):
        assert main([*args, "--out", str(tmp_path / "bad"), "--data-limits", bad]) == 2
        err = capsys.readouterr().err
        assert cause in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "bad" / "summary.json").exists()


def test_cli_symmetry_reaches_the_gp_and_the_compiled_step(tmp_path):
    """--symmetry odd: the run's config and saved GP are odd (mirrored inputs give negated outputs),
    and the compiled particle step through that GP equals the eager one up to rounding."""
    out = tmp_path / "odd"
    assert main(["mcpilco", "cartpole-se-p2", "--seed", "1", "--smoke", "--quiet", "--trials", "1",
                 "--out", str(out), "--symmetry", "odd"]) == 0
    assert json.loads((out / "config.json").read_text())["config"]["gp"]["symmetry"] == "odd"
    model = GPDynamicsModel.load(out / "trial_00" / "gp")
    x = torch.tensor([[0.1, 0.3, 2.0, -1.0], [-0.4, 1.0, 0.5, 2.0]], dtype=torch.float64)
    u = torch.tensor([[1.5], [-3.0]], dtype=torch.float64)
    mean, var = model.predict_outputs(x, u)
    mean_m, var_m = model.predict_outputs(-x, -u)
    assert float(mean.abs().max()) > 1e-3
    torch.testing.assert_close(mean_m, -mean, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(var_m, var, rtol=1e-12, atol=1e-12)
    assert main(["mcpilco", "cartpole-se-p2", "--smoke", "--out", str(tmp_path / "bad"), "--symmetry", "even"]) == 2
    case = _CompileCase(model)
    case.check()


def test_success_fraction_agrees_with_the_rollout_rule_and_gates_the_stop(tmp_path):
    crit = PRESETS["cartpole-se-p2"].success
    t = np.arange(61) * 0.05
    rng = np.random.default_rng(0)
    X = np.zeros((61, 6, 4))
    X[..., 2] = np.pi + rng.normal(0, 0.1, (61, 6))  # some particles leave the ±10° band
    X[..., 0] = rng.normal(0, 0.04, (61, 6))
    X[:, 0, 2] = -np.pi  # |θ| = π: upright through the other side counts (unwrapped θ)
    X[:, 0, 0] = 0.0
    per = [crit(Trajectory(t=t, x=X[:, i], u=np.zeros((60, 1)), state_names=("p", "p_dot", "theta", "theta_dot"),
                           input_names=("F",))) for i in range(6)]
    assert crit.fraction(t, X, ("p", "p_dot", "theta", "theta_dot")) == pytest.approx(np.mean(per))
    assert per[0] and not all(per)
    with pytest.raises(ShapeError):
        crit.fraction(t, X[:, :, :3], ("p", "p_dot", "theta", "theta_dot"))
    with pytest.raises(UnknownNameError, match="theta"):
        crit.fraction(t, X, ("p", "p_dot", "phi", "phi_dot"))
    # the trainer records the model-predicted success per step and needs a rule with fraction()
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=1)
    po = dataclasses.replace(trainer.config.policy_opt, stall=StallStop(steps=2, min_success=0.0), min_steps=1,
                             max_steps=6, common_random_numbers=True)
    trainer.config = dataclasses.replace(trainer.config, policy_opt=po, first_policy_opt=po)
    _, res = trainer.fit(sim, task, seed=0, run_dir=tmp_path / "run", progress=False)
    z = np.load(tmp_path / "run" / "trial_00" / "optimization.npz")
    assert len(z["model_success"]) == res.trials[0]["policy_steps"] and np.all((z["model_success"] >= 0)
                                                                                & (z["model_success"] <= 1))
    assert res.trials[0]["schedule_events"][-1].get("stall")  # gate 0: a flat smoke objective stops at once
    # the dropout-free gate: evaluated on demand on the deployed (dropout-free) policy, and logged
    po_free = dataclasses.replace(po, stall=StallStop(steps=2, gate="dropout-free", min_success=1.0), max_steps=8)
    trainer.config = dataclasses.replace(trainer.config, policy_opt=po_free, first_policy_opt=po_free)
    _, res = trainer.fit(sim, task, seed=0, run_dir=tmp_path / "run_free", progress=False)
    z = np.load(tmp_path / "run_free" / "trial_00" / "optimization.npz")
    checks = z["gate_checks"]
    assert len(z["model_success"]) == 0 and checks.shape[1] == 2 and len(checks) >= 1
    assert np.all((checks[:, 1] >= 0) & (checks[:, 1] <= 1)) and np.all(checks[:, 0] <= res.trials[0]["policy_steps"])
    stopped = any(e.get("stall") for e in res.trials[0]["schedule_events"])
    assert stopped == bool(np.any(checks[:, 1] >= 1.0))
    # the fraction is the dropout-free policy's, and the policy goes back to train mode
    pol = res.policy
    pol.train()
    pol.p_dropout = 0.9
    x0 = torch.as_tensor(task.initial_state.sample(np.random.default_rng(3), 16))
    eps = torch.randn(task.n_steps, 16, res.model.n_outputs, generator=torch.Generator().manual_seed(4),
                      dtype=torch.float64)
    tg, nm = np.arange(task.n_steps + 1) * task.dt, tuple(res.model.states.names)
    from controlkit.controllers.mcpilco.optimize import ParticleObjective, SuccessGate

    obj = ParticleObjective(res.model, pol, task, dataclasses.replace(po, n_particles=16), np.random.default_rng(3),
                            torch.Generator().manual_seed(4))
    obj.x0, obj.noise, obj.dyn = x0, eps, res.model  # the draw below, whatever the settings' own
    v = SuccessGate(trainer.success, obj, mode="dropout-free").value(None, 0)()
    assert pol.training
    pol.eval()
    with torch.no_grad():
        ref = trainer.success.fraction(tg, particle_rollout(res.model, pol, task, x0, noise=eps)[0].numpy(), nm)
    assert v == ref
    trainer.success = lambda traj: True
    with pytest.raises(ConfigError, match="fraction"):
        trainer.fit(sim, task, seed=0, progress=False)


@pytest.mark.parametrize("name", ["cartpole-pms", "cartpole-pms-kalman"])
def test_dropout_free_gate_with_online_estimators(tmp_path, name):
    # the gate's rollout runs the particles' online velocity estimator too (MC-PILCO4PMS)
    sim, task, trainer = build(name, smoke_run=True, n_trials=1)
    po = dataclasses.replace(trainer.config.policy_opt, stall=StallStop(steps=2, min_success=0.0, gate="dropout-free"),
                             min_steps=1, max_steps=6, common_random_numbers=True)
    trainer.config = dataclasses.replace(trainer.config, policy_opt=po, first_policy_opt=po)
    _, res = trainer.fit(sim, task, seed=0, run_dir=tmp_path / name, progress=False)
    checks = np.load(tmp_path / name / "trial_00" / "optimization.npz")["gate_checks"]
    assert len(checks) == 1 and res.trials[0]["schedule_events"][-1].get("stall")
    assert res.trials[0]["policy_steps"] == int(checks[0, 0]) < 6
    # the fast schedule uses it from trial 1 on and keeps the step gate on trial 0; it round-trips
    cfg = build(name, fast_run=True)[2].config
    assert cfg.policy_opt.stall.gate == "dropout-free" and cfg.first_policy_opt.stall.gate == "step"
    assert MCPilcoConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_cli_mcpilco_errors(tmp_path, capsys):
    assert main(["mcpilco", "segway", "--out", str(tmp_path / "x")]) == 2
    assert "unknown preset" in capsys.readouterr().err
    assert main(["mcpilco", "qube", "--out", str(tmp_path / "y"), "--trials", "0"]) == 2


def test_config_round_trip_and_checks():
    for name in ("cartpole-pms", "cartpole-pms-kalman"):
        cfg = PRESETS[name].config
        assert MCPilcoConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="online"):
        PMSConfig(online="ekf")
    with pytest.raises(ValueError, match="kalman_accel_std"):
        PMSConfig(online="kalman", kalman_accel_std=(1.0, 0.0))
    with pytest.raises(ValueError, match="p_dropout"):
        PolicyOptConfig(p_dropout=1.0)
    with pytest.raises(ValueError, match="n_trials"):
        MCPilcoConfig(n_trials=0)
    p = plants.MCPilcoCartPole()
    sim = Simulator(p, 0.05, measurement=MeasurementModel(p.states, ["p", "theta"]))
    with pytest.raises(ValueError, match="pms"):
        MCPilco(MCPilcoConfig()).fit(sim, plants.mcpilco_cartpole.swing_up_task(), progress=False)


def test_horizon_stages_equal_the_stages_run_by_hand():
    """A staged optimisation equals optimize_policy called by hand on the shorter tasks, then on the
    full one (same random streams), bit for bit; its merged log says which horizon each step used."""
    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.25)
    base = PolicyOptConfig(n_particles=4, max_steps=4, min_steps=1, n_s=2, common_random_numbers=True)
    staged = dataclasses.replace(base, horizon_stages=(0.1, 0.15), horizon_stage_steps=3)
    trainer = MCPilco(MCPilcoConfig())

    def policy():
        return RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))

    pol_a, rng_a, gen_a = policy(), np.random.default_rng(1), torch.Generator().manual_seed(2)
    log = trainer.optimize_policy(model, pol_a, task, staged, rng_a, gen_a)
    pol_b, rng_b, gen_b = policy(), np.random.default_rng(1), torch.Generator().manual_seed(2)
    stage = dataclasses.replace(base, max_steps=3, min_steps=3)
    by_hand = [trainer.optimize_policy(model, pol_b, dataclasses.replace(task, duration=h), stage, rng_b, gen_b)
               for h in (0.1, 0.15)]
    by_hand.append(trainer.optimize_policy(model, pol_b, task, base, rng_b, gen_b))
    for a, b in zip(pol_a.parameters(), pol_b.parameters(), strict=True):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(log["cost"], np.concatenate([r["cost"] for r in by_hand]))
    n_full = by_hand[-1]["steps"]
    assert log["steps"] == 6 + n_full
    np.testing.assert_array_equal(log["horizon_steps"], [2] * 3 + [3] * 3 + [5] * n_full)
    np.testing.assert_array_equal(log["stages"], [0, 3, 6])
    assert [e["horizon_steps"] for e in log["events"] if e.get("stage")] == [2, 3, 5]
    # round trip through the saved JSON, and bad settings
    cfg = dataclasses.replace(MCPilcoConfig(), policy_opt=staged)
    assert MCPilcoConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ConfigError, match="not shorter"):
        trainer.optimize_policy(model, policy(), task, dataclasses.replace(staged, horizon_stages=(0.1, 0.25)),
                                np.random.default_rng(0), torch.Generator().manual_seed(0))
    for bad in ((0.2, 0.1), (0.1, 0.1), (0.0,), (float("nan"),), ("a",)):
        with pytest.raises(ConfigError, match="horizon_stages"):
            PolicyOptConfig(horizon_stages=bad)
    with pytest.raises(ConfigError, match="adam"):
        PolicyOptConfig(horizon_stages=(0.1,), optimizer="lbfgs", common_random_numbers=True, p_dropout=0.0)
    with pytest.raises(ConfigError, match="horizon_stage_steps"):
        PolicyOptConfig(horizon_stage_steps=0)


def test_prior_scenario_uses_a_wrong_nominal_model(tmp_path):
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, prior=True)
    assert trainer.prior is not None
    assert trainer.prior.plant.params.pole_mass == 0.4 and sim.plant.params.pole_mass == 0.5
    _, res = trainer.fit(sim, task, seed=0, run_dir=tmp_path / "p", progress=False)
    assert len(res.trials) == 2 and np.isfinite(res.trials[-1]["rollout_cost"])


def test_lbfgs_option_needs_a_deterministic_objective_and_runs():
    with pytest.raises(ValueError, match="deterministic"):
        PolicyOptConfig(optimizer="lbfgs")
    po = PolicyOptConfig(optimizer="lbfgs", common_random_numbers=True, p_dropout=0.0, n_particles=8, max_steps=6)
    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.3)
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))
    trainer = MCPilco(MCPilcoConfig(policy_opt=po, first_policy_opt=po))
    log = trainer.optimize_policy(model, policy, task, po, np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert 1 <= log["steps"] <= 6 and log["cost"][-1] <= log["cost"][0]


def test_a_model_non_finite_for_every_policy_stops_the_optimisation_by_name(monkeypatch, caplog):
    """A model whose predictions are NaN whatever the policy (a fitted GP's cross-kernel once
    overflowed so) used to re-initialise the policy forever; MAX_REINITS re-initialisations at one
    step (3 here) now end the optimisation with a NonFiniteError that says so."""
    from controlkit.controllers.mcpilco import optimize
    from controlkit.core import NonFiniteError

    monkeypatch.setattr(optimize, "MAX_REINITS", 3)

    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.3)
    po = PolicyOptConfig(n_particles=4, max_steps=5, max_nan_resamples=1, compile=False)
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))
    real = type(model).predict_outputs
    monkeypatch.setattr(type(model), "predict_outputs", lambda self, x, u: tuple(t * np.nan for t in real(self, x, u)))
    calls = []
    reinit = policy.reinitialize

    def counted(gen):  # without the bound this would loop forever: fail after 10 instead of hanging
        calls.append(1)
        if len(calls) > 10:
            raise AssertionError("the re-initialisations are not bounded")
        reinit(gen)

    monkeypatch.setattr(policy, "reinitialize", counted)
    with pytest.raises(NonFiniteError, match="non-finite at step 0 through 3 policy re-initialisations"):
        MCPilco(MCPilcoConfig()).optimize_policy(model, policy, task, po, np.random.default_rng(0),
                                                 torch.Generator().manual_seed(0))
    assert sum("re-initialising" in r.message for r in caplog.records) == 3 == len(calls)


def test_keep_best_returns_the_lowest_deterministic_cost():
    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.3)
    po = PolicyOptConfig(common_random_numbers=True, p_dropout=0.0, n_particles=6, max_steps=25, lr=0.5,
                         min_steps=100, keep_best=True)
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))
    log = MCPilco(MCPilcoConfig()).optimize_policy(model, policy, task, po, np.random.default_rng(0),
                                                    torch.Generator().manual_seed(0))
    # the same common random numbers, drawn the same way
    rng, gen = np.random.default_rng(0), torch.Generator().manual_seed(0)
    x0 = torch.as_tensor(task.initial_state.sample(rng, 6))
    noise = torch.randn(task.n_steps, 6, model.n_outputs, generator=gen, dtype=torch.float64)
    with torch.no_grad():
        cost = particle_rollout(model, policy, task, x0, noise=noise)[2].mean()
    # the best recorded iterate, or the final one if that is better still
    assert float(cost) <= log["cost"].min() * (1 + 1e-12)
    assert float(cost) <= log["cost"][-1]


def test_function_sample_particles_in_a_run(tmp_path):
    """PathSampling: seeded runs stay bit-identical, differ from per-step draws, and the particle
    cost is that of a rollout through the drawn functions (checked by re-drawing them)."""
    def run(tmp, paths):
        sim, task, trainer = build("cartpole-se-p2", smoke_run=True, fast_run=True, n_trials=2)
        opt = dataclasses.replace(trainer.config.policy_opt, paths=paths)
        trainer.config = dataclasses.replace(trainer.config, policy_opt=opt)
        return trainer.fit(sim, task, seed=3, run_dir=tmp, progress=False)[1], task, opt

    a, task, opt = run(tmp_path / "a", PathSampling())
    b, _, _ = run(tmp_path / "b", PathSampling())
    c, _, _ = run(tmp_path / "c", None)
    assert _strip(a.trials) == _strip(b.trials)
    assert _strip(a.trials)[0] == _strip(c.trials)[0]  # trial 0 keeps first_policy_opt (per-step)
    assert a.trials[1]["particle_cost"] != c.trials[1]["particle_cost"]
    # an independent rollout through freshly drawn functions of the same model: a Monte Carlo estimate
    # of the same expectation as the trial's evaluation particles
    paths = a.model.draw_paths(2000, torch.Generator().manual_seed(9))
    x0 = torch.as_tensor(task.initial_state.sample(np.random.default_rng(9), 2000))
    with torch.no_grad():
        per = particle_rollout(paths, a.policy, task, x0)[2]
    sem = float(per.std()) / np.sqrt(2000) + a.trials[1]["particle_cost_std"] / np.sqrt(opt.n_particles)
    assert abs(float(per.mean()) - a.trials[1]["particle_cost"]) < 5 * sem
    with pytest.raises(ValueError, match="PathSampling"):
        PolicyOptConfig(paths="trajectory")
    with pytest.raises(ValueError, match="n_features"):
        PathSampling(n_features=0)


def test_fast_schedule_keeps_a_scenarios_cap_and_its_changes():
    """fast() keeps the Qube's 600-step cap and its horizon stages, and the Qube's fast_changes (lr 0.02)
    reach every trial; the cart-pole's fast schedule is as before (1500 steps, lr 0.02 then 0.01), with
    odd GPs; the MuJoCo cart-pole's also scales its policy's speeds and stages its later trials' horizon."""
    cfg = build("qube-saturating", fast_run=True)[2].config
    for po in (cfg.first_policy_opt, cfg.policy_opt):
        assert (po.max_steps, po.lr, po.lr_min, po.horizon_stages) == (600, 0.02, 0.005, (1.0, 1.5, 2.0, 2.5))
    assert cfg.policy.state_scales == (("theta_dot", 3.0), ("alpha_dot", 3.0))
    cp = build("cartpole-se-p2", fast_run=True)[2].config
    assert (cp.first_policy_opt.max_steps, cp.first_policy_opt.lr, cp.policy_opt.lr) == (1500, 0.02, 0.01)
    assert cp.policy_opt.horizon_stages == () and cp.policy.state_scales == ()
    # Scenarios 1's and 5's fast schedules learn odd GPs (their fast_gp_changes); the paper's settings,
    # the other scenarios and an explicit symmetry="none" keep the plain ones
    assert cp.gp.symmetry == "odd" and cfg.gp.symmetry == "none"
    assert build("cartpole-se-p2")[2].config.gp.symmetry == "none"
    assert build("cartpole-se", fast_run=True)[2].config.gp.symmetry == "none"
    assert build("mujoco-cartpole", fast_run=True)[2].config.gp.symmetry == "odd"
    assert build("mujoco-cartpole")[2].config.gp.symmetry == "none"
    # ...and Scenario 5's fast schedule scales the policy's speeds; its paper settings do not
    assert build("mujoco-cartpole", fast_run=True)[2].config.policy.state_scales == (("x_dot", 1.2), ("theta_dot", 3.0))
    assert build("mujoco-cartpole")[2].config.policy.state_scales == ()
    # ...and runs the Qube's horizon curriculum from its second trial on (200 steps a stage), not in its first
    mj = build("mujoco-cartpole", fast_run=True)[2].config
    assert (mj.policy_opt.horizon_stages, mj.policy_opt.horizon_stage_steps) == ((1.0, 1.5, 2.0, 2.5), 200)
    assert mj.first_policy_opt.horizon_stages == () and mj.policy_opt.lr == cp.policy_opt.lr
    assert build("mujoco-cartpole")[2].config.policy_opt.horizon_stages == ()
    assert build("cartpole-se-p2", fast_run=True, symmetry="none")[2].config.gp.symmetry == "none"
    with pytest.raises(ConfigError, match="symmetry"):
        build("cartpole-se-p2", symmetry="even")


class _CompileCase:
    """A short dropout rollout of a 5-basis policy through ``model``, eager and compiled."""

    def __init__(self, model):
        from controlkit.controllers.mcpilco.particles import compiled_particle_step

        self.model = model
        self.task = task = plants.mcpilco_cartpole.swing_up_task(duration=0.25)
        self.policy = RBFPolicy(model.states, 10.0, RBFPolicyConfig(n_basis=5),
                                generator=torch.Generator().manual_seed(0))
        self.policy.train()
        g = torch.Generator().manual_seed(4)
        self.x0 = torch.tensor(np.random.default_rng(1).normal(0, 0.5, (6, 4)))
        self.noise = torch.randn(task.n_steps, 6, 2, generator=g)
        self.masks = (torch.rand(task.n_steps, 6, 5, generator=g) >= 0.25).double() / 0.75
        self.step, note = compiled_particle_step(model, self.policy, task)
        assert self.step is not None and note == ""

    def run(self, step):
        """States, inputs, per-particle costs and the policy's gradients."""
        self.policy.zero_grad()
        xs, us, per = particle_rollout(self.model, self.policy, self.task, self.x0, noise=self.noise,
                                       dropout_masks=self.masks, step=step)
        per.mean().backward()
        return [xs.detach(), us.detach(), per.detach()] + [q.grad.clone() for q in self.policy.parameters()]

    def check(self):
        """The compiled step equals the eager one up to rounding; returns the eager results."""
        eager, fused = self.run(None), self.run(self.step)
        for a, b in zip(eager, fused, strict=True):
            torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-12)
        return eager


def test_compiled_particle_step_equals_the_eager_rollout_after_refits_and_updates():
    """torch.compile's fused step gives the eager rollout's states, costs and policy gradients up to
    rounding, and still does after the model is refitted on more data (a new training-set size) and
    the policy's parameters change in place (no stale compiled constants)."""
    p, model = _tiny_model()
    case = _CompileCase(model)
    policy, task, x0, noise, step = case.policy, case.task, case.x0, case.noise, case.step
    first = case.check()
    sim = Simulator.reference(p)
    U = np.random.default_rng(5).uniform(-10, 10, (25, 1))
    X = sim.simulate(np.full(4, 0.1), U)
    model.fit(X[:-1], U, X[1:])  # 25 points instead of 15
    with torch.no_grad():
        policy.weights.mul_(1.5)
    second = case.check()
    assert not torch.allclose(first[2], second[2])  # the refit and the new weights did change the rollout
    with pytest.raises(ValueError, match="full-state"):
        particle_rollout(model, policy, task, x0, noise=noise, step=step, pms=object())


def test_compiled_particle_step_with_a_physics_prior_runs_the_casadi_call_eagerly():
    """A prior's CasADi call inside the fused step: dynamo leaves it to eager PyTorch (a graph break),
    and the step still equals the eager rollout."""
    from controlkit.core import DiscretizationSpec
    from controlkit.models import PhysicsPrior

    p = plants.MCPilcoCartPole()
    sim = Simulator.reference(p)
    U = np.random.default_rng(0).uniform(-10, 10, (15, 1))
    X = sim.simulate(np.zeros(4), U)
    prior = PhysicsPrior(plants.MCPilcoCartPole.from_variant(None, pole_mass=0.4), DiscretizationSpec(dt=0.05))
    model = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                            GPConfig(kernel=KernelConfig(kind="se"), max_iters=10), prior=prior).fit(X[:-1], U, X[1:])
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        _CompileCase(model).check()
    traced = [str(w.message).splitlines()[0] for w in seen if "does not know how to trace" in str(w.message)]
    assert not traced, traced  # dynamo was left out of the CasADi call, not made to trace into it


def test_compile_option_in_the_trainer_and_where_it_does_not_apply():
    from controlkit.controllers.mcpilco.particles import compiled_particle_step
    from controlkit.core import SaturatingTrackingCost

    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.2)
    po = PolicyOptConfig(n_particles=4, max_steps=3, min_steps=1, n_s=2, common_random_numbers=True, compile=True)
    trainer = MCPilco(MCPilcoConfig(policy_opt=po))
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))
    log = trainer.optimize_policy(model, policy, task, po, np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert log["compiled"] and log["compile_note"] == "" and log["steps"] == 3
    # the same run without compile: the same costs up to rounding
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))
    eager = trainer.optimize_policy(model, policy, task, dataclasses.replace(po, compile=False),
                                    np.random.default_rng(0), torch.Generator().manual_seed(0))
    assert not eager["compiled"]
    np.testing.assert_allclose(log["cost"], eager["cost"], rtol=1e-9)
    # a time-varying cost and a tracking policy are not fused, and say why
    ref = np.zeros((task.n_steps + 1, 4))
    tracking = dataclasses.replace(task, cost=SaturatingTrackingCost(4, 1, lengthscales=[1, np.inf, 1, np.inf],
                                                                     reference=ref))
    assert compiled_particle_step(model, policy, tracking) == (None, "the stage cost depends on the step")
    tp = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=3, tracking=True), reference=ref,
                   generator=torch.Generator().manual_seed(0))
    assert "tracks a reference" in compiled_particle_step(model, tp, task)[1]
    assert "estimator state" in compiled_particle_step(model, policy, task, pms=object())[1]
    with pytest.raises(ConfigError, match="compile"):
        PolicyOptConfig(compile="yes")
    # the scenarios' switch reaches every trial's settings and round-trips through the saved JSON
    # the fast schedule compiles, the paper's and the smoke settings do not, unless told
    def flags(**kw):
        c = build("cartpole-se-p2", **kw)[2].config
        return c.first_policy_opt.compile, c.policy_opt.compile

    assert flags(fast_run=True) == (True, True) and flags(fast_run=True, compile=False) == (False, False)
    assert flags() == (False, False) and flags(compile=True) == (True, True)
    assert flags(fast_run=True, smoke_run=True) == (False, False)
    cfg = build("cartpole-se-p2", fast_run=True)[2].config
    assert MCPilcoConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_a_failing_compiled_step_falls_back_to_eager_and_says_so(monkeypatch, caplog):
    """Without a working compiler (simulated: the compiled step raises) the trial goes on eagerly,
    with the same costs as an eager run, and the log and the trial's record say why."""
    import controlkit.controllers.mcpilco.trainer as tr

    def broken(fn):
        def call(*a, **k):
            raise RuntimeError("InvalidCxxCompiler: no working C++ compiler found\nmore")

        return call

    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.2)
    po = PolicyOptConfig(n_particles=4, max_steps=3, min_steps=1, n_s=2, common_random_numbers=True, compile=True)
    trainer = MCPilco(MCPilcoConfig(policy_opt=po))

    def run(cfg):
        policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))
        return trainer.optimize_policy(model, policy, task, cfg, np.random.default_rng(0),
                                       torch.Generator().manual_seed(0))

    eager = run(dataclasses.replace(po, compile=False))
    monkeypatch.setattr(tr.torch, "compile", broken)
    with caplog.at_level("WARNING"):
        log = run(po)
    assert not log["compiled"] and "failed at step 0 (RuntimeError: InvalidCxxCompiler" in log["compile_note"]
    assert "eager steps from there" in caplog.text
    np.testing.assert_array_equal(log["cost"], eager["cost"])


def test_presets_are_data_whose_schedule_layer_changes_only_what_it_names():
    from controlkit.controllers.mcpilco.presets import apply_schedule_changes, parse_presets

    base = {"base": {"b": {"n_trials": 3, "policy": {"n_basis": 20}, "policy_opt": {"max_steps": 50}}}}
    p = parse_presets({**base, "preset": {"x": {"scenario": "qube/swing-up", "base": "b", "n_trials": 4,
                                                "fast": {"gp": {"symmetry": "odd"},
                                                         "later_policy_opt": {"lr": 0.03}}}}})["x"]
    assert p.config.n_trials == 4 and p.config.policy.n_basis == 20 and p.config.policy_opt.max_steps == 50
    changed = apply_schedule_changes(p.config, p.fast)
    assert changed.gp.symmetry == "odd" and changed.policy_opt.lr == 0.03
    assert changed.first_policy_opt == p.config.first_policy_opt  # "later" leaves trial 0 alone
    assert dataclasses.replace(changed, gp=p.config.gp, policy_opt=p.config.policy_opt) == p.config
    with pytest.raises(ConfigError, match="unknown base"):
        parse_presets({"preset": {"y": {"scenario": "qube/swing-up", "base": "nope"}}})
    with pytest.raises(ConfigError, match="unknown fast section"):
        parse_presets({"preset": {"y": {"scenario": "qube/swing-up", "fast": {"gps": {}}}}})
    # the run's own fields: only what is named changes; sections and unknown names are refused
    keep = {"config": {"keep_previous": True}}
    q = parse_presets({"preset": {"z": {"scenario": "qube/swing-up", "fast": keep}}})["z"]
    assert not q.config.keep_previous
    assert apply_schedule_changes(q.config, q.fast) == dataclasses.replace(q.config, keep_previous=True)
    for bad, msg in (({"gp": {}}, "sections of their own"), ({"keep_prev": True}, "not MCPilcoConfig fields")):
        with pytest.raises(ConfigError, match=msg):
            apply_schedule_changes(q.config, dataclasses.replace(q.fast, config=bad))
    assert list(PRESETS)[:2] == ["cartpole-se-p2", "cartpole-se"]  # the shipped file's order


def test_the_dropout_free_rollout_runs_the_particles_estimator_on_its_fixed_noise_and_restores_train_mode():
    """`dropout_free_rollout` (the trial's particle evaluation and the dropout-free gate): the policy
    without dropout, on the fixed GP and measurement noise, seeing the positions filtered inside each
    particle (MC-PILCO4PMS); the same as `particle_rollout` in eval mode, not the full-state rollout."""
    from controlkit.controllers.mcpilco.particles import dropout_free_rollout

    p, model = _tiny_model()
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.5)
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=5), generator=torch.Generator().manual_seed(0))
    policy.p_dropout = 0.5
    policy.train()
    m = MeasurementModel(p.states, ["p", "theta"], noise_std=0.0)
    pms = BatchedDifferentiatingFilter(DifferentiatingFilter.finite_difference_lowpass(m, 0.05, 5.0, 1), [0, 2], [1, 3],
                                       np.full(2, 0.05))
    g = torch.Generator().manual_seed(1)
    P, T = 8, task.n_steps
    x0 = torch.zeros(P, 4) + 0.1 * torch.randn(P, 4, generator=g)
    noise, pms_noise = torch.randn(T, P, 2, generator=g), torch.randn(T, P, 2, generator=g)
    xs, per = dropout_free_rollout(model, policy, task, x0, noise, pms, pms_noise)
    assert policy.training  # restored
    policy.eval()
    with torch.no_grad():
        ref_x, _, ref = particle_rollout(model, policy, task, x0, None, noise=noise, pms=pms, pms_noise=pms_noise)
        full = particle_rollout(model, policy, task, x0, None, noise=noise)[2]
        other = particle_rollout(model, policy, task, x0, None, noise=noise, pms=pms, pms_noise=0 * pms_noise)[2]
    torch.testing.assert_close(xs, ref_x, rtol=0, atol=0)
    torch.testing.assert_close(per, ref, rtol=0, atol=0)
    assert not torch.allclose(per, full) and not torch.allclose(per, other)  # the estimator and its noise count
    again = dropout_free_rollout(model, policy, task, x0, noise, pms, pms_noise)[1]
    assert not policy.training and torch.equal(again, per)  # eval mode stays eval; the same numbers
