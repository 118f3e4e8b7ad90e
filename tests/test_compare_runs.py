"""Long comparisons: wall budgets, per-controller seeds, run order, repeated names, fingerprints, stores."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from controlkit.compare import ControllerSpec, Results, compare
from controlkit.core.budget import budget_left, budget_spent, wall_budget
from controlkit.core.errors import ConfigError

SMALL = {"random_steps": 40, "episode_steps": 10, "budget": 40, "horizon": 4, "iterations": 4,
         "ensemble": {"n_members": 2, "hidden": [16], "epochs": 3, "batch_size": 32}}


def test_budgets_nest_and_the_tightest_counts():
    assert budget_left() == math.inf and not budget_spent()
    with wall_budget(60.0):
        assert 59.0 < budget_left() <= 60.0 and not budget_spent()
        with wall_budget(0.01):
            time.sleep(0.02)
            assert budget_spent() and budget_left() < 0
        assert not budget_spent()  # the outer budget is not spent
        with wall_budget(None):
            assert 58.0 < budget_left() <= 60.0
    assert budget_left() == math.inf


@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, True, "60"])
def test_a_bad_budget_is_refused(bad):
    with pytest.raises(ConfigError, match="positive number of seconds"):
        with wall_budget(bad):
            pass
    with pytest.raises(ConfigError, match="wall_budget_s"):
        ControllerSpec(name="x", kind="learned-mpc", wall_budget_s=bad)


def test_a_learner_past_its_budget_is_timed_out_with_its_curve_and_kept_in_the_store(tmp_path):
    full = ControllerSpec(name="full", kind="learned-mpc", settings=SMALL)
    cut = ControllerSpec(name="cut", kind="learned-mpc", settings=SMALL, wall_budget_s=1e-3, seeds=[3])
    store = tmp_path / "store"
    res = compare(["mcpilco-cartpole/balance"], [full, cut], seeds=[3], metrics=["success", "total_cost"],
                  store=store, progress=False)
    status = dict(zip(res.cells["controller"], res.cells["status"]))
    assert status == {"full": "ok", "cut": "timed-out"}
    learn = {k[1]: v for k, v in res.learn.items()}
    assert len(learn["full"]["trials"]) == 5 and learn["full"]["stopped"] is None
    # stopped at the first checkpoint after the first MPC episode: the curve so far, not the schedule
    assert len(learn["cut"]["trials"]) == 2 and learn["cut"]["stopped"] == "wall budget"
    w = res.wide().set_index("controller")
    assert w.loc["cut", "interaction_s"] == pytest.approx(50 * 0.05)  # its controller was evaluated
    assert np.isfinite(w.loc["cut", "total_cost"])
    assert len(res.timed_out) == 1 and len(res.failed) == 0
    rec = json.loads((store / "cells" / "mcpilco-cartpole+balance__cut__s3.json").read_text())
    assert rec["status"] == "timed-out"
    again = compare(["mcpilco-cartpole/balance"], [full, cut], seeds=[3], metrics=["success", "total_cost"],
                    store=store, progress=False)  # nothing reruns: both cells are results
    assert again.learn == res.learn and list(again.cells["status"]) == list(res.cells["status"])
    res.save(tmp_path / "r")
    back = Results.load(tmp_path / "r")
    assert list(back.timed_out["controller"]) == ["cut"]
    assert ("mcpilco-cartpole/balance", "cut", 3) in back.trajectories


def test_controller_seeds_replace_the_comparisons_own():
    from controlkit.compare.run import plan

    cells = plan(["mcpilco-cartpole/balance"], [ControllerSpec(name="lqr"), ControllerSpec(name="zero", seeds=[7, 8])],
                 seeds=[1, 2, 3], metrics=["success"])
    assert sorted((c.controller.name, c.seed) for c in cells) == [("lqr", 1), ("lqr", 2), ("lqr", 3), ("zero", 7),
                                                                ("zero", 8)]


def test_a_name_repeats_only_on_disjoint_scenarios_and_order_controllers_runs_them_first():
    from controlkit.compare.run import plan

    a = ControllerSpec(name="mpc", kind="lqr", scenarios=("mcpilco-cartpole/balance",))
    b = ControllerSpec(name="mpc", kind="zero", scenarios=("qube/balance",))
    z = ControllerSpec(name="zero")
    scns = ["mcpilco-cartpole/balance", "qube/balance"]
    cells = plan(scns, [a, b, z], seeds=[1], metrics=["success"], order="controllers")
    assert [(c.scenario.name, c.controller.name, c.controller.kind) for c in cells] == [
        ("mcpilco-cartpole/balance", "mpc", "lqr"), ("qube/balance", "mpc", "zero"),
        ("mcpilco-cartpole/balance", "zero", "zero"), ("qube/balance", "zero", "zero")]
    by_scenario = plan(scns, [a, b, z], seeds=[1], metrics=["success"])
    assert [c.controller.name for c in by_scenario] == ["mpc", "zero", "mpc", "zero"]
    with pytest.raises(ConfigError, match="repeats on"):
        plan(scns, [a, ControllerSpec(name="mpc", kind="zero")], seeds=[1], metrics=["success"])
    with pytest.raises(ConfigError, match="order must be"):
        plan(scns, [z], seeds=[1], metrics=["success"], order="random")


def test_the_shipped_learners_config_parses():
    from pathlib import Path

    from controlkit.compare.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "learners.toml")
    assert cfg.order == "controllers" and cfg.seeds == list(range(100, 110))
    budgets = {c.name: c.wall_budget_s for c in cfg.controllers}
    assert budgets["nmpc-ipopt"] is None and budgets["mcpilco"] == 3600
    assert {c.seeds for c in cfg.controllers if c.name == "mcpilco"} == {None, tuple(range(100, 105))}


def test_the_fingerprint_resolves_kind_defaults_and_ignores_the_controllers_limits(tmp_path, monkeypatch):
    """A changed kind default changes the cell; limiting the controller to scenarios or seeds does not; a
    record written with the earlier fingerprint is read and stored with today's."""
    import json

    from controlkit.compare.cells import CellSpec
    from controlkit.controllers import registry
    from controlkit.core.scenario import load_scenario

    scn = load_scenario("mcpilco-cartpole/balance")
    a = CellSpec(scn, ControllerSpec(name="lqr"), 3, ("success",))
    b = CellSpec(scn, ControllerSpec(name="lqr", scenarios=("mcpilco-cartpole/balance",), seeds=(3,)), 3,
                 ("success",))
    assert a.fingerprint() == b.fingerprint() and a.legacy_fingerprint() != b.legacy_fingerprint()
    before = a.fingerprint()
    kind = registry.load_controller("lqr")
    import dataclasses

    monkeypatch.setitem(registry._REGISTERED, "lqr", dataclasses.replace(kind, defaults={**kind.defaults,
                                                                                        "q_floor": 1e-3}))
    assert a.fingerprint() != before  # a changed default changes the cell
    monkeypatch.undo()
    store = tmp_path / "store"
    compare([scn], [ControllerSpec(name="lqr")], seeds=[3], metrics=["success"], store=store, progress=False)
    f = store / "cells" / f"{a.slug}.json"
    rec = json.loads(f.read_text())
    f.write_text(json.dumps({**rec, "fingerprint": a.legacy_fingerprint()}))
    again = compare([scn], [ControllerSpec(name="lqr")], seeds=[3], metrics=["success"], store=store, progress=False)
    assert json.loads(f.read_text())["fingerprint"] == a.fingerprint() and len(again.cells) == 1
    f.write_text(json.dumps({**rec, "fingerprint": "0" * 16}))
    with pytest.raises(ConfigError, match="computed with other settings"):
        compare([scn], [ControllerSpec(name="lqr")], seeds=[3], metrics=["success"], store=store, progress=False)


def test_an_mcpilco_cell_is_identified_by_its_presets_contents_not_only_its_name(monkeypatch):
    """Results of a preset whose settings changed are not taken for the new settings' results; a setting
    MC-PILCO gained later, at its default, changes nothing."""
    import dataclasses

    from controlkit.compare.cells import CellSpec
    from controlkit.controllers.mcpilco import experiments
    from controlkit.controllers.mcpilco import kind as mcpilco_kind
    from controlkit.core.scenario import load_scenario

    scn = load_scenario("mcpilco-cartpole/swing-up")
    cell = CellSpec(scn, ControllerSpec(name="mcpilco", settings={"preset": "cartpole-se-p2", "trials": 5}), 100,
                    ("success",))
    resolved = cell.controller.identity_settings()["resolved"]
    assert resolved["gp"]["symmetry"] == "odd" and resolved["policy_opt"]["n_particles"] == 100  # the fast schedule's
    assert "keep_previous" not in resolved and "cost_barriers" not in resolved  # at their defaults
    before = cell.fingerprint()
    preset = experiments.PRESETS["cartpole-se-p2"]
    changed = dataclasses.replace(preset, config=dataclasses.replace(preset.config, keep_previous=True))
    monkeypatch.setitem(experiments.PRESETS, "cartpole-se-p2", changed)
    mcpilco_kind._resolved.cache_clear()
    try:
        assert cell.controller.identity_settings()["resolved"]["keep_previous"] is True
        assert cell.fingerprint() != before
    finally:
        monkeypatch.undo()
        mcpilco_kind._resolved.cache_clear()
    assert cell.fingerprint() == before


def test_a_setting_a_kind_gained_later_counts_in_the_fingerprint_only_away_from_its_default(tmp_path, monkeypatch):
    """A store's finished cells stay valid when their kind gains a setting whose default is the old
    behaviour; a cell that sets it to another value is another cell; undeclared, a new setting is a change."""
    import dataclasses
    import json

    from controlkit.compare.cells import CellSpec
    from controlkit.controllers import registry
    from controlkit.core.scenario import load_scenario

    scn = load_scenario("mcpilco-cartpole/balance")
    store = tmp_path / "store"
    compare([scn], [ControllerSpec(name="lqr")], seeds=[3], metrics=["success"], store=store, progress=False)
    cell = CellSpec(scn, ControllerSpec(name="lqr"), 3, ("success",))
    before = cell.fingerprint()
    kind = registry.load_controller("lqr")
    grown = dataclasses.replace(kind, defaults={**kind.defaults, "extra": (1.0, 2.0)}, later=("extra",),
                                make=lambda *a, extra, **s: kind.make(*a, **s))
    monkeypatch.setitem(registry._REGISTERED, "lqr", grown)
    assert cell.fingerprint() == before
    assert CellSpec(scn, ControllerSpec(name="lqr", settings={"extra": [1.0, 2.0]}), 3, ("success",)).fingerprint() \
        == before  # the default spelt out (a TOML list for a tuple) is still the default
    assert grown.identity({"extra": [1.0, 2.0]}) == kind.settings()
    other = CellSpec(scn, ControllerSpec(name="lqr", settings={"extra": (1.0, 3.0)}), 3, ("success",))
    assert other.fingerprint() != before and grown.identity({"extra": (1.0, 3.0)})["extra"] == (1.0, 3.0)
    record = (store / "cells" / f"{cell.slug}.json").read_text()
    again = compare([scn], [ControllerSpec(name="lqr")], seeds=[3], metrics=["success"], store=store, progress=False)
    assert len(again.cells) == 1 and json.loads(record)["fingerprint"] == before  # read back: no conflict
    assert (store / "cells" / f"{cell.slug}.json").read_text() == record
    monkeypatch.setitem(registry._REGISTERED, "lqr", dataclasses.replace(grown, later=()))
    assert cell.fingerprint() != before  # without the declaration a new setting is a change
    with pytest.raises(ConfigError, match=r"later settings \['nope'\]"):
        dataclasses.replace(kind, later=("nope",))


def test_the_nmpc_kind_takes_on_failure_and_its_default_keeps_the_cells_it_had(monkeypatch):
    """``on_failure`` is an nmpc setting; at its default an nmpc cell's fingerprint is the one it had
    before the setting existed (the kind's settings without it)."""
    import dataclasses

    import plants  # noqa: F401  (registers the plants)
    from controlkit.compare.cells import CellSpec
    from controlkit.controllers import registry
    from controlkit.core.scenario import load_scenario
    from controlkit.scenarios import build

    kind = registry.load_controller("nmpc")
    b = build("mcpilco-cartpole/swing-up")
    c = kind.build({"on_failure": "resimulate", "horizon": 10})(b.plant, b.sim, b.task, np.random.default_rng(0))
    assert c.config.on_failure == "resimulate"
    scn = load_scenario("mcpilco-cartpole/swing-up")
    cell = CellSpec(scn, ControllerSpec(name="nmpc", kind="nmpc", settings={"solver": "gn-rti"}), 100, ("success",))
    with_it = cell.fingerprint()
    old = dataclasses.replace(kind, defaults={k: v for k, v in kind.defaults.items() if k != "on_failure"}, later=())
    monkeypatch.setitem(registry._REGISTERED, "nmpc", old)
    assert cell.fingerprint() == with_it


def test_a_store_reads_back_as_results_and_draws_the_data_efficiency_figure(tmp_path):
    from controlkit.compare import load_store
    from controlkit.compare.plots import plot_data_efficiency
    from controlkit.core.rundir import RunDirError

    store = tmp_path / "store"
    res = compare(["mcpilco-cartpole/balance"], [ControllerSpec(name="learned", kind="learned-mpc", settings=SMALL),
                                                  ControllerSpec(name="lqr"), ControllerSpec(name="zero")],
                  seeds=[3, 4], metrics=["success", "total_cost"], store=store, progress=False)
    back = load_store(store)
    cols = ["scenario", "controller", "seed", "metric", "value"]
    key = ["scenario", "controller", "seed", "metric"]
    assert back.frame[cols].sort_values(key).reset_index(drop=True).equals(
        res.frame[cols].sort_values(key).reset_index(drop=True))
    assert back.learn == res.learn and set(back.trajectories) == set(res.trajectories)
    assert plot_data_efficiency(back, tmp_path / "eff.png").stat().st_size > 10_000
    from controlkit.compare.plots import plot_aggregate

    assert plot_aggregate(back, tmp_path / "agg.png").stat().st_size > 10_000
    # the profile's scores: 0 at zero input's mean cost, 1 at the reference's (lqr), per run
    from controlkit.compare.plots_learners import normalized_cost_scores

    w = res.wide().set_index(["controller", "seed"])["total_cost"]
    c0, c1 = w["zero"].mean(), w["lqr"].mean()
    scores = normalized_cost_scores(back)
    assert list(scores) == ["learned"] and list(scores["learned"]) == ["mcpilco-cartpole/balance"]
    np.testing.assert_allclose(scores["learned"]["mcpilco-cartpole/balance"],
                               (c0 - w["learned"].to_numpy()) / (c0 - c1))
    assert normalized_cost_scores(back, baseline="nothing") == {}
    from controlkit.compare.plots_learners import cost_scale, plot_score_efficiency

    assert cost_scale(back) == {"mcpilco-cartpole/balance": (pytest.approx(c0), pytest.approx(c1), "lqr")}
    assert plot_score_efficiency(back, tmp_path / "score.png").stat().st_size > 10_000
    assert plot_data_efficiency(compare(["mcpilco-cartpole/balance"], ["lqr"], seeds=1, metrics=["success"],
                                        progress=False), tmp_path / "none.png") is None  # no learner
    with pytest.raises(RunDirError, match="no comparison store"):
        load_store(tmp_path / "empty")


def test_a_comparison_with_a_store_keeps_its_trajectories_on_disk_not_in_memory(tmp_path):
    kw = dict(seeds=[0, 1], metrics=["total_cost"], progress=False)
    held = compare(["mcpilco-cartpole/balance"], ["lqr", "zero"], **kw)
    stored = compare(["mcpilco-cartpole/balance"], ["lqr", "zero"], store=tmp_path / "s", **kw)
    assert held.trajectories.in_memory() == 4 and stored.trajectories.in_memory() == 0
    assert set(held.trajectories) == set(stored.trajectories)
    for k in held.trajectories:
        np.testing.assert_array_equal(held.trajectories[k].x, stored.trajectories[k].x)
    stored.save(tmp_path / "out")  # written one trajectory at a time, from the store's files
    assert len(list((tmp_path / "out" / "trajectories").glob("*.npz"))) == 4


@pytest.mark.parametrize("call, match", [
    (lambda: compare(["qube/balance"], ["lqr"], seeds=2.5, progress=False), "seeds must be a count"),
    (lambda: compare(["qube/balance"], ["lqr"], seeds="abc", progress=False), "seeds must be a count"),
    (lambda: ControllerSpec(name="lqr", settings="x"), "settings must be a mapping"),
    (lambda: ControllerSpec(name="lqr", scenarios="qube/balance"), "scenarios must be a list"),
    (lambda: compare(["qube/balance"], ["lqr"], seeds=1, metrics="success", progress=False), "list of metric names"),
    (lambda: compare(["qube/balance"], ["lqr"], seeds=1, on_result=3, progress=False), "on_result must be"),
])
def test_bad_arguments_of_the_python_api_are_named_before_any_cell_runs(call, match):
    with pytest.raises(ConfigError, match=match):
        call()


def test_a_learner_whose_settings_changed_does_not_meet_its_earlier_run_directory(tmp_path):
    """An interrupted cell leaves its learner's run directory; rerun with other settings, the cell runs
    afresh in a directory of its own instead of failing on the other run's."""
    store = tmp_path / "store"
    first = ControllerSpec(name="learned", kind="learned-mpc", settings=SMALL)
    compare(["mcpilco-cartpole/balance"], [first], seeds=[3], metrics=["success"], store=store, progress=False)
    for f in (store / "cells").glob("*.json"):
        f.unlink()  # as if the cell had been interrupted after its learner's run began
    changed = ControllerSpec(name="learned", kind="learned-mpc", settings={**SMALL, "budget": 30})
    res = compare(["mcpilco-cartpole/balance"], [changed], seeds=[3], metrics=["success"], store=store,
                  progress=False)
    assert list(res.cells["status"]) == ["ok"], res.cells["error"].tolist()
    assert len(list((store / "learners").iterdir())) == 2  # one run directory per cell fingerprint
