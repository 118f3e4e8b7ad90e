"""A saved comparison read back: names that look like numbers, learners' logs, failed cells, the
format marker, damaged files; the scenario × controller tables and the trajectory store's views."""

import json

import numpy as np
import pandas as pd
import pytest

from controlkit.compare import Results
from controlkit.compare.cells import CellResult, cell_slug
from controlkit.compare.results import RESULTS_FORMAT, DamagedResultsError, TrajectoryStore, _why
from controlkit.core.errors import UnknownNameError


def _results() -> Results:
    """Scenarios named like numbers ("20", "NA"), controllers "007" and "1e3", a learner's log, a failed
    cell whose error text is a number, in an order that is not alphabetical."""
    cells = [
        CellResult(("NA", "1e3", 1), "timed-out", {"success": 1.0, "cost": 1.5}, wall_s=9.0,
                   learn={"trials": [], "plant_steps": np.int64(7)}),
        CellResult(("NA", "007", 1), "failed", {"success": float("nan"), "cost": float("nan")}, error="404",
                   wall_s=0.1),
        CellResult(("20", "1e3", 1), "ok", {"success": 0.0, "cost": 0.1 + 0.2}, wall_s=0.25),
        CellResult(("20", "007", 1), "ok", {"success": 1.0, "cost": 2.5}, wall_s=0.5,
                   learn={"trials": [{"trial": 0, "cost": 3.0}], "plant_steps": 120}),
    ]
    config = {"scenario_names": ["NA", "20"], "controller_names": ["1e3", "007"], "seeds": [1]}
    info = {"success": {"unit": "", "better": "higher", "description": "held"},
            "cost": {"unit": "", "better": "lower", "description": "summed"}}
    return Results.from_cells(cells, config, info)


def test_a_saved_comparison_reads_back_with_its_names_logs_statuses_and_metric_information(tmp_path):
    res = _results()
    res.save(tmp_path / "a" / "b" / "r")  # parents made
    back = Results.load(tmp_path / "a" / "b" / "r")
    pd.testing.assert_frame_equal(back.frame, res.frame, check_exact=True)
    pd.testing.assert_frame_equal(back.cells, res.cells, check_exact=True)
    assert list(back.cells["controller"]) == ["1e3", "007", "1e3", "007"]  # text, not 1000.0 and 7
    assert list(back.cells["scenario"]) == ["NA", "NA", "20", "20"] and back.cells["error"].iloc[1] == "404"
    assert list(back.cells["status"]) == ["timed-out", "failed", "ok", "ok"]
    assert back.learn[("20", "007", 1)] == res.learn[("20", "007", 1)]
    assert back.learn[("NA", "1e3", 1)]["plant_steps"] == "7"  # a NumPy integer, written as text
    assert set(back.learn) == {("20", "007", 1), ("NA", "1e3", 1)}
    assert back.metric_info == res.metric_info and "format" not in back.config and "metric_info" not in back.config
    assert back.config["controller_names"] == ["1e3", "007"]
    assert json.loads((tmp_path / "a" / "b" / "r" / "config.json").read_text())["format"] == RESULTS_FORMAT
    cost = back.table("cost")
    assert list(cost.index) == ["NA", "20"] and list(cost.columns) == ["1e3", "007"]  # the config's order, not sorted
    assert cost.loc["20", "1e3"] == 0.1 + 0.2 and np.isnan(cost.loc["NA", "007"]) and cost.loc["NA", "1e3"] == 1.5
    assert back.table("cost", "n").loc["20", "007"] == 1
    with pytest.raises(UnknownNameError, match=r"^unknown metric 'costs'; expected one of \['cost', 'success'\]"):
        back.table("costs")


def test_saving_refuses_a_file_and_finished_results_and_clears_an_interrupted_save(tmp_path):
    res = _results()
    (tmp_path / "f").write_text("x")
    with pytest.raises(FileExistsError, match=r"/f is a file, not a directory$"):
        res.save(tmp_path / "f")
    res.save(tmp_path / "r")
    with pytest.raises(FileExistsError, match=r"/r already holds results; choose another directory or pass "
                                              r"overwrite=True$"):
        res.save(tmp_path / "r")
    (tmp_path / "r" / "trajectories.new").mkdir()
    (tmp_path / "r" / "trajectories.new" / "left.npz").write_bytes(b"from a save that was interrupted")
    res.save(tmp_path / "r", overwrite=True)
    assert list((tmp_path / "r").glob("**/left.npz")) == [] and not (tmp_path / "r" / "trajectories.new").exists()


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
    (d / "config.json").write_text(json.dumps({k: v for k, v in cfg.items() if k not in ("format", "metric_info")}))
    assert Results.load(d).metric_info == {}
    (d / "config.json").write_text("[1, 2]")
    with pytest.raises(DamagedResultsError, match=r"config\.json is damaged: expected a JSON dict, got list$"):
        Results.load(d)
    (d / "config.json").write_text("{not json")
    with pytest.raises(DamagedResultsError, match=r"config\.json is damaged: JSONDecodeError: "):
        Results.load(d)
    (d / "config.json").write_text(json.dumps(cfg))
    cells = (d / "cells.csv").read_text()
    (d / "cells.csv").write_text(cells.replace(",1,", ",one,", 1))
    with pytest.raises(DamagedResultsError, match=r"cells\.csv is damaged: a value does not fit its column "
                                                  r"\(ValueError: "):
        Results.load(d)
    (d / "cells.csv").write_text(cells)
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
    with pytest.raises(DamagedResultsError, match=r"\.npz is damaged: (BadZipFile|ValueError|OSError)"):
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
