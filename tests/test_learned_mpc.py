"""The learned-model MPC loop: resumes bit for bit, refuses another run, plugs into the registry."""

import json

import numpy as np
import pytest
import torch

from controlkit.controllers.registry import load_controller
from controlkit.controllers.sampling.learned import LearnedMPC, LearnedMPCConfig
from controlkit.controllers.sampling.rundir import LearnedRunError
from controlkit.core.contracts import Learner
from controlkit.models import EnsembleConfig, EnsembleDynamicsModel
from controlkit.scenarios import build

SMALL = {"random_steps": 40, "episode_steps": 10, "budget": 40, "horizon": 4,
         "ensemble": EnsembleConfig(n_members=2, hidden=(16,), epochs=3, batch_size=32)}

TIMING = ("fit_s", "episode_s", "compute_median_s")


def _untimed(log):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in log]


@pytest.fixture(scope="module")
def balance():
    return build("mcpilco-cartpole/balance")


def test_a_resumed_run_continues_bit_for_bit(balance, tmp_path):
    full = LearnedMPC(LearnedMPCConfig(iterations=2, **SMALL))
    c_full, rep_full = full.fit(balance.sim, balance.task, seed=5, run_dir=tmp_path / "a")
    assert isinstance(full, Learner)
    # the same run stopped after one iteration, then resumed for the second
    LearnedMPC(LearnedMPCConfig(iterations=1, **SMALL)).fit(balance.sim, balance.task, seed=5, run_dir=tmp_path / "b")
    c_res, rep_res = LearnedMPC(LearnedMPCConfig(iterations=2, **SMALL)).fit(
        balance.sim, balance.task, seed=5, run_dir=tmp_path / "b")
    assert rep_full.plant_steps == rep_res.plant_steps == 40 + 2 * 10
    assert _untimed(rep_full.trials) == _untimed(rep_res.trials)
    for i in range(3):
        a, b = (np.load(tmp_path / r / f"iter_{i:03d}" / "data.npz") for r in ("a", "b"))
        for k in ("X", "U", "X_next"):
            np.testing.assert_array_equal(a[k], b[k])
    wa = rep_full.extra["model"].net.state_dict()
    wb = rep_res.extra["model"].net.state_dict()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    x = balance.task.initial_state.mean
    np.testing.assert_array_equal(c_full(0.0, x), c_res(0.0, x))
    # a run without a directory is the same run too
    _, rep_mem = LearnedMPC(LearnedMPCConfig(iterations=2, **SMALL)).fit(balance.sim, balance.task, seed=5)
    assert _untimed(rep_mem.trials) == _untimed(rep_full.trials)


def test_another_run_in_the_directory_is_refused(balance, tmp_path):
    LearnedMPC(LearnedMPCConfig(iterations=0, **SMALL)).fit(balance.sim, balance.task, seed=1, run_dir=tmp_path)
    with pytest.raises(LearnedRunError, match="differing: seed"):
        LearnedMPC(LearnedMPCConfig(iterations=0, **SMALL)).fit(balance.sim, balance.task, seed=2, run_dir=tmp_path)
    other = {**SMALL, "budget": 41}
    with pytest.raises(LearnedRunError, match="config.budget"):
        LearnedMPC(LearnedMPCConfig(iterations=0, **other)).fit(balance.sim, balance.task, seed=1, run_dir=tmp_path)
    (tmp_path / "log.json").write_text("{")
    with pytest.raises(LearnedRunError, match="damaged"):
        LearnedMPC(LearnedMPCConfig(iterations=0, **SMALL)).fit(balance.sim, balance.task, seed=1, run_dir=tmp_path)
    notes = tmp_path.parent / "notes"
    notes.mkdir()
    (notes / "mine.txt").write_text("x")
    with pytest.raises(LearnedRunError, match="not empty"):
        LearnedMPC(LearnedMPCConfig(iterations=0, **SMALL)).fit(balance.sim, balance.task, seed=1, run_dir=notes)


def test_the_log_records_returns_against_plant_steps(balance, tmp_path):
    _, rep = LearnedMPC(LearnedMPCConfig(iterations=1, **SMALL)).fit(balance.sim, balance.task, seed=0,
                                                                      run_dir=tmp_path)
    log = json.loads((tmp_path / "log.json").read_text())["iterations"]
    assert [r["plant_steps"] for r in log] == [40, 50]
    assert set(log[1]) >= {"total_cost", "success", "return", "fit_s", "episode_s"}
    assert rep.interaction_s == pytest.approx(50 * balance.task.dt)


def test_ensemble_members_propagate_their_own_states():
    from plants.mcpilco_cartpole import MCPilcoCartPole

    plant = MCPilcoCartPole()
    rng = np.random.default_rng(0)
    X, U = rng.normal(size=(64, 4)), rng.normal(size=(64, 1))
    m = EnsembleDynamicsModel(plant.states, 1, EnsembleConfig(n_members=3, hidden=(8,), epochs=2), seed=0)
    m.fit(X, U, X + 0.01 * rng.normal(size=X.shape))
    x = torch.as_tensor(rng.normal(size=(3, 5, 4)))
    u = torch.as_tensor(rng.normal(size=(3, 5, 1)))
    got = m.predict_members(x, u)
    for e in range(3):  # member e on its own states equals the e-th member's prediction of them
        want = m.target.assemble(x[e], m._members(x[e], u[e])[e])
        torch.testing.assert_close(got[e], want, rtol=1e-12, atol=1e-12)


def test_learned_mpc_kind_refuses_partly_measured_scenarios():
    kind = load_controller("learned-mpc")
    factory = kind.build({"iterations": 1})
    kal = build("mcpilco-cartpole/balance-kalman")
    assert "measures 2 of 4" in factory.check(kal.plant, kal.sim, kal.task)
    ok = build("mcpilco-cartpole/balance")
    assert factory.check(ok.plant, ok.sim, ok.task) is None
    assert isinstance(factory(ok.plant, ok.sim, ok.task, np.random.default_rng(0)), LearnedMPC)


def test_learned_mpc_runs_as_a_compare_learner_with_its_learning_curve(tmp_path):
    from controlkit.compare import ControllerSpec, Results, compare
    from controlkit.compare.plots import plot_learning

    small = {"random_steps": 40, "episode_steps": 10, "budget": 40, "horizon": 4, "iterations": 2,
             "ensemble": {"n_members": 2, "hidden": [16], "epochs": 3, "batch_size": 32}}
    res = compare(["mcpilco-cartpole/balance"], [ControllerSpec(name="learned", kind="learned-mpc", settings=small)],
                  seeds=1, metrics=["success", "total_cost"], progress=False)
    w = res.wide()
    assert w["interaction_s"].iloc[0] == pytest.approx(60 * 0.05)
    rep = next(iter(res.learn.values()))
    assert [t["plant_steps"] for t in rep["trials"]] == [40, 50, 60]
    res.save(tmp_path / "r")
    back = Results.load(tmp_path / "r")
    assert next(iter(back.learn.values()))["trials"] == rep["trials"]
    assert plot_learning(back, tmp_path / "learning.png").is_file()


def _held_out_error(balance):
    """RMSE of a model's next-state mean on held-out transitions near upright (LQR episodes, seeds 100-102)."""
    from controlkit.rollout import rollout

    lqr = load_controller("lqr").build({})(balance.plant, balance.sim, balance.task, np.random.default_rng(0))
    held = [rollout(balance.sim, lqr, balance.task, rng=np.random.default_rng(100 + s)) for s in range(3)]
    X, U, Xn = (np.concatenate(a) for a in zip(*[(t.x[:-1], t.u, t.x[1:]) for t in held]))

    def err(model):
        with torch.no_grad():
            mu = model.predict(torch.as_tensor(X), torch.as_tensor(U))[0]
        return float(np.sqrt(np.mean((mu.numpy() - Xn) ** 2)))

    return err


def test_the_models_held_out_error_falls_as_the_loops_episodes_are_added(balance):
    """The loop refits on its MPC episodes: after two of them the model predicts held-out transitions near
    upright far better than the model of the random data alone (measured 0.41 -> 0.12)."""
    err = _held_out_error(balance)
    cfg = {**SMALL, "episode_steps": 20, "budget": 60, "horizon": 6,
           "ensemble": EnsembleConfig(n_members=2, hidden=(32,), epochs=20, batch_size=32)}
    _, first = LearnedMPC(LearnedMPCConfig(iterations=0, **cfg)).fit(balance.sim, balance.task, seed=3)
    _, last = LearnedMPC(LearnedMPCConfig(iterations=2, **cfg)).fit(balance.sim, balance.task, seed=3)
    assert last.plant_steps == first.plant_steps + 2 * 20
    assert err(last.extra["model"]) < 0.5 * err(first.extra["model"])


@pytest.mark.slow
def test_the_loop_also_runs_on_a_gp(balance):
    err = _held_out_error(balance)
    cfg = {"model": "gp", "random_steps": 100, "budget": 100, "horizon": 10}
    _, first = LearnedMPC(LearnedMPCConfig(iterations=0, **cfg)).fit(balance.sim, balance.task, seed=0)
    _, rep = LearnedMPC(LearnedMPCConfig(iterations=2, **cfg)).fit(balance.sim, balance.task, seed=0)
    assert rep.plant_steps == 100 + 2 * 60
    assert all(np.isfinite(t["total_cost"]) for t in rep.trials[1:])
    assert err(rep.extra["model"]) < err(first.extra["model"])


def test_bad_optimiser_options_are_refused_before_any_data_is_collected():
    from controlkit.core.errors import ConfigError

    with pytest.raises(ConfigError, match="optimiser 'cem'"):
        LearnedMPCConfig(optimizer="cem", optimizer_options={"temperature": 1.0})
    with pytest.raises(ConfigError, match="needs model='gp'"):
        LearnedMPCConfig(controller="nmpc")
