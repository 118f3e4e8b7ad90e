"""A saved comparison read back: names that look like numbers, learners' logs, failed cells, the
format marker, damaged files; the scenario × controller tables and the trajectory store's views."""

import json

import numpy as np
import pandas as pd
import pytest

from controlkit.compare import Results
from controlkit.compare.cells import CellResult, cell_slug
from controlkit.compare.results import DamagedResultsError, TrajectoryStore, _why
from controlkit.core.errors import UnknownNameError


def _results() -> Results:
    """Scenarios named like numbers ("20", "NA"), controllers "007" and "1e3", a learner's log, a failed
    cell whose error text is a number, in an order that is not alphabetical."""
    cells = [
        CellResult(("20", "007", 1), "ok", {"success": 1.0, "cost": 2.5}, wall_s=0.5,
                   learn={"trials": [{"trial": 0, "cost": 3.0}], "plant_steps": 120}),
        CellResult(("20", "1e3", 1), "ok", {"success": 0.0, "cost": 4.0}, wall_s=0.25),
        CellResult(("NA", "007", 1), "failed", {"success": float("nan"), "cost": float("nan")}, error="404",
                   wall_s=0.1),
        CellResult(("NA", "1e3", 1), "timed-out", {"success": 1.0, "cost": 1.5}, wall_s=9.0,
                   learn={"trials": [], "plant_steps": 7}),
    ]
    config = {"scenario_names": ["20", "NA"], "controller_names": ["007", "1e3"], "seeds": [1]}
    info = {"success": {"unit": "", "better": "higher", "description": "held"},
            "cost": {"unit": "", "better": "lower", "description": "summed"}}
    return Results.from_cells(cells, config, info)


def test_a_saved_comparison_reads_back_with_its_names_logs_statuses_and_metric_information(tmp_path):
    res = _results()
    res.save(tmp_path / "r")
    back = Results.load(tmp_path / "r")
    pd.testing.assert_frame_equal(back.frame, res.frame)
    pd.testing.assert_frame_equal(back.cells, res.cells)
    assert list(back.cells["controller"]) == ["007", "1e3", "007", "1e3"]  # text, not 7 and 1000.0
    assert list(back.cells["scenario"]) == ["20", "20", "NA", "NA"] and back.cells["error"].iloc[2] == "404"
    assert list(back.cells["status"]) == ["ok", "ok", "failed", "timed-out"]
    assert back.learn == res.learn and back.learn[("20", "007", 1)]["plant_steps"] == 120
    assert set(back.learn) == {("20", "007", 1), ("NA", "1e3", 1)}
    assert back.metric_info == res.metric_info and "format" not in back.config and "metric_info" not in back.config
    assert back.config["controller_names"] == ["007", "1e3"]
    cost = back.table("cost")
    assert list(cost.index) == ["20", "NA"] and list(cost.columns) == ["007", "1e3"]  # the config's order
    assert cost.loc["20", "1e3"] == 4.0 and np.isnan(cost.loc["NA", "007"]) and cost.loc["NA", "1e3"] == 1.5
    assert back.table("cost", "n").loc["20", "007"] == 1
    with pytest.raises(UnknownNameError, match=r"^unknown metric 'costs'; expected one of \['cost', 'success'\]"):
        back.table("costs")


def test_a_saved_comparisons_files_of_another_kind_or_damaged_are_named(tmp_path):
    _results().save(tmp_path / "r")
    d = tmp_path / "r"
    cfg = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**cfg, "format": "something-else/1"}))
    with pytest.raises(DamagedResultsError, match=r"r/config\.json is not a saved comparison's \(format "
                                                  r"'something-else/1'\)$"):
        Results.load(d)
    (d / "config.json").write_text(json.dumps({k: v for k, v in cfg.items() if k != "format"}))
    assert Results.load(d).metric_info == _results().metric_info  # no marker: a saved comparison of before
    learn = json.loads((d / "learn.json").read_text())
    (d / "learn.json").write_text(json.dumps([{k: v for k, v in learn[0].items() if k != "seed"}]))
    with pytest.raises(DamagedResultsError, match=r"r/learn\.json is damaged: a row lacks its key \(KeyError: "
                                                  r"'seed'\)$"):
        Results.load(d)
    (d / "learn.json").unlink()
    assert Results.load(d).learn == {}  # a comparison without learners has no log


def test_a_damaged_trajectory_is_named_and_a_failed_cells_file_is_not_read(tmp_path):
    from controlkit.compare import compare

    res = compare(["qube/balance"], ["zero"], seeds=1, progress=False)
    res.save(tmp_path / "r")
    f = tmp_path / "r" / "trajectories" / f"{cell_slug('qube/balance', 'zero', 0)}.npz"
    assert Results.load(tmp_path / "r").trajectories.keys() == {("qube/balance", "zero", 0)}
    cells = pd.read_csv(tmp_path / "r" / "cells.csv")
    f.write_bytes(b"not an archive")
    with pytest.raises(DamagedResultsError, match=r"\.npz is damaged: \w+"):
        Results.load(tmp_path / "r")
    cells.loc[0, "status"] = "failed"  # a failed cell's episode is not part of the results
    cells.to_csv(tmp_path / "r" / "cells.csv", index=False)
    assert Results.load(tmp_path / "r").trajectories.keys() == set()


def test_why_names_the_exception_and_its_first_line_cut_to_120_characters():
    assert _why(KeyError("seed")) == "KeyError: 'seed'"
    assert _why(ValueError("")) == "ValueError"
    assert _why(RuntimeError("x" * 130 + "\nsecond line")) == "RuntimeError: " + "x" * 120


def test_a_trajectory_store_selects_keys_without_reading_files(tmp_path):
    held, path = object(), tmp_path / "a.npz"
    store = TrajectoryStore({("s", "c", 0): held, ("s", "d", 0): path, ("t", "c", 1): held})
    mine = store.select(lambda k: k[0] == "s")
    assert isinstance(mine, TrajectoryStore) and mine.keys() == {("s", "c", 0), ("s", "d", 0)}
    assert mine._items[("s", "d", 0)] is path and mine._items[("s", "c", 0)] is held
