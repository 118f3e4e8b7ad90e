"""Sampling MPC: optimisers on known minima, exact budgets, NaN handling, the plant in torch, closed loops."""

import math

import numpy as np
import pytest
import torch

from controlkit.controllers.registry import load_controller
from controlkit.controllers.sampling import OPTIMIZERS, PlantPredictor, SamplingMPC, make_optimizer, sequence_costs
from controlkit.controllers.sampling.mpc import _interpolation
from controlkit.core import Constraints, DiscretizationSpec, FixedState, QuadraticCost, Task
from controlkit.metrics import evaluate
from controlkit.rollout import rollout
from controlkit.scenarios import build
from controlkit.testing import DoubleIntegrator

H = 4
TARGET = torch.tensor([[0.3], [-0.4], [0.1], [0.6]], dtype=torch.float64)


def _quadratic(c):
    return lambda U: ((U - c) ** 2).sum((1, 2))


# tolerances on the final cost: the samplers' accuracy after 3000 evaluations in 4 dimensions
TOL = {"random": 0.1, "cem": 1e-3, "mppi": 2e-3, "mppi-best": 5e-3, "abc": 0.02, "cannon": 1e-3}
# MPPI in 5 rounds: one round's weighted mean moves only about one noise radius from the warm start
OPTIONS = {"mppi": {"iterations": 5}, "mppi-best": {"iterations": 5, "select": "best"}}


@pytest.mark.parametrize("name", [*sorted(OPTIMIZERS), "mppi-best"])
def test_optimiser_finds_a_quadratic_minimum_and_a_shifted_one_after_a_warm_start(name):
    opt = make_optimizer(name.split("-")[0], H, [-1.0], [1.0], budget=3000, **OPTIONS.get(name, {}))
    g = torch.Generator().manual_seed(0)
    res = opt.minimize(_quadratic(TARGET), None, g)
    assert res.cost < TOL[name]
    assert torch.allclose(res.U, TARGET, atol=2 * math.sqrt(TOL[name]))
    # the MPC shift: the minimiser moves one step; the warm start is the shifted solution
    shifted = torch.cat([TARGET[1:], torch.tensor([[0.2]], dtype=torch.float64)])
    init = torch.cat([res.U[1:], res.U[-1:]])
    J_init = float(_quadratic(shifted)(init.unsqueeze(0))[0])
    res2 = opt.minimize(_quadratic(shifted), init, g)
    if name != "mppi":  # every method but MPPI's mean evaluates its warm start and returns the best: never worse
        assert res2.cost <= J_init
    assert res2.cost < TOL[name]


@pytest.mark.parametrize("nu", [1, 2])
def test_mppi_applies_the_cost_weighted_mean_of_its_samples(nu):
    """One round, recomputed in numpy from the samples it scored: w ∝ exp(-(J - J_min) / (λ · spread))."""
    seen = []
    target = TARGET.repeat(1, nu) * torch.tensor([1.0, -0.5][:nu], dtype=torch.float64)

    def recording(U):
        J = _quadratic(target)(U)
        seen.append((U.numpy().copy(), J.numpy().copy()))
        return J

    lo, hi = [-1.0, -2.0][:nu], [1.0, 0.5][:nu]
    opt = make_optimizer("mppi", H, lo, hi, budget=200, temperature=0.1)
    res = opt.minimize(recording, None, torch.Generator().manual_seed(4))
    (U, J), (U_last, J_last) = seen
    assert U.shape == (199, H, nu) and U_last.shape == (1, H, nu)  # the mean takes the last evaluation
    w = np.exp(-(J - J.min()) / (0.1 * (J.max() - J.min())))
    mean = np.clip((w[:, None, None] * U).sum(0) / w.sum(), lo, hi)
    np.testing.assert_allclose(res.U.numpy(), mean, atol=1e-12)
    np.testing.assert_allclose(U_last[0], mean, atol=1e-12)
    assert res.cost == pytest.approx(float(J_last[0]))
    assert not np.allclose(mean, U[np.argmin(J)])  # here the mean is not the best sample


def test_mppi_rounds_and_the_weighted_mean_beat_the_best_sample_in_30_dimensions():
    """In 30 dimensions averaging cancels noise that the best of 1000 samples keeps: over 5 seeds the
    weighted mean after 5 rounds is better than after 1 round and than the best sample of 5 rounds."""
    Hd = 30
    target = 0.5 * torch.sin(torch.arange(Hd, dtype=torch.float64))[:, None]

    def mean_cost(**kw):
        opt = make_optimizer("mppi", Hd, [-1.0], [1.0], budget=1000, noise_std=0.1, temperature=0.05, **kw)
        return np.mean([opt.minimize(_quadratic(target), None, torch.Generator().manual_seed(s)).cost
                        for s in range(5)])

    J0 = float(_quadratic(target)(torch.zeros(1, Hd, 1, dtype=torch.float64))[0])  # the warm start's cost
    one, five, best = mean_cost(iterations=1), mean_cost(iterations=5), mean_cost(iterations=5, select="best")
    assert five < 0.6 * one < 0.6 * J0  # measured 0.46, 2.28 (J0 3.8)
    assert five < 0.85 * best  # measured 0.46 against 0.62


def test_mppi_filtered_noise_is_the_first_order_filter_of_white_noise():
    opt = make_optimizer("mppi", 6, [-1.0], [1.0], budget=100, beta=0.3)
    L = opt._filter.numpy()
    eps = np.random.default_rng(0).standard_normal((6, 2))
    f = np.zeros_like(eps)
    f[0] = eps[0]
    for t in range(1, 6):
        f[t] = 0.3 * eps[t] + 0.7 * f[t - 1]
    np.testing.assert_allclose(L @ eps, f, atol=1e-12)
    assert make_optimizer("mppi", 6, [-1.0], [1.0], beta=1.0)._filter is None
    for bad in ({"beta": 0.0}, {"beta": 1.5}, {"select": "first"}):
        with pytest.raises(Exception, match="beta|select"):
            make_optimizer("mppi", 6, [-1.0], [1.0], **bad)


@pytest.mark.parametrize("name", sorted(OPTIMIZERS))
@pytest.mark.parametrize("budget", [97, 1000])
def test_every_method_spends_exactly_its_budget(name, budget):
    calls = []

    def counting(U):
        calls.append(U.shape[0])
        return _quadratic(TARGET)(U)

    opt = make_optimizer(name, H, [-1.0], [1.0], budget=budget,
                         **({"n_sources": 20} if name == "abc" else {}))
    res = opt.minimize(counting, None, torch.Generator().manual_seed(1))
    assert sum(calls) == budget == res.n_evals


@pytest.mark.parametrize("name", sorted(OPTIMIZERS))
def test_nan_costs_are_counted_and_ranked_worst(name):
    def objective(U):  # a model that blows up for positive first inputs
        J = _quadratic(TARGET * 0 + 0.5)(U)  # the minimiser (u = 0.5) lies in the NaN region
        return torch.where(U[:, 0, 0] > 0, torch.full_like(J, math.nan), J)

    opt = make_optimizer(name, H, [-1.0], [1.0], budget=1000)
    res = opt.minimize(objective, None, torch.Generator().manual_seed(2))
    assert res.n_nonfinite > 0
    assert math.isfinite(res.cost) and float(res.U[0, 0]) <= 0  # never a NaN sequence as the best
    every = opt.minimize(lambda U: torch.full((U.shape[0],), math.nan, dtype=torch.float64), None,
                         torch.Generator().manual_seed(3))
    assert every.cost == math.inf and every.n_nonfinite == 1000


def test_bad_settings_are_named():
    with pytest.raises(Exception, match="unknown sampling optimiser 'bees'"):
        make_optimizer("bees", H, [-1.0], [1.0])
    with pytest.raises(Exception, match="finite input box"):
        make_optimizer("mppi", H, [-np.inf], [1.0])
    with pytest.raises(Exception, match="optimiser 'cem'"):
        make_optimizer("cem", H, [-1.0], [1.0], temperature=1.0)


def test_the_plant_in_torch_equals_the_casadi_model():
    built = build("mcpilco-cartpole/swing-up")
    spec = DiscretizationSpec(dt=0.05, scheme="rk4", substeps=2)
    pred = PlantPredictor(built.plant, spec)
    F = built.plant.discretize(spec)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(7, 4))
    U = rng.uniform(-10, 10, size=(7, 5, 1))
    nxt = pred.step(torch.as_tensor(X).unsqueeze(0), torch.as_tensor(U[:, 0]).unsqueeze(0))[0].numpy()
    ref = np.stack([np.asarray(F(x, u)).ravel() for x, u in zip(X, U[:, 0])])
    np.testing.assert_allclose(nxt, ref, rtol=1e-12, atol=1e-12)
    # the horizon's cost three ways: a NumPy loop, the torch rollout, the fused (compiled) function
    cost, x0 = built.task.cost, X[0]
    want = []
    for s in range(7):
        x, J = x0.copy(), 0.0
        for k in range(5):
            J += float(cost.numpy(x, U[s, k]))
            x = np.asarray(F(x, U[s, k])).ravel()
        want.append(J + 2.0 * float(cost.numpy(x, np.zeros(1))))
    got = sequence_costs(pred, [cost] * 5, cost, torch.as_tensor(x0), torch.as_tensor(U), 2.0).numpy()
    fused = pred.fused_cost(cost, 5, 2.0)(torch.as_tensor(x0), torch.as_tensor(U)).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-12)
    np.testing.assert_allclose(fused, want, rtol=1e-12)


def test_knot_interpolation_and_its_shift():
    W = _interpolation(10, 4, 0.0)
    np.testing.assert_allclose(W.sum(1), 1.0)
    knots = torch.tensor([[0.0], [3.0], [6.0], [9.0]], dtype=torch.float64)  # a ramp u_k = k
    np.testing.assert_allclose((W @ knots).ravel(), np.arange(10.0))
    W1 = _interpolation(10, 4, 1.0)
    np.testing.assert_allclose((W1 @ knots).ravel(), np.minimum(np.arange(10.0) + 1, 9))


def _di_task():
    return Task(name="di", dt=0.1, duration=3.0, initial_state=FixedState([1.0, 0.0]),
                cost=QuadraticCost(np.diag([1.0, 0.1]), np.eye(1) * 0.01),
                constraints=Constraints(u_low=np.array([-2.0]), u_high=np.array([2.0])))


@pytest.mark.parametrize("knots", [None, 4])
def test_sampling_mpc_regulates_a_double_integrator_and_reset_reproduces(knots):
    from controlkit.sim import Simulator

    plant, task = DoubleIntegrator(), _di_task()
    spec = DiscretizationSpec(dt=0.1, scheme="rk4")
    opt = make_optimizer("cem", knots or 10, [-2.0], [2.0], budget=400)
    c = SamplingMPC(PlantPredictor(plant, spec), task, opt, horizon=10, seed=3)
    sim = Simulator(plant, spec)
    a = rollout(sim, c, task, seed=0)
    assert np.abs(a.x[-1]).max() < 0.05
    assert set(a.info) >= {"cost", "evaluations", "nonfinite", "solve_s", "failed"}
    assert np.all(a.info["evaluations"] == 400) and not a.info["failed"].any()
    b = rollout(sim, c, task, seed=0)  # rollout resets the controller with its seed: the same run
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.array_equal(rollout(sim, c, task, seed=1).u, a.u)


def test_a_sampling_mpc_that_finds_nothing_finite_keeps_its_shifted_plan():
    plant, task = DoubleIntegrator(), _di_task()

    class Exploding(PlantPredictor):
        def fused_cost(self, *a, **k):
            return lambda x0, U: torch.full((U.shape[0],), math.nan, dtype=torch.float64)

    c = SamplingMPC(Exploding(plant, DiscretizationSpec(dt=0.1, scheme="rk4")), task,
                    make_optimizer("random", 5, [-2.0], [2.0], budget=50))
    u = c(0.0, np.array([1.0, 0.0]))
    assert c.step_info["failed"] and c.step_info["nonfinite"] == 50
    assert u.shape == (1,) and np.isfinite(u).all()


def test_sampling_mpc_kind_balances_the_cartpole_through_the_registry():
    built = build("mcpilco-cartpole/balance")
    kind = load_controller("sampling-mpc")
    factory = kind.build({"optimizer": "mppi", "budget": 300, "horizon": 12})
    assert factory.check(built.plant, built.sim, built.task) is None
    c = factory(built.plant, built.sim, built.task, np.random.default_rng(0))
    traj = rollout(built.sim, c, built.task, seed=1, estimator=built.estimator())
    assert evaluate(traj, built.task, ["success"])["success"] == 1.0
    ur5 = build("ur5/tracking")
    assert "CasADi plant" in factory.check(ur5.plant, ur5.sim, ur5.task)


def test_a_non_finite_warm_start_is_refused():
    opt = make_optimizer("mppi", H, [-1.0], [1.0], budget=50)
    bad = torch.zeros(H, 1, dtype=torch.float64)
    bad[1, 0] = math.nan
    with pytest.raises(Exception, match="init"):
        opt.minimize(_quadratic(TARGET), bad, torch.Generator().manual_seed(0))
    with pytest.raises(Exception, match="shape"):
        opt.minimize(_quadratic(TARGET), torch.zeros(H + 1, 1), torch.Generator().manual_seed(0))


def test_finite_input_box():
    assert Constraints().finite_input_box() is None
    assert Constraints(u_low=np.array([-np.inf]), u_high=np.array([1.0])).finite_input_box() is None
    lo, hi = Constraints(u_low=np.array([-2.0]), u_high=np.array([1.0])).finite_input_box()
    assert lo[0] == -2.0 and hi[0] == 1.0


@pytest.mark.parametrize(("name", "bad", "msg"), [
    ("random", {"budget": 1}, "budget"), ("cem", {"iterations": 0}, "iterations"),
    ("cem", {"elite_frac": 0.0}, "elite_frac"), ("cem", {"elite_frac": 1.5}, "elite_frac"),
    ("cem", {"budget": 9, "iterations": 5}, "too small"), ("cem", {"init_std": 0.0}, "init_std"),
    ("mppi", {"iterations": 0}, "iterations"), ("mppi", {"budget": 10, "iterations": 5}, "too small"),
    ("mppi", {"noise_std": 0.0}, "noise_std"), ("mppi", {"temperature": -1.0}, "temperature"),
    ("abc", {"n_sources": 1}, "n_sources"), ("abc", {"budget": 50, "n_sources": 60}, "smaller than n_sources"),
    ("abc", {"limit": 0}, "limit"), ("cannon", {"restarts": 0}, "restarts"),
    ("cannon", {"budget": 20, "restarts": 10}, "too small"), ("cannon", {"tol": 0.0}, "tol")])
def test_each_optimisers_settings_are_checked_at_their_boundaries(name, bad, msg):
    kw = {"budget": 200, **bad}
    with pytest.raises(Exception, match=msg):
        make_optimizer(name, H, [-1.0], [1.0], **kw)


def test_the_documented_defaults_and_the_box_checks():
    cem, mppi = make_optimizer("cem", H, [-1.0], [1.0]), make_optimizer("mppi", H, [-1.0], [1.0])
    abc, can = make_optimizer("abc", H, [-1.0], [1.0]), make_optimizer("cannon", H, [-1.0], [1.0])
    assert (cem.budget, cem.iterations, cem.elite_frac, cem.init_std, cem.alpha) == (1000, 5, 0.1, 0.2, 0.0)
    assert (mppi.iterations, mppi.noise_std, mppi.temperature, mppi.beta, mppi.select) == (1, 0.3, 0.02, 1.0, "mean")
    assert (abc.n_sources, abc.limit) == (100, min(20, 100 * H // 2)) and (can.restarts, can.tol) == (10, 0.1)
    assert make_optimizer("abc", 1, [-1.0], [1.0], n_sources=4).limit == 2  # Karaboga's SN · D / 2
    opt = make_optimizer("random", 3, [-1.0, 0.0], [1.0, 2.0], budget=10)
    assert opt.horizon == 3 and opt.nu == 2 and opt.budget == 10
    for lo, hi, msg in (([-1.0, 0.0], [1.0], "equal-length"), ([[-1.0]], [[1.0]], "equal-length"),
                        ([1.0], [1.0], "low < high"), ([0.0], [np.nan], "finite")):
        with pytest.raises(Exception, match=msg):
            make_optimizer("random", 3, lo, hi)
    with pytest.raises(Exception, match="horizon"):
        make_optimizer("random", 0, [-1.0], [1.0])
    with pytest.raises(Exception, match="budget"):
        make_optimizer("mppi", 3, [-1.0], [1.0], budget=1)
