"""Run directories: foreign files are never overwritten, one writer at a time, damaged results named in one line."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from controlkit.cli import main
from controlkit.core.rundir import LOCK_NAME, RunDirError, RunLock, claim

CFG = 'seeds = 2\nscenarios = ["qube/balance"]\ncontrollers = ["lqr", "zero"]\n'


def _snapshot(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _one_line_error(capsys):
    err = capsys.readouterr().err
    assert err.startswith("controlkit: error:") and err.count("\n") == 1, err
    return err


def test_claim_tells_new_own_and_foreign_directories_apart(tmp_path):
    assert claim(tmp_path / "new", "x/1", what="x run") is False
    (tmp_path / "empty").mkdir()
    assert claim(tmp_path / "empty", "x/1", what="x run") is False
    own = tmp_path / "own"
    own.mkdir()
    (own / "config.json").write_text(json.dumps({"format": "x/1"}))
    assert claim(own, "x/1", what="x run") is True
    for files, msg in (({"config.json": '{"mine": 1}'}, "not a controlkit run"),
                       ({"config.json": '{"format": "y/1"}'}, "'y/1' run"),
                       ({"config.json": "{broken"}, "damaged"),
                       ({"notes.txt": "mine"}, "not empty and holds no x run")):
        d = tmp_path / f"d{len(list(tmp_path.iterdir()))}"
        d.mkdir()
        for name, text in files.items():
            (d / name).write_text(text)
        before = _snapshot(d)
        with pytest.raises(RunDirError, match=msg):
            claim(d, "x/1", what="x run")
        assert _snapshot(d) == before
    assert claim(tmp_path / "legacy", "x/1", what="x run", legacy=lambda c: "seed" in c) is False
    (tmp_path / "f").write_text("")
    with pytest.raises(RunDirError, match="is a file"):
        claim(tmp_path / "f", "x/1", what="x run")


def test_the_lock_admits_one_writer_takes_over_a_dead_ones_and_is_reentrant(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": sleeper.pid, "host": socket.gethostname(),
                                                      "started": "now"}))
        with pytest.raises(RunDirError, match=f"in use by pid {sleeper.pid}"):
            RunLock(tmp_path).acquire()
    finally:
        sleeper.kill()
        sleeper.wait()
    # the holder is gone: its lock is stale and taken over
    with RunLock(tmp_path) as lock:
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
        with RunLock(tmp_path):  # the same process again: re-entrant
            pass
        assert lock.path.exists()
    assert not (tmp_path / LOCK_NAME).exists()
    # a lock of another host is never judged stale from here
    (tmp_path / LOCK_NAME).write_text(json.dumps({"pid": 1, "host": "elsewhere", "started": "now"}))
    with pytest.raises(RunDirError, match="pid 1 on elsewhere"):
        RunLock(tmp_path).acquire()


def test_mcpilco_refuses_a_directory_holding_a_users_config_and_leaves_it(tmp_path, capsys):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "config.json").write_text('{"mine": 1}')
    assert main(["mcpilco", "cartpole-se-p2", "--smoke", "--trials", "1", "--out", str(d), "--quiet"]) == 2
    assert "not a controlkit run" in _one_line_error(capsys)
    assert _snapshot(d) == {"config.json": b'{"mine": 1}'}


def test_mcpilco_fit_will_not_start_over_a_finished_run(tmp_path):
    from controlkit.controllers.mcpilco.experiments import build

    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=1)
    trainer.fit(sim, task, seed=0, run_dir=tmp_path / "r", progress=False)
    before = _snapshot(tmp_path / "r")
    with pytest.raises(RunDirError, match="already holds an MC-PILCO run"):
        trainer.fit(sim, task, seed=0, run_dir=tmp_path / "r", progress=False)
    assert _snapshot(tmp_path / "r") == before
    assert json.loads((tmp_path / "r" / "config.json").read_text())["format"] == "controlkit.MCPilco/1"


def test_compare_refuses_a_users_directory_a_busy_one_and_an_unreachable_scheduler(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(CFG)
    users = tmp_path / "users"
    users.mkdir()
    (users / "thesis.tex").write_text("mine")
    assert main(["compare", str(cfg), "--out", str(users), "--quiet"]) == 2
    assert "holds no comparison" in _one_line_error(capsys)
    assert _snapshot(users) == {"thesis.tex": b"mine"}
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / LOCK_NAME).write_text(json.dumps({"pid": 1, "host": "elsewhere", "started": "now"}))
    assert main(["compare", str(cfg), "--out", str(busy), "--quiet"]) == 2
    assert "in use by pid 1 on elsewhere" in _one_line_error(capsys)
    assert sorted(p.name for p in busy.iterdir()) == [LOCK_NAME]
    pytest.importorskip("distributed")
    gone = tmp_path / "gone"
    assert main(["compare", str(cfg), "--out", str(gone), "--quiet", "--executor", "dask",
                 "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "cannot reach the Dask scheduler" in _one_line_error(capsys)
    assert not gone.exists()


def test_two_compares_into_one_directory_one_runs_the_other_is_refused(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 6\nscenarios = ["qube/balance", "mcpilco-cartpole/balance"]\n'
                   'controllers = ["lqr", "nmpc"]\n')
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "controlkit.cli", "compare", str(cfg), "--out", str(out), "--no-figures", "--quiet"]
    a = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(600):  # until the first holds the lock
            if (out / LOCK_NAME).exists():
                break
            if a.poll() is not None:
                break
            time.sleep(0.05)
        # paused while the second starts, so that it cannot finish first on a loaded machine
        a.send_signal(signal.SIGSTOP)
        assert (out / LOCK_NAME).exists(), "the first compare finished before it could be paused"
        b = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    finally:
        a.send_signal(signal.SIGCONT)
        a_out, a_err = a.communicate(timeout=600)
    assert a.returncode == 0, a_err
    assert b.returncode == 2 and b.stderr.count("\n") == 1 and "in use by pid" in b.stderr, b.stderr
    assert "Traceback" not in b.stderr + a_err


def test_report_on_damaged_results_names_the_file_in_one_line(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(CFG)
    out = tmp_path / "o"
    assert main(["compare", str(cfg), "--out", str(out), "--quiet", "--no-figures"]) == 0
    capsys.readouterr()
    good = (out / "results.csv").read_text()
    for name, text, msg in (("results.csv", good[:20], "results.csv is damaged"),
                            ("results.csv", "", "results.csv is damaged"),
                            ("cells.csv", "scenario,controller\nx,y\n", "cells.csv is damaged"),
                            ("config.json", "[1, 2", "config.json is damaged"),
                            ("config.json", '{"format": "controlkit.MCPilco/1"}', "not a saved comparison")):
        keep = (out / name).read_bytes()
        (out / name).write_text(text)
        assert main(["report", str(out), "--no-figures"]) == 2, name
        assert msg in _one_line_error(capsys)
        (out / name).write_bytes(keep)
    npz = next((out / "trajectories").glob("*.npz"))
    npz.write_bytes(npz.read_bytes()[:100])
    assert main(["report", str(out), "--no-figures"]) == 2
    assert f"{npz.name} is damaged" in _one_line_error(capsys)


def test_a_pickled_array_in_a_saved_trajectory_is_refused_not_executed(tmp_path):
    import numpy as np

    from controlkit.core.trajectory import Trajectory

    f = tmp_path / "t.npz"
    np.savez(f, t=np.arange(3.0), x=np.array([object()] * 3, dtype=object), u=np.zeros((2, 1)))
    with pytest.raises(ValueError, match="allow_pickle"):
        Trajectory.load(f)


def test_check_identity_names_each_difference_and_lets_resumable_ones_pass(tmp_path):
    import json

    from controlkit.core.rundir import RunDirError, check_identity

    check_identity(tmp_path / "new", {"seed": 1}, what="x run")  # nothing stored: nothing to compare
    (tmp_path / "config.json").write_text(json.dumps({"format": "f/1", "seed": 1, "config": {"a": 1, "n": 3}}))
    check_identity(tmp_path, {"seed": 1, "config": {"a": 1, "n": 3}}, what="x run")
    check_identity(tmp_path, {"seed": 1, "config": {"a": 1, "n": 5}}, what="x run", ignore=("config.n ",))
    with pytest.raises(RunDirError, match=r"another x run; differing: config\.a \(stored 1, asked 2\); seed"):
        check_identity(tmp_path, {"seed": 2, "config": {"a": 2, "n": 3}}, what="x run")
    (tmp_path / "config.json").write_text("{oops")
    with pytest.raises(RunDirError, match="config.json is damaged"):
        check_identity(tmp_path, {"seed": 1}, what="x run")


def test_run_dir_starts_resumes_refuses_and_names_damaged_files(tmp_path):
    from controlkit.core.rundir import RunDir

    class OwnError(RunDirError):
        pass

    rd = RunDir(tmp_path / "r", "demo/1", what="demo run", resumable=("config.n ",), error=OwnError)
    assert rd.start({"config": {"n": 2, "lr": 0.1}}, states=["x"]) is False  # new: config.json written
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg == {"format": "demo/1", "config": {"n": 2, "lr": 0.1}, "states": ["x"]}
    assert rd.start({"config": {"n": 5, "lr": 0.1}}) is True  # more n: the same run
    with pytest.raises(OwnError, match=r"config.lr \(stored 0.1, asked 0.2\)"):
        rd.start({"config": {"n": 2, "lr": 0.2}})
    # another format's directory is refused untouched, with the run's own error type
    other = RunDir(tmp_path / "r", "other/1", what="other run", error=OwnError)
    with pytest.raises(OwnError, match="'demo/1' run"):
        other.start({})
    assert json.loads((tmp_path / "r" / "config.json").read_text()) == cfg
    # JSON files: atomic writes, absent -> None, damaged or wrong -> one message naming the file and the remedy
    rd.write_json("log.json", {"rows": [1, 2]})
    assert rd.read_json("log.json") == {"rows": [1, 2]}
    assert rd.read_json("missing.json") is None
    problem = lambda v: None if isinstance(v.get("rows"), list) else "no rows"
    (tmp_path / "r" / "log.json").write_text('{"rows": 3}')
    with pytest.raises(OwnError, match=r"log.json is damaged \(no rows\); restore it"):
        rd.read_json("log.json", check=problem, recover="restore it")
    (tmp_path / "r" / "log.json").write_text('{"rows": [')
    with pytest.raises(OwnError, match="log.json is damaged"):
        rd.read_json("log.json", check=problem)
    with rd.lock():  # the run's one writer: another process is refused
        p = subprocess.run([sys.executable, "-c", "from controlkit.core.rundir import RunDir\n"
                            f"RunDir({str(tmp_path / 'r')!r}, 'demo/1', what='demo run').lock().acquire()"],
                           capture_output=True, text=True)
        assert p.returncode != 0 and f"in use by pid {os.getpid()}" in p.stderr
        assert "one writer per demo run" in p.stderr
    assert not (tmp_path / "r" / LOCK_NAME).exists()
