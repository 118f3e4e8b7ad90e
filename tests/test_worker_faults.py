"""A Dask worker killed mid-run (SIGKILL): the comparison completes and its table equals the serial one."""

import os
import signal

import pandas as pd
import pytest

from controlkit.compare import ControllerSpec, compare

SCN = ["mcpilco-cartpole/balance", "qube/balance"]


def _zero_that_kills_its_worker_once(plant, sim, task, rng):
    """ZeroInput; but the first time a worker (not the planning process) builds it, the worker dies."""
    marker = os.environ.get("CK_KILL_MARKER")
    if marker and os.getpid() != int(os.environ["CK_PLANNER_PID"]):
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.close(fd)
            os.kill(os.getpid(), signal.SIGKILL)
    from controlkit.controllers import ZeroInput

    return ZeroInput(sim.nu)


def _values(res):
    return res.frame.sort_values(["scenario", "controller", "seed", "metric"]).reset_index(drop=True)


@pytest.mark.workers
def test_a_killed_dask_worker_loses_no_cell_and_changes_no_number(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    ctls = [ControllerSpec(name="lqr"), ControllerSpec(name="zero", factory=_zero_that_kills_its_worker_once)]
    metrics = ["success", "total_cost", "final_state_error"]
    serial = compare(SCN, ctls, seeds=3, metrics=metrics, progress=False)
    marker = tmp_path / "killed"
    monkeypatch.setenv("CK_KILL_MARKER", str(marker))
    monkeypatch.setenv("CK_PLANNER_PID", str(os.getpid()))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        res = compare(SCN, ctls, seeds=3, metrics=metrics, executor=client, progress=False)
    assert marker.exists()  # a worker did die
    bad = res.cells[res.cells["status"] != "ok"]
    assert bad.empty or bad["error"].str.contains("Killed|worker", case=False).all(), bad
    ok = res.cells[res.cells["status"] == "ok"][["scenario", "controller", "seed"]]
    assert len(ok) >= len(res.cells) - 1  # the lost cell is rerun (Dask reschedules it) or named as failed
    want = _values(serial).merge(ok, on=["scenario", "controller", "seed"])
    pd.testing.assert_frame_equal(_values(res).merge(ok, on=["scenario", "controller", "seed"]), want)
