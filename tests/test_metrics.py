"""Metrics and success rules against hand-computed values on synthetic trajectories."""

import math

import numpy as np
import pytest

from controlkit.core import (
    Constraints,
    CosineHeightReward,
    FixedState,
    QuadraticCost,
    SuccessCriterion,
    Task,
    TrackingSuccess,
    Trajectory,
    UnknownNameError,
)
from controlkit.metrics import METRICS, evaluate, register_metric

DT = 0.1


def _traj(theta, p=None, u=None, **kw):
    theta = np.asarray(theta, float)
    T = theta.size - 1
    p = np.zeros(T + 1) if p is None else np.asarray(p, float)
    x = np.stack([p, theta, np.zeros(T + 1), np.zeros(T + 1)], -1)
    u = np.ones((T, 1)) if u is None else np.asarray(u, float).reshape(T, 1)
    meta = {"angle_states": ["theta"], "position_states": ["p", "theta"]}
    return Trajectory(t=np.arange(T + 1) * DT, x=x, u=u, state_names=("p", "theta", "p_dot", "theta_dot"),
                      input_names=("f",), meta=meta, **kw)


def _task(T, **kw):
    return Task(name="t", dt=DT, duration=T * DT, initial_state=FixedState(np.zeros(4)), **kw)


def test_total_cost_recorded_and_evaluated():
    theta = np.linspace(0, 1, 11)
    cost = QuadraticCost(np.diag([0, 2.0, 0, 0]), np.eye(1) * 0.5)
    task = _task(10, cost=cost)
    tr = _traj(theta, u=np.full(10, 2.0))
    hand = sum(2.0 * theta[k] ** 2 + 0.5 * 4.0 for k in range(10))  # x'Qx + u'Ru (QuadraticCost has no 1/2)
    assert METRICS["total_cost"](tr, task) == pytest.approx(hand, rel=1e-12)
    tr2 = _traj(theta, u=np.full(10, 2.0), cost=np.arange(10.0))
    assert METRICS["total_cost"](tr2, task) == 45.0
    assert math.isnan(METRICS["total_cost"](tr, _task(10)))


def test_task_reward_is_the_sum_of_the_reward_on_pre_step_states():
    theta = np.linspace(0, np.pi, 11)
    task = _task(10, reward=CosineHeightReward(4, 1, angle_index=1))
    hand = float(np.sum(1 - np.cos(theta[:-1])))
    assert METRICS["task_reward"](_traj(theta), task) == pytest.approx(hand, rel=1e-12)
    assert math.isnan(METRICS["task_reward"](_traj(theta), _task(10)))


def test_success_and_time_to_success():
    rule = SuccessCriterion(angle="theta", angle_tol_deg=10.0, position="p", position_tol=0.1, window=1.0)
    task = _task(30, success=rule)
    theta = np.full(31, np.pi)
    theta[:13] = 2.0  # far from upright until t = 1.2 s, upright from sample 13 (t = 1.3 s) on
    tr = _traj(theta)
    assert METRICS["success"](tr, task) == 1.0
    assert METRICS["time_to_success"](tr, task) == pytest.approx(1.3)
    # the MC-PILCO cart-pole's unwrapped angle: -pi is upright too (use_abs), 3pi is not
    assert SuccessCriterion(angle="theta", use_abs=True)(_traj(np.full(31, -np.pi)))
    assert not SuccessCriterion(angle="theta", use_abs=True)(_traj(np.full(31, 3 * np.pi)))
    # leaves the tolerance 0.5 s before the end: no success, no time
    theta2 = theta.copy()
    theta2[25] = np.pi + np.deg2rad(11)
    assert METRICS["success"](_traj(theta2), task) == 0.0
    assert math.isnan(METRICS["time_to_success"](_traj(theta2), task))
    # the cart condition
    p = np.zeros(31)
    p[-1] = 0.2
    assert METRICS["success"](_traj(theta, p=p), task) == 0.0
    assert math.isnan(METRICS["success"](tr, _task(30)))


def test_success_fraction_on_particles():
    rule = SuccessCriterion(angle="theta", window=0.5)
    t = np.arange(11) * DT
    X = np.zeros((11, 4, 4))
    X[:, :, 1] = np.pi
    X[-1, 1, 1] = 0.0
    X[-3, 2, 1] = np.pi + 0.5
    assert rule.fraction(t, X, ("p", "theta", "p_dot", "theta_dot")) == 0.5


def test_final_state_error_wraps_angles_and_tracking_rmse():
    theta = np.full(11, 0.0)
    theta[-1] = -np.pi + 0.1  # 0.1 rad past upright the other way round
    task = _task(10, target=np.array([0.3, np.pi, 0.0, 0.0]))
    err = METRICS["final_state_error"](_traj(theta), task)
    assert err == pytest.approx(math.hypot(0.3, 0.1), rel=1e-9)
    ref = np.zeros((11, 4))
    ref[:, 0] = 0.1
    task_r = _task(10, reference=ref)
    tr = _traj(np.full(11, 0.2))
    # positions p (error -0.1) and theta (error 0.2) over 11 samples
    assert METRICS["tracking_rmse"](tr, task_r) == pytest.approx(math.sqrt((0.01 + 0.04) / 2), rel=1e-12)
    assert math.isnan(METRICS["tracking_rmse"](tr, task))


def test_tracking_success():
    ref = np.zeros((11, 4))
    rule = TrackingSuccess(states=("p", "theta"), tol=0.05, window=0.3)
    task = _task(10, reference=ref, success=rule)
    theta = np.zeros(11)
    theta[6] = 0.2
    assert METRICS["success"](_traj(theta), task) == 1.0
    assert METRICS["time_to_success"](_traj(theta), task) == pytest.approx(0.7)
    theta[9] = 0.06
    assert METRICS["success"](_traj(theta), task) == 0.0


def test_constraint_violation_input_energy_and_max_u():
    p = np.zeros(11)
    p[3], p[4], p[10] = 0.7, 0.4, 5.0  # the last sample is not held for a step
    box = Constraints(u_low=-np.ones(1), u_high=np.ones(1), x_low=np.array([-0.2, -np.inf, -np.inf, -np.inf]),
                      x_high=np.array([0.2, np.inf, np.inf, np.inf]))
    task = _task(10, constraints=box)
    u = np.array([0, 1, -2, 0, 0, 0, 0, 0, 0, 3.0])
    tr = _traj(np.zeros(11), p=p, u=u)
    assert METRICS["constraint_violation_max"](tr, task) == pytest.approx(4.8)
    assert METRICS["constraint_violation_integral"](tr, task) == pytest.approx((0.5 + 0.2) * DT)
    assert METRICS["input_energy"](tr, task) == pytest.approx((1 + 4 + 9) * DT)
    assert METRICS["max_abs_u"](tr, task) == 3.0
    assert math.isnan(METRICS["constraint_violation_max"](tr, _task(10)))


def test_compute_time_quantiles_and_failed_steps():
    tr = _traj(np.zeros(5), compute_s=np.array([4.0, 1.0, 3.0, 2.0]),
               info={"failed": np.array([False, True, True, False])})
    task = _task(4)
    assert METRICS["compute_median_s"](tr, task) == 2.5
    assert METRICS["compute_p95_s"](tr, task) == pytest.approx(3.85)  # linear interpolation: 3 + 0.85 * (4 - 3)
    assert METRICS["compute_max_s"](tr, task) == 4.0
    assert METRICS["failed_steps"](tr, task) == 2.0
    assert math.isnan(METRICS["compute_median_s"](_traj(np.zeros(5)), task))
    one = _traj(np.zeros(5), compute_s=np.array([np.nan, np.nan, 0.7, np.nan]))  # one call timed, three busy
    assert METRICS["compute_median_s"](one, task) == 0.7 and METRICS["compute_max_s"](one, task) == 0.7


def test_deadline_misses_count_the_calls_longer_than_the_control_period():
    task = _task(4)
    tr = _traj(np.zeros(5), compute_s=np.array([0.5, 1.0, 1.0001, 3.0]) * task.dt)
    assert METRICS["deadline_misses"](tr, task) == 2.0  # exactly one period is on time
    assert METRICS["deadline_misses"].better == "lower"
    assert math.isnan(METRICS["deadline_misses"](_traj(np.zeros(5)), task))


def test_evaluate_and_registry():
    tr = _traj(np.zeros(3))
    with pytest.raises(UnknownNameError, match="total_cost"):
        evaluate(tr, _task(2), ["no_such_metric"])
    try:
        register_metric("final_p", lambda tr, task: float(tr.x[-1, 0]), unit="m")
        assert evaluate(_traj(np.zeros(3), p=[0, 0, 0.5]), _task(2), ["final_p"]) == {"final_p": 0.5}
    finally:
        METRICS.pop("final_p")


def test_a_registered_metric_keeps_its_name_unit_direction_and_description():
    from controlkit.core import ConfigError

    try:
        m = register_metric("demo_plain", lambda tr, task: 1.0)
        assert (m.name, m.unit, m.better, m.description) == ("demo_plain", "", "lower", "")
        h = register_metric("demo_high", lambda tr, task: 2.0, unit="m", better="higher", description="one line")
        assert (h.name, h.unit, h.better, h.description) == ("demo_high", "m", "higher", "one line")
        assert METRICS["demo_high"] is h and h(_traj(np.zeros(3)), _task(2)) == 2.0
    finally:
        METRICS.pop("demo_plain", None)
        METRICS.pop("demo_high", None)
    with pytest.raises(ConfigError, match="better must be 'lower' or 'higher', got 'best'"):
        register_metric("demo_bad", lambda tr, task: 0.0, better="best")
    with pytest.raises(ConfigError, match="'interaction_s' is a learner fact recorded by compare"):
        register_metric("interaction_s", lambda tr, task: 0.0)
    assert "demo_bad" not in METRICS
    # the built-in metrics say what they are (the decorator passes unit, direction and description on)
    assert (METRICS["task_reward"].better, METRICS["success"].better, METRICS["total_cost"].better) == \
        ("higher", "higher", "lower")
    assert METRICS["time_to_success"].unit == "s" and METRICS["input_energy"].unit == "u²·s"
    assert METRICS["total_cost"].description == "sum of the task's stage costs" and METRICS["total_cost"].unit == ""
    assert METRICS["compute_p95_s"].unit == "s" and METRICS["compute_p95_s"].better == "lower"


def test_state_error_against_a_target_off_zero_and_without_angle_names():
    task = _task(10, target=np.array([0.3, 0.5, 0.0, 0.0]))
    tr = _traj(np.full(11, 0.2), p=np.full(11, 0.1))
    assert METRICS["final_state_error"](tr, task) == pytest.approx(math.hypot(0.2, 0.3), rel=1e-12)
    plain = Trajectory(t=tr.t, x=tr.x, u=tr.u, state_names=tr.state_names, input_names=tr.input_names)
    assert METRICS["final_state_error"](plain, task) == pytest.approx(math.hypot(0.2, 0.3), rel=1e-12)


def test_violations_below_the_box_and_unbounded_states_count_nothing_extra():
    p = np.zeros(11)
    p[2], p[5] = -0.5, 0.6  # 0.3 under the lower bound, 0.4 over the upper one
    box = Constraints(x_low=np.array([-0.2, -np.inf, -np.inf, -np.inf]), x_high=np.array([0.2, np.inf, np.inf, np.inf]))
    tr = _traj(np.full(11, 100.0), p=p)  # theta far out, but unbounded
    task = _task(10, constraints=box)
    assert METRICS["constraint_violation_max"](tr, task) == pytest.approx(0.4)
    assert METRICS["constraint_violation_integral"](tr, task) == pytest.approx((0.3 + 0.4) * DT)
    x = tr.x.copy()
    x[7, 1], x[8, 1] = np.inf, -np.inf  # an unbounded state at ±inf (inf - inf): still no violation
    inf = Trajectory(t=tr.t, x=x, u=tr.u, state_names=tr.state_names, input_names=tr.input_names, meta=tr.meta)
    assert METRICS["constraint_violation_max"](inf, task) == pytest.approx(0.4)
    assert METRICS["constraint_violation_integral"](inf, task) == pytest.approx((0.3 + 0.4) * DT)


def test_evaluate_gives_every_metric_by_default():
    from controlkit.core import UnknownNameError as Unknown

    out = evaluate(_traj(np.zeros(3)), _task(2))
    assert list(out) == list(METRICS)
    with pytest.raises(Unknown, match="unknown metric 'nope'"):
        evaluate(_traj(np.zeros(3)), _task(2), ["nope"])
