"""rollout(latency=...): inputs act when the controller's call is done, the previous input held meanwhile."""

from __future__ import annotations

import time

import numpy as np
import pytest

from controlkit.core import ConfigError
from controlkit.metrics import evaluate
from controlkit.rollout import rollout
from controlkit.scenarios import build


class _Counter:
    """u_k = k + 1 (so every applied input names the call that made it); calls listed in ``slow`` sleep."""

    def __init__(self, slow=(), sleep=0.0):
        self.slow, self.sleep, self.calls = set(slow), sleep, []

    def reset(self, *, seed=None):
        self.calls = []

    def __call__(self, t, x):
        k = len(self.calls)
        self.calls.append(t)
        if k in self.slow:
            time.sleep(self.sleep)
        return np.array([float(k + 1)])


@pytest.fixture(scope="module")
def qube():
    return build("mcpilco-cartpole/balance")  # dt 0.05 s: a trivial call never overruns by chance


def _run(b, ctl, **kw):
    task = b.task
    return rollout(b.sim, ctl, task, rng=np.random.default_rng(0), clip_inputs=False, **kw)


def test_no_latency_applies_every_input_at_once(qube):
    tr = _run(qube, _Counter())
    np.testing.assert_array_equal(tr.u[:, 0], np.arange(1, tr.u.shape[0] + 1))
    assert "latency" not in tr.meta


def test_a_fixed_delay_shifts_the_inputs_and_holds_zero_first(qube):
    dt = qube.task.dt
    tr = _run(qube, _Counter(), latency=2 * dt)
    T = tr.u.shape[0]
    np.testing.assert_array_equal(tr.u[:2, 0], [0.0, 0.0])
    np.testing.assert_array_equal(tr.u[2:, 0], np.arange(1, T - 1))
    assert tr.meta["latency"] == "2 control periods"
    with pytest.raises(ConfigError, match="multiple"):
        _run(qube, _Counter(), latency=0.5 * dt)
    with pytest.raises(ConfigError, match="latency must be"):
        _run(qube, _Counter(), latency="late")


def test_a_measured_overrun_holds_the_previous_input_and_skips_the_busy_samples(qube):
    dt = qube.task.dt
    ctl = _Counter(slow={3}, sleep=2.5 * dt)  # call 3 (at step 3) takes 2.5 periods: acts from step 5
    tr = _run(qube, ctl, latency="measured")
    u = tr.u[:, 0]
    np.testing.assert_array_equal(u[:3], [1, 2, 3])
    np.testing.assert_array_equal(u[3:5], [3, 3])  # held while call 3 computes
    assert u[5] == 4 and u[6] == 5  # call 3's input, then the next call's (made at step 6)
    assert np.isnan(tr.compute_s[4]) and np.isnan(tr.compute_s[5]) and tr.compute_s[3] > 2 * dt
    assert len(ctl.calls) == tr.u.shape[0] - 2  # two samples skipped
    m = evaluate(tr, qube.task, ["deadline_misses", "compute_median_s"])
    assert m["deadline_misses"] == 1.0 and np.isfinite(m["compute_median_s"])


def test_a_scenario_with_latency_runs_its_cells_in_real_time_and_keeps_its_old_settings():
    from controlkit.compare import compare
    from controlkit.core.scenario import load_scenario

    base = load_scenario("mcpilco-cartpole/balance")
    assert "latency" not in base.to_dict()  # unset: the settings (and the stores' fingerprints) read as before
    late = base.replace(name="mcpilco-cartpole/balance-late", latency=0.1)
    res = compare([base, late], ["lqr"], seeds=[0], metrics=["total_cost"], progress=False)
    cost = res.table("total_cost")["lqr"]
    assert cost["mcpilco-cartpole/balance-late"] > cost["mcpilco-cartpole/balance"]  # two periods late: worse
    tr = res.trajectories[("mcpilco-cartpole/balance-late", "lqr", 0)]
    assert tr.meta["latency"] == "2 control periods" and np.all(tr.u[:2] == 0)
    with pytest.raises(ConfigError, match="latency must be"):
        base.replace(latency=-1.0)
