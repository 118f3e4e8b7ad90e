"""A comparison's summary against statistics computed apart, the cells' order, and what a save writes."""

import json
import statistics
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from controlkit.compare import Results
from controlkit.compare.cells import CellResult
from controlkit.compare.results import DamagedResultsError, TrajectoryStore, results_dir
from controlkit.compare.stats import interval
from controlkit.core import Trajectory
from controlkit.core.rundir import RunDirError

SKEWED = [0.0, 0.0, 0.5, 1.0, 2.0, 3.0, 10.0, 100.0]  # mean 14.56, IQM 1.625: the two intervals differ


def _frame(groups):
    rows = [(s, c, i, m, v) for (s, c, m), xs in groups.items() for i, v in enumerate(xs)]
    return pd.DataFrame(rows, columns=["scenario", "controller", "seed", "metric", "value"])


def _cells(frame):
    return (frame[["scenario", "controller", "seed"]].drop_duplicates()
            .assign(status="ok", error="", wall_s=0.0).reset_index(drop=True))


def test_the_summary_columns_are_the_statistics_of_each_group():
    groups = {("b", "x", "cost"): SKEWED, ("a", "x", "cost"): [3.0, 5.0], ("a", "y", "cost"): [7.0],
              ("a", "y", "success"): [1.0, np.nan, 0.0]}
    f = _frame(groups)
    s = Results(f, _cells(f)).summary()
    assert list(s.columns) == ["scenario", "controller", "metric", "n", "mean", "std", "median", "ci_low", "ci_high",
                               "iqm", "iqm_low", "iqm_high"]
    # the groups in the table's order (first appearance), not sorted
    assert list(zip(s["scenario"], s["controller"], s["metric"])) == list(groups)
    row = s.iloc[0]
    assert row["n"] == 8 and row["mean"] == pytest.approx(statistics.fmean(SKEWED))
    assert row["std"] == pytest.approx(statistics.stdev(SKEWED)) and row["median"] == statistics.median(SKEWED)
    assert row["iqm"] == pytest.approx(sps.trim_mean(SKEWED, 0.25)) and row["iqm"] < 0.2 * row["mean"]
    assert (row["ci_low"], row["ci_high"]) == interval(np.array(SKEWED), "mean")
    assert (row["iqm_low"], row["iqm_high"]) == interval(np.array(SKEWED), "iqm")
    assert row["iqm_high"] < row["ci_high"]
    two, one, nan = s.iloc[1], s.iloc[2], s.iloc[3]
    assert two["n"] == 2 and two["std"] == pytest.approx(statistics.stdev([3.0, 5.0]))
    assert one["n"] == 1 and np.isnan(one["std"]) and one["mean"] == one["median"] == 7.0
    assert nan["n"] == 2 and nan["mean"] == 0.5  # NaN values are not counted


def test_a_group_of_one_value_or_of_none_is_summarised_without_a_numpy_warning():
    f = _frame({("a", "x", "cost"): [2.0], ("a", "x", "success"): [np.nan, np.nan]})
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NumPy warns on the mean, std or median of too few values
        s = Results(f, _cells(f)).summary()
    one, none = s.iloc[0], s.iloc[1]
    assert one["n"] == 1 and one["mean"] == one["median"] == 2.0 and np.isnan(one["std"])
    assert none["n"] == 0 and np.isnan(none[["mean", "std", "median", "ci_low", "iqm"]].to_numpy(float)).all()


def test_cells_of_a_config_without_names_or_seeds_keep_their_order():
    cells = [CellResult(k, "ok", {"cost": 1.0}) for k in (("b", "x", 1), ("a", "x", 0))]
    for config in ({}, {"scenario_names": ["a", "b"]}, {"scenario_names": ["a", "b"], "controller_names": ["x"]}):
        res = Results.from_cells(cells, config, {})
        assert list(res.cells["scenario"]) == ["b", "a"] and res.config == config and res.metric_info == {}


def test_a_new_table_of_the_same_size_and_sum_is_summarised_anew():
    f = _frame({("a", "x", "cost"): [1.0, 2.0], ("a", "y", "cost"): [3.0, 4.0]})
    res = Results(f, _cells(f))
    assert list(res.summary()["mean"]) == [1.5, 3.5]
    res.frame = _frame({("a", "x", "cost"): [1.0, 3.0], ("a", "y", "cost"): [2.0, 4.0]})  # same length and sum
    assert list(res.summary()["mean"]) == [2.0, 3.0]


def test_the_wide_view_keeps_the_tables_order():
    f = _frame({("b", "x", "cost"): [1.0], ("a", "x", "cost"): [2.0]})
    w = Results(f, _cells(f)).wide()
    assert list(w["scenario"]) == ["b", "a"] and list(w["cost"]) == [1.0, 2.0]


def test_cells_are_put_in_the_configs_order_and_a_plain_mapping_of_trajectories_becomes_a_store():
    config = {"scenario_names": ["s2", "s1"], "controller_names": ["c2", "c1"], "seeds": [5, 4]}
    keys = [(s, c, n) for s in config["scenario_names"] for c in config["controller_names"] for n in config["seeds"]]
    shuffled = [keys[i] for i in (3, 0, 6, 1, 7, 2, 5, 4)] + [("s0", "c0", 0)]  # one the config does not name
    cells = [CellResult(k, "ok", {"cost": float(i)}) for i, k in enumerate(shuffled)]
    info = {"cost": {"unit": "", "better": "lower", "description": "summed"}}
    res = Results.from_cells(cells, config, info)
    assert list(res.cells[["scenario", "controller", "seed"]].itertuples(index=False, name=None)) == keys + [
        ("s0", "c0", 0)]
    assert res.metric_info == info and res.config == config
    t = Trajectory(t=np.arange(3) * 0.1, x=np.zeros((3, 1)), u=np.zeros((2, 1)))
    r = Results(res.frame, res.cells, {keys[0]: t})
    assert isinstance(r.trajectories, TrajectoryStore) and r.trajectories[keys[0]] is t and len(r.trajectories) == 1


def test_a_save_writes_a_config_with_paths_and_numpy_values_and_a_summary_without_an_index(tmp_path):
    f = _frame({("a", "x", "cost"): [1.0, 2.0]})
    res = Results(f, _cells(f), config={"scenario_names": ["a"], "out": Path("/x/y"), "n": np.int64(3)})
    res.save(tmp_path / "r")
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg["out"] == "/x/y" and cfg["n"] == "3"
    summary = pd.read_csv(tmp_path / "r" / "summary.csv")
    assert list(summary.columns) == list(res.summary().columns)


def test_a_comparison_saved_before_the_format_marker_is_recognised_and_a_foreign_folder_refused(tmp_path):
    f = _frame({("a", "x", "cost"): [1.0]})
    Results(f, _cells(f), config={"scenario_names": ["a"], "controller_names": ["x"], "seeds": [0]}).save(
        tmp_path / "r")
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    del cfg["format"]
    (tmp_path / "r" / "config.json").write_text(json.dumps(cfg))
    assert results_dir(tmp_path / "r").holds_run()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "config.json").write_text(json.dumps({"lr": 0.1}))
    with pytest.raises(RunDirError):
        results_dir(tmp_path / "other").holds_run()


def test_a_damaged_trajectory_is_named_with_the_readers_error(tmp_path):
    f = _frame({("a", "x", "cost"): [1.0]})
    t = Trajectory(t=np.arange(3) * 0.1, x=np.zeros((3, 1)), u=np.zeros((2, 1)))
    Results(f, _cells(f), {("a", "x", 0): t}).save(tmp_path / "r")
    (npz,) = (tmp_path / "r" / "trajectories").glob("*.npz")
    npz.write_bytes(npz.read_bytes()[:40])
    with pytest.raises(DamagedResultsError, match=r"\.npz is damaged: BadZipFile: File is not a zip file$"):
        Results.load(tmp_path / "r")


def test_an_empty_table_is_named_with_the_parsers_error(tmp_path):
    f = _frame({("a", "x", "cost"): [1.0]})
    Results(f, _cells(f)).save(tmp_path / "r")
    (tmp_path / "r" / "results.csv").write_text("")
    with pytest.raises(DamagedResultsError, match=r"results\.csv is damaged: EmptyDataError: No columns to parse"):
        Results.load(tmp_path / "r")
