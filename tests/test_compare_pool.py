"""A comparison's work outside the cells on a process pool (the checks, the figures) gives what it gives in one
process; saving copies the stored trajectories unchanged."""

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd
import pytest

from controlkit.compare import Results, compare, plan
from controlkit.compare.plots import plot_comparison, plot_scenario_trajectories
from controlkit.compare.results import TrajectoryStore
from controlkit.compare.run import load_store
from controlkit.controllers.registry import load_controller
from controlkit.core import ConfigError

pytestmark = pytest.mark.workers


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """A comparison kept in a store: its trajectories are files there."""
    root = tmp_path_factory.mktemp("pool")
    res = compare(["qube/balance", "mcpilco-cartpole/balance"], ["lqr", "zero"], seeds=[100, 101],
                  store=root / "store", progress=False)
    return root, res


def test_the_figures_drawn_on_a_process_pool_are_the_serial_ones(stored, tmp_path):
    import matplotlib.image as mpimg

    _, res = stored
    assert res.trajectories.in_memory() == 0  # each figure job is sent file names, not trajectories
    serial = plot_comparison(res, tmp_path / "serial")
    with ProcessPoolExecutor(2) as ex:
        pooled = plot_comparison(res, tmp_path / "pool", executor=ex)
    assert [p.name for p in serial] == [p.name for p in pooled]
    assert {"trajectories_qube+balance.png", "box_total_cost.png", "compute_times.png"} <= {p.name for p in serial}
    for a, b in zip(serial, pooled):  # the same pixels: colours, lines and seeds as in one process
        np.testing.assert_array_equal(mpimg.imread(a), mpimg.imread(b), err_msg=a.name)
    # a job sees its own scenario's trajectories only, and draws what the whole comparison would
    whole = plot_scenario_trajectories(res, "qube/balance", tmp_path / "whole.png")
    job = tmp_path / "pool" / "trajectories_qube+balance.png"
    np.testing.assert_array_equal(mpimg.imread(whole), mpimg.imread(job))


def test_a_misfit_is_refused_the_same_when_the_checks_run_on_a_process_pool():
    with ProcessPoolExecutor(2) as ex:
        with pytest.raises(ConfigError, match="computed-torque on qube/balance: needs a tracking task"):
            plan(["qube/balance", "ur5/tracking"], ["zero", "computed-torque"], 1, executor=ex)
        cells = plan(["qube/balance", "ur5/tracking"], ["zero"], [3, 4], executor=ex)
        zero = load_controller("zero").build({})
        with pytest.raises(ConfigError, match="z on qube/balance: it cannot be sent to a worker process"):
            plan(["qube/balance"], {"z": lambda *a: zero(*a)}, 1, executor=ex)  # a lambda does not pickle
    assert [c.key for c in cells] == [("qube/balance", "zero", 3), ("qube/balance", "zero", 4),
                                      ("ur5/tracking", "zero", 3), ("ur5/tracking", "zero", 4)]


def test_saving_copies_the_stored_trajectories_and_may_rewrite_its_own_folder(stored, tmp_path):
    root, res = stored
    res.save(tmp_path / "r")
    back = Results.load(tmp_path / "r")
    assert back.trajectories.keys() == res.trajectories.keys()
    for k in res.trajectories:
        a, b = res.trajectories[k], back.trajectories[k]
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.compute_s, b.compute_s)
    # trajectories read from the very folder that is rewritten
    own = Results(back.frame, back.cells, _files_of(tmp_path / "r"))
    own.save(tmp_path / "r", overwrite=True)
    again = Results.load(tmp_path / "r")
    for k in res.trajectories:
        np.testing.assert_array_equal(again.trajectories[k].x, res.trajectories[k].x)
    assert not (tmp_path / "r" / "trajectories.new").exists()
    pd.testing.assert_frame_equal(load_store(root / "store").frame, res.frame)
    plain = Results(back.frame, back.cells, dict(back.trajectories.items()))  # a plain mapping is taken too
    assert isinstance(plain.trajectories, TrajectoryStore) and len(plain.trajectories) == len(res.trajectories)


def _files_of(d):
    from controlkit.compare.cells import cell_slug

    cells = pd.read_csv(d / "cells.csv")
    return TrajectoryStore({(s, c, int(n)): d / "trajectories" / f"{cell_slug(s, c, int(n))}.npz"
                            for s, c, n in cells[["scenario", "controller", "seed"]].itertuples(index=False)})
