"""controlkit.compare: seeds, executors (serial, process pool, Dask), resume, failures, configs, CLI."""

import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pandas as pd
import pytest

from controlkit.cli import main
from controlkit.compare import ControllerSpec, Results, cell_rngs, compare, plan
from controlkit.compare.config import load_config, parse_config
from controlkit.core import (
    ConfigError,
    Constraints,
    GaussianState,
    Params,
    QuadraticCost,
    Scenario,
    Signal,
    SignalSpec,
    SuccessCriterion,
    SymbolicPlant,
    Task,
    UnknownNameError,
)

SCN = ["mcpilco-cartpole/balance", "qube/balance"]
LQR_ZERO = ["lqr", "zero"]


def _values(res: Results) -> pd.DataFrame:
    """The table without the wall-clock metrics (which differ from run to run)."""
    from controlkit.metrics import WALL_CLOCK

    f = res.frame[~res.frame["metric"].isin(WALL_CLOCK)]
    return f.sort_values(["scenario", "controller", "seed", "metric"]).reset_index(drop=True)


# ------------------------------------------------------------------ a plant and a controller of this file only
@dataclass(frozen=True, kw_only=True)
class _PendulumParams(Params):
    g_over_l: float = 9.81


class _Pendulum(SymbolicPlant):
    """θ̈ = -(g/l) sin θ + u, θ = 0 hanging; registered nowhere."""

    name = "test-pendulum"
    states = SignalSpec([Signal(name="th", unit="rad", is_angle=True),
                         Signal(name="th_dot", unit="rad/s", derivative_of="th")])
    inputs = SignalSpec([Signal(name="u", unit="1/s2", low=-20.0, high=20.0)])
    params_type = _PendulumParams

    def xdot(self, x, u):
        return ca.vertcat(x[1], -self.params.g_over_l * ca.sin(x[0]) + u[0])

    def equilibria(self):
        return {"down": (np.zeros(2), np.zeros(1)), "up": (np.array([np.pi, 0.0]), np.zeros(1))}


def _pendulum_task(dt=0.05, duration=2.0):
    up = np.array([np.pi, 0.0])
    return Task(name="test-pendulum/balance", dt=dt, duration=duration, initial_state=GaussianState(up, std=0.1),
                cost=QuadraticCost(np.diag([1.0, 0.1]), np.eye(1) * 0.01, x_ref=up), target=up,
                constraints=Constraints(u_low=np.array([-20.0]), u_high=np.array([20.0])))


class _PD:
    def __init__(self, kp, kd):
        self.kp, self.kd = kp, kd

    def reset(self, *, seed=None):
        pass

    def __call__(self, t, x):
        e = np.arctan2(np.sin(x[0] - np.pi), np.cos(x[0] - np.pi))
        return np.array([-self.kp * e - self.kd * x[1]])


def _pd_factory(plant, sim, task, rng):
    return _PD(60.0, 12.0)


PENDULUM = Scenario(name="test-pendulum/balance", plant=_Pendulum, task=_pendulum_task, scheme="rk4", substeps=2,
                    success=SuccessCriterion(angle="th", window=0.5))


@pytest.mark.workers
def test_a_plant_and_a_controller_of_this_file_run_through_compare():
    res = compare([PENDULUM], {"pd": _pd_factory, "lqr": ControllerSpec(name="lqr")}, seeds=3, progress=False)
    assert (res.cells["status"] == "ok").all()
    assert res.table("success").loc["test-pendulum/balance"].tolist() == [1.0, 1.0]
    # the same initial states for both controllers (common random numbers)
    x0 = {c: res.trajectories[("test-pendulum/balance", c, 1)].x[0] for c in ("pd", "lqr")}
    np.testing.assert_array_equal(x0["pd"], x0["lqr"])
    with ProcessPoolExecutor(2) as ex:
        res_p = compare([PENDULUM], {"pd": _pd_factory, "lqr": ControllerSpec(name="lqr")}, seeds=3,
                        executor=ex, progress=False)
    pd.testing.assert_frame_equal(_values(res), _values(res_p))


def test_same_seeds_same_table_and_adding_a_controller_changes_no_other_cell():
    a = compare(SCN, LQR_ZERO, seeds=[0, 1, 2], progress=False)
    b = compare(SCN, LQR_ZERO, seeds=[0, 1, 2], progress=False)
    pd.testing.assert_frame_equal(_values(a), _values(b))
    only_lqr = compare(SCN, ["lqr"], seeds=[0, 1, 2], progress=False)
    va = _values(a)
    pd.testing.assert_frame_equal(va[va["controller"] == "lqr"].reset_index(drop=True), _values(only_lqr))
    # different seeds draw different initial states
    x0 = [a.trajectories[("qube/balance", "lqr", s)].x[0] for s in (0, 1)]
    assert not np.array_equal(*x0)
    ep0, ctl0, r0 = cell_rngs("qube/balance", "lqr", 0)
    ep1, ctl1, r1 = cell_rngs("qube/balance", "zero", 0)
    assert ep0.random() == ep1.random() and ctl0.random() != ctl1.random() and r0 != r1
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="seed must be an integer"):
            cell_rngs("qube/balance", "lqr", bad)


@pytest.mark.workers
def test_process_pool_and_dask_give_the_serial_table(tmp_path):
    distributed = pytest.importorskip("distributed")
    serial = compare(SCN, LQR_ZERO, seeds=2, progress=False)
    with ProcessPoolExecutor(2) as ex:
        pool = compare(SCN, LQR_ZERO, seeds=2, executor=ex, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        dask = compare(SCN, LQR_ZERO, seeds=2, executor=client, progress=False)
    pd.testing.assert_frame_equal(_values(serial), _values(pool))
    pd.testing.assert_frame_equal(_values(serial), _values(dask))


_CALLS = {"n": 0, "stop_at": None}


def _counting_zero(plant, sim, task, rng):
    _CALLS["n"] += 1
    if _CALLS["stop_at"] is not None and _CALLS["n"] == _CALLS["stop_at"]:
        raise KeyboardInterrupt  # the user pressed Ctrl-C in the middle of the comparison
    from controlkit.controllers import ZeroInput

    return ZeroInput(sim.nu)


def test_resume_after_an_interrupted_run_gives_the_uninterrupted_table(tmp_path):
    ctls = {"lqr": ControllerSpec(name="lqr"), "zero": _counting_zero}
    full = compare(SCN, ctls, seeds=3, progress=False)
    _CALLS.update(n=0, stop_at=5)  # plan() builds each pair once (2 calls); the 3rd cell of zero is interrupted
    with pytest.raises(KeyboardInterrupt):
        compare(SCN, ctls, seeds=3, store=tmp_path / "store", progress=False)
    kept = sorted(p.name for p in (tmp_path / "store" / "cells").glob("*.json"))
    assert 0 < len(kept) < 12
    _CALLS.update(n=0, stop_at=None)
    resumed = compare(SCN, ctls, seeds=3, store=tmp_path / "store", progress=False)
    pd.testing.assert_frame_equal(_values(full), _values(resumed))
    assert _CALLS["n"] == 2 + sum(1 for c in resumed.cells.itertuples() if c.controller == "zero") - sum(
        1 for k in kept if "__zero__" in k)  # finished cells were not run again
    # a changed setting under the same name is not mixed with the stored cells
    with pytest.raises(ConfigError, match="other settings"):
        compare(SCN, {"lqr": ControllerSpec(name="lqr", settings={"r": 1.0}), "zero": _counting_zero}, seeds=3,
                store=tmp_path / "store", progress=False)


class _Bomb:
    def reset(self, *, seed=None):
        self.k = 0

    def __call__(self, t, x):
        self.k += 1
        if self.k == 5:
            raise RuntimeError("solver exploded at step 5")
        return np.zeros(1)


def test_a_raising_controller_fails_only_its_cells():
    res = compare(SCN, {"bomb": lambda plant, sim, task, rng: _Bomb(), "lqr": ControllerSpec(name="lqr")}, seeds=2,
                  progress=False)
    failed = res.failed
    assert len(failed) == 4 and set(failed["controller"]) == {"bomb"}
    assert failed["error"].str.contains("RuntimeError: solver exploded at step 5").all()
    assert (res.cells[res.cells["controller"] == "lqr"]["status"] == "ok").all()
    assert set(res.frame["controller"]) == {"lqr"}


def test_controllers_that_do_not_fit_are_refused_before_anything_runs():
    _CALLS.update(n=0, stop_at=None)
    with pytest.raises(ConfigError, match="lqr on ur5/tracking: lqr needs a CasADi plant"):
        compare(["qube/balance", "ur5/tracking"], {"zero": _counting_zero, "lqr": ControllerSpec(name="lqr")},
                seeds=2, progress=False)
    with pytest.raises(ConfigError, match="computed-torque on qube/balance: needs a tracking task"):
        plan(["qube/balance"], ["computed-torque"], 1)
    wrong_size = {"two": lambda plant, sim, task, rng: _TwoInputs()}
    with pytest.raises(ConfigError, match="returns 2 inputs, the plant takes 1"):
        plan(["qube/balance"], wrong_size, 1)
    assert _CALLS["n"] == 2  # the checks of zero on both scenarios, and no cell (that would be 4 more)
    # limited to no scenario at all: it would run nowhere (the comparison would have no cells)
    with pytest.raises(ConfigError, match=r"controller 'lqr': scenarios is empty \(leave it out"):
        plan(["qube/balance"], [ControllerSpec(name="lqr", scenarios=[])], 1)


class _TwoInputs:
    def reset(self, *, seed=None):
        pass

    def __call__(self, t, x):
        return np.zeros(2)


def test_config_validation_names_the_problem():
    ok = {"scenarios": ["qube/balance"], "controllers": ["lqr"], "seeds": "0..2"}
    cfg = parse_config(ok)
    assert cfg.seeds == [0, 1, 2] and cfg.scenarios[0].name == "qube/balance"
    bad = [({**ok, "seed": 3}, "unknown key"),
           ({**ok, "scenarios": ["qube/balanse"]}, "qube/balance"),
           ({**ok, "controllers": ["lqrr"]}, "lqr"),
           ({**ok, "controller": [{"name": "lqr", "settings": {"rr": 1}}]}, "unknown setting"),
           ({**ok, "controller": [{"name": "lqr", "gain": 1}]}, "unknown key"),
           ({**ok, "scenario": [{"base": "qube/balance", "name": "q2", "noise": 1}]}, "unknown key"),
           ({**ok, "scenario": [{"base": "qube/balance", "name": "q2", "dt": "fast"}]}, "dt must be"),
           ({**ok, "seeds": "zero..two"}, "seeds"),
           ({**ok, "seeds": -1}, "seeds"),
           ({**ok, "metrics": "success"}, "metrics must be a list")]
    for data, match in bad:
        with pytest.raises((ConfigError, UnknownNameError), match=match):
            parse_config(data)
    with pytest.raises(UnknownNameError, match="unknown metric"):
        plan(["qube/balance"], ["lqr"], 1, metrics=["succes"])
    with pytest.raises(ConfigError, match="unique"):
        plan(["qube/balance", "qube/balance"], ["lqr"], 1)
    default = load_config()
    assert len(default.scenarios) >= 2 and len(default.controllers) >= 3 and len(default.seeds) >= 3


def test_results_round_trip_through_save_and_load(tmp_path):
    res = compare(["qube/balance", "ur5/tracking"], ["zero"], seeds=2, progress=False)
    res.save(tmp_path / "r")
    back = Results.load(tmp_path / "r")
    pd.testing.assert_frame_equal(res.frame, back.frame)
    pd.testing.assert_frame_equal(res.cells, back.cells)
    assert back.trajectories.keys() == res.trajectories.keys()
    for k, tr in res.trajectories.items():
        np.testing.assert_array_equal(tr.x, back.trajectories[k].x)
        np.testing.assert_array_equal(tr.compute_s, back.trajectories[k].compute_s)
        assert back.trajectories[k].meta == tr.meta
    pd.testing.assert_frame_equal(res.summary(), back.summary())
    with pytest.raises(FileExistsError):
        res.save(tmp_path / "r")
    with pytest.raises(FileNotFoundError, match="results.csv"):
        Results.load(tmp_path)
    assert repr(back) == repr(res) == "Results(2 scenarios × 1 controllers × 2 seeds: 4/4 cells ok)"


def test_a_saved_comparisons_config_of_an_earlier_release_is_recognised_by_its_keys():
    from controlkit.compare.results import legacy_config

    old = {"scenario_names": ["qube/balance"], "controller_names": ["lqr"], "seeds": [0]}
    assert legacy_config(old) and legacy_config({**old, "title": "t"})
    for key in old:
        assert not legacy_config({k: v for k, v in old.items() if k != key})
    assert not legacy_config({"format": "controlkit.compare-results/1", "seeds": [0]})


def test_summary_interval_brackets_the_mean():
    res = compare(["mcpilco-cartpole/balance"], ["lqr"], seeds=6, progress=False)
    s = res.summary().set_index("metric").loc["total_cost"]
    x = res.frame[res.frame["metric"] == "total_cost"]["value"].to_numpy()
    assert s["n"] == 6 and s["mean"] == pytest.approx(x.mean()) and s["median"] == pytest.approx(np.median(x))
    assert s["ci_low"] <= s["mean"] <= s["ci_high"] and s["ci_low"] >= x.min() and s["ci_high"] <= x.max()


def test_mcpilco_learner_through_compare(tmp_path):
    res = compare(["mcpilco-cartpole/balance"],
                  [ControllerSpec(name="mcpilco", settings={"schedule": "smoke", "trials": 1})], seeds=1,
                  store=tmp_path / "s", progress=False)
    assert (res.cells["status"] == "ok").all(), res.failed
    w = res.wide().iloc[0]
    assert w["interaction_s"] == pytest.approx(1.0 + 3.0)  # the smoke exploration (1 s) and one 3 s trial
    assert w["train_wall_s"] > 0
    assert (tmp_path / "s" / "learners").is_dir()
    assert res.learn[("mcpilco-cartpole/balance", "mcpilco", 0)]["trials"][0]["trial"] == 0


def test_cli_compare_report_and_bad_input(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 2\nscenarios = ["qube/balance"]\ncontrollers = ["lqr", "zero"]\n')
    out = tmp_path / "out"
    assert main(["compare", str(cfg), "--out", str(out), "--quiet", "--no-figures"]) == 0
    text = capsys.readouterr().out
    assert "success" in text and "lqr" in text
    for f in ("results.csv", "cells.csv", "summary.csv", "config.json", "report.md", "report.html"):
        assert (out / f).is_file(), f
    assert "| qube/balance |" in (out / "report.md").read_text()
    assert main(["compare", str(cfg), "--out", str(out), "--quiet"]) == 2
    assert "already holds a comparison" in capsys.readouterr().err
    assert main(["compare", str(cfg), "--out", str(out), "--quiet", "--resume", "--no-figures"]) == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    assert (out / "figures").is_dir()
    bad = tmp_path / "bad.toml"
    bad.write_text('scenarios = ["qube/balance"]\ncontrollers = ["lqr"]\nseedz = 3\n')
    for argv in (["compare", str(bad), "--out", str(tmp_path / "o2")],
                 ["compare", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o3")],
                 ["compare", str(cfg), "--out", str(cfg)],
                 ["report", str(tmp_path / "nothing")]):
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("controlkit: error:") and err.count("\n") == 1, err
    assert json.loads((out / "config.json").read_text())["seeds"] == [0, 1]


def test_cli_seeds_is_a_count_or_a_range_as_in_a_config(tmp_path, capsys):
    from controlkit.cli_compare import cli_seeds

    assert cli_seeds("3") == [0, 1, 2] == parse_config({"seeds": 3, "scenarios": ["qube/balance"],
                                                        "controllers": ["zero"]}).seeds
    assert cli_seeds("3..3") == [3] and cli_seeds(" 2..4 ") == [2, 3, 4]
    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 5\nscenarios = ["qube/balance"]\ncontrollers = ["zero"]\n')
    assert main(["compare", str(cfg), "--out", str(tmp_path / "o"), "--seeds", "2", "--quiet", "--no-figures"]) == 0
    capsys.readouterr()
    assert json.loads((tmp_path / "o" / "config.json").read_text())["seeds"] == [0, 1]
    for bad in ("0", "4..2", "two", "-1"):
        assert main(["compare", str(cfg), "--out", str(tmp_path / f"b{bad}"), "--seeds", bad, "--quiet"]) == 2, bad
        err = capsys.readouterr().err
        assert err.startswith("controlkit: error:") and "seed" in err and err.count("\n") == 1, err


def test_the_summary_is_computed_once_and_anew_for_a_changed_table():
    res = compare(["qube/balance"], ["lqr"], seeds=3, metrics=["total_cost"], progress=False)
    a = res.summary()
    a.loc[0, "mean"] = -1.0  # a copy: the caller may change it
    b = res.summary()
    assert b.loc[0, "mean"] == pytest.approx(res.frame["value"].mean())
    res.frame = res.frame.assign(value=2 * res.frame["value"])
    assert res.summary().loc[0, "mean"] == pytest.approx(2 * b.loc[0, "mean"])
