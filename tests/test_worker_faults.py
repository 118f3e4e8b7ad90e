"""Killed mid-run (SIGKILL): a Dask worker, or the whole compare then resumed; the table of a run left alone."""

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


def test_a_killed_compare_resumed_gives_the_uninterrupted_table(tmp_path):
    """SIGKILL of the whole `controlkit compare` mid-run, then --resume: the same table as a run left alone."""
    import subprocess
    import sys
    import time

    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 8\nscenarios = ["mcpilco-cartpole/balance", "qube/balance"]\n'
                   'controllers = ["lqr", "zero"]\nmetrics = ["success", "total_cost", "final_state_error"]\n')
    cmd = [sys.executable, "-m", "controlkit.cli", "compare", str(cfg), "--executor", "serial", "--quiet",
           "--no-figures"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.Popen(cmd + ["--out", str(tmp_path / "cut")], env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    cells = tmp_path / "cut" / "store" / "cells"
    t0 = time.monotonic()
    while p.poll() is None and len(list(cells.glob("*.json"))) < 4 and time.monotonic() - t0 < 120:
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    kept = len(list(cells.glob("*.json")))
    assert p.returncode == -signal.SIGKILL and 0 < kept < 32, kept  # killed mid-run, some cells stored
    assert subprocess.run(cmd + ["--out", str(tmp_path / "cut"), "--resume"], env=env,
                          capture_output=True).returncode == 0  # the dead writer's lock is taken over
    assert subprocess.run(cmd + ["--out", str(tmp_path / "whole")], env=env, capture_output=True).returncode == 0
    cut, whole = (pd.read_csv(tmp_path / d / "results.csv").sort_values(["scenario", "controller", "seed", "metric"])
                  .reset_index(drop=True) for d in ("cut", "whole"))
    pd.testing.assert_frame_equal(cut, whole)
