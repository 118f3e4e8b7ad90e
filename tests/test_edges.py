"""Reliability at the edges: failed integrations, damaged or foreign runs, bad flags, files, bounds, a fuzz test."""

import contextlib
import io
import json
import os
import shutil
import stat
import subprocess
import sys

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import plants
from controlkit.cli import main
from controlkit.controllers import LQR
from controlkit.core import ConfigError, DiscretizationSpec, ShapeError, SolverError
from controlkit.core.io import atomic_write_text
from controlkit.sim import Simulator


def _csv(path, name, rows):
    path.write_text(name + "\n" + "\n".join(str(v) for v in rows) + "\n")
    return path


# ------------------------------------------------------------------ failed integrations
@pytest.mark.parametrize("u", [1e300, 1e100, 1e10])
def test_a_failed_cvodes_integration_raises_solver_error(u):
    sim = Simulator.reference(plants.MCPilcoCartPole())
    with pytest.raises(SolverError, match="CVODES failed at step 1 .*u=\\[") as info:
        sim.simulate(np.zeros(4), np.array([[1.0], [u], [1.0]]))
    assert "\n" not in str(info.value)
    with pytest.raises(SolverError, match="CVODES failed"):
        sim.step(np.zeros(4), [u])
    X = sim.simulate(np.zeros(4), np.ones((3, 1)))  # and ordinary inputs still work
    assert np.all(np.isfinite(X)) and not np.allclose(X[-1], 0)


def test_cli_failed_integration_one_line_and_no_file(tmp_path, capfd):
    inp = _csv(tmp_path / "in.csv", "u", [1e300, 0.0])
    out = tmp_path / "out.csv"
    rc = main(["simulate", "mcpilco-cartpole", "--x0", "0,0,0,0", "--inputs", str(inp), "--out", str(out)])
    err = capfd.readouterr().err
    assert rc == 1 and not out.exists()
    assert err.startswith("controlkit: error: MCPilcoCartPole: CVODES failed at step 0") and err.count("\n") == 1


# ------------------------------------------------------------------ MC-PILCO run directories
def _mcpilco(out, *extra):
    return main(["mcpilco", "cartpole-se-p2", "--smoke", "--trials", "2", "--seed", "3", "--out", str(out), "--quiet",
                 *extra])


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mc") / "run"
    assert _mcpilco(out) == 0
    return out


def _one_line(capfd):
    err = capfd.readouterr().err
    assert err.startswith("controlkit: error:") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_resume_refuses_another_seed_or_preset(smoke_run, tmp_path, capfd):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    assert main(["mcpilco", "cartpole-se-p2", "--smoke", "--trials", "2", "--seed", "7", "--out", str(run), "--quiet",
                 "--resume"]) == 2
    assert "seed (stored 3, asked 7)" in _one_line(capfd)
    assert main(["mcpilco", "cartpole-se", "--smoke", "--trials", "2", "--seed", "3", "--out", str(run), "--quiet",
                 "--resume"]) == 2
    err = _one_line(capfd)
    assert "scenario (stored \"cartpole-se-p2\", asked \"cartpole-se\")" in err and "config.gp.kernel.kind" in err
    assert json.loads((run / "summary.json").read_text())["seed"] == 3  # untouched


def test_damaged_run_files_are_named_and_a_moved_trial_is_rerun_bit_for_bit(smoke_run, tmp_path, capfd):
    run = tmp_path / "run"
    shutil.copytree(smoke_run, run)
    original = torch.load(run / "trial_01" / "policy.pt", weights_only=True)
    (run / "trial_01" / "policy.pt").write_bytes((run / "trial_01" / "policy.pt").read_bytes()[:50])
    assert _mcpilco(run, "--resume", "--trials", "3") == 2
    err = _one_line(capfd)
    assert "trial_01 is damaged" in err and "move" in err and "continue after trial 0" in err
    shutil.move(run / "trial_01", tmp_path / "trial_01.damaged")  # as the message says
    assert _mcpilco(run, "--resume") == 0
    capfd.readouterr()
    again = torch.load(run / "trial_01" / "policy.pt", weights_only=True)
    assert all(torch.equal(original[k], again[k]) for k in original)
    assert [t["trial"] for t in json.loads((run / "summary.json").read_text())["trials"]] == [0, 1]
    # a missing trial in the middle, and a truncated summary
    shutil.rmtree(run / "trial_00")
    assert _mcpilco(run, "--resume") == 2
    assert "trial_00 is missing" in _one_line(capfd)
    (run / "summary.json").write_text('{"trials": [')
    assert _mcpilco(run, "--resume") == 2
    assert "summary.json is damaged" in _one_line(capfd)


def test_mcpilco_out_and_seed_checks(tmp_path, capfd):
    theirs = tmp_path / "mine"
    theirs.mkdir()
    (theirs / "config.json").write_text("{}")  # looks like a run only by name: resume must not mix it
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("keep me")
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    cases = [(["--seed", "-1", "--out", str(tmp_path / "o")], "--seed must be >= 0"),
             (["--out", str(a_file)], "is a file"),
             (["--out", str(tmp_path / "notes")], "holds no MC-PILCO run"),
             (["--out", str(a_file / "sub")], "cannot write")]
    for extra, match in cases:
        assert main(["mcpilco", "cartpole-se-p2", "--smoke", "--quiet", *extra]) == 2
        assert match in _one_line(capfd)
    assert (tmp_path / "notes" / "todo.txt").read_text() == "keep me"
    assert sorted(p.name for p in (tmp_path / "notes").iterdir()) == ["todo.txt"]


def test_ctrl_c_in_mcpilco_says_how_to_resume(tmp_path, capfd, monkeypatch):
    from controlkit.controllers.mcpilco import trainer

    def interrupted(self, *a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer.MCPilco, "fit", interrupted)
    assert _mcpilco(tmp_path / "r") == 130
    err = capfd.readouterr().err
    assert "interrupted" in err and "--resume" in err and err.count("\n") == 1


# ------------------------------------------------------------------ simulate flags and files
def test_simulate_flags_files_and_bom(tmp_path, capfd):
    inp = tmp_path / "in.csv"
    inp.write_bytes("\ufeffV\n1.0\n0.5\n".encode())  # an Excel export
    out = tmp_path / "out.csv"
    base = ["simulate", "qube", "--x0", "0,0,0,0", "--inputs", str(inp)]
    assert main(base + ["--out", str(out)]) == 0
    first = out.read_text()
    assert main(base + ["--out", str(out)]) == 2
    assert "--force" in _one_line(capfd)
    assert main(base + ["--out", str(out), "--force", "--dt", "0.02"]) == 0 and out.read_text() != first
    for extra, match in ((["--action-noise", "-1"], "--action-noise"),
                         (["--action-noise", "nan"], "--action-noise"),
                         (["--action-noise", "1e-3", "--seed", "-1"], "--seed"),
                         (["--substeps", "100000000"], "--substeps must be in 1..100000"),
                         (["--out", str(tmp_path)], "is a directory"),
                         (["--out", str(out / "x.csv")], "cannot write")):
        args = base + (["--out", str(tmp_path / "n.csv")] if "--out" not in extra else []) + extra
        assert main(args) == 2, extra
        assert match in _one_line(capfd)
    assert not (tmp_path / "n.csv").exists()
    sim = ["simulate", "qube", "--inputs", str(inp)]
    assert main(sim + ["--x0", "0,1e300,0,0", "--out", str(tmp_path / "w.csv")]) == 0
    # theta is bounded; a huge arm angle is simulated, with a warning
    assert main(sim + ["--x0", "1e300,0,0,0", "--out", str(tmp_path / "v.csv")]) == 0
    assert "warning: x0 theta = 1e+300 is outside its declared range" in capfd.readouterr().err


def test_describe_into_a_closed_pipe_is_quiet():
    # stdout is a pipe whose reader has already gone: every write fails with EPIPE
    code = ("import os, sys; r, w = os.pipe(); os.close(r); os.dup2(w, 1); "
            "from controlkit.cli import main; sys.exit(main(['describe', 'ur5']))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 141, p.stderr
    assert "Traceback" not in p.stderr and "BrokenPipe" not in p.stderr and "Exception ignored" not in p.stderr


def test_atomic_writes_honour_the_umask_and_keep_a_files_mode(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "a")
        assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o644
        os.chmod(tmp_path / "a.txt", 0o640)
        atomic_write_text(tmp_path / "a.txt", "b")
        assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o640
        os.umask(0o077)
        atomic_write_text(tmp_path / "b.txt", "b")
        assert stat.S_IMODE(os.stat(tmp_path / "b.txt").st_mode) == 0o600
    finally:
        os.umask(old)


# ------------------------------------------------------------------ bounds and the Python API
def test_substeps_are_bounded_and_many_are_folded_not_unrolled():
    with pytest.raises(ConfigError, match="substeps must be <= 100000"):
        DiscretizationSpec(dt=0.05, substeps=100_000_000)
    p = plants.MCPilcoCartPole()
    x = np.array([0.1, 0.2, 2.0, 0.5])
    unrolled = np.asarray(p.discretize(DiscretizationSpec(dt=0.05, substeps=64))(x, 1.0)).ravel()
    folded = np.asarray(p.discretize(DiscretizationSpec(dt=0.05, substeps=65))(x, 1.0)).ravel()
    np.testing.assert_allclose(folded, unrolled, rtol=0, atol=1e-12)  # RK4 error at h = dt/64 is ~1e-12 already


def test_api_checks_types_and_shapes():
    from controlkit.models.gp import GPConfig

    for bad in ({"sod": 0}, {"kernel": "se"}, {"train_noise": "yes"}, {"lr": "1"}, {"jitter": 0.0}):
        with pytest.raises(ConfigError):
            GPConfig(**bad)
    qube = plants.Qube()
    x, u = qube.equilibria()["up"]
    with pytest.raises(ShapeError, match="Q has shape \\(3, 3\\), expected \\(4, 4\\)"):
        LQR.from_plant(qube, x, u, np.eye(3), np.eye(1), 0.01)


def test_gp_predict_accepts_arrays_and_float32():
    from controlkit.data.features import VelocityTarget
    from controlkit.models.gp import GPConfig, GPDynamicsModel

    p = plants.MCPilcoCartPole()
    sim = Simulator(p, 0.05)
    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 4))
    U = rng.uniform(-5, 5, (40, 1))
    Xn = np.stack([sim.step(x, u) for x, u in zip(X, U)])
    m = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05), GPConfig(max_iters=5)).fit(X, U, Xn)
    ref, _ = m.predict(torch.as_tensor(X[:3]), torch.as_tensor(U[:3]))
    for xs, us in ((X[:3], U[:3]), (X[:3].tolist(), U[:3].tolist()),
                   (torch.as_tensor(X[:3], dtype=torch.float32), torch.as_tensor(U[:3], dtype=torch.float32))):
        mean, var = m.predict(xs, us)
        assert mean.dtype == torch.float64 and mean.shape == (3, 4)
        np.testing.assert_allclose(mean.numpy(), ref.numpy(), rtol=1e-5, atol=1e-6)
    with pytest.raises(ShapeError):
        m.predict(X[0], U[0])
    with pytest.raises(TypeError, match="arrays of numbers"):
        m.predict([["a"] * 4], [[1.0]])


# ------------------------------------------------------------------ fuzz
_NUM = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                 st.sampled_from([0.0, 1e300, -1e300, 1e10, 5.0, -5.0]))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(plant=st.sampled_from(["qube", "mcpilco-cartpole", "quanser-cartpole", "ball-balancer"]),
       x0=st.lists(_NUM, min_size=0, max_size=11), u=st.lists(_NUM, min_size=0, max_size=4),
       n_cols=st.integers(1, 3), flags=st.lists(st.sampled_from(
           [["--dt", "0.01"], ["--dt", "-1"], ["--dt", "nan"], ["--dt", "1e9"], ["--substeps", "0"],
            ["--substeps", "3"],
            ["--scheme", "rk4"], ["--scheme", "euler"], ["--scheme", "cvodes"], ["--scheme", "bogus"],
            ["--variant", "long"], ["--variant", "nope"], ["--action-noise", "1e-6"], ["--seed", "-3"]]), max_size=3))
def test_fuzz_simulate_exit_codes_and_outputs(tmp_path_factory, plant, x0, u, n_cols, flags):
    d = tmp_path_factory.mktemp("fz")
    names = {"qube": "V", "mcpilco-cartpole": "u", "quanser-cartpole": "V", "ball-balancer": "V_x,V_y"}[plant]
    header = names if n_cols == 1 else ",".join([names] * n_cols)
    width = len(names.split(","))
    rows = [",".join(repr(v) for v in u[i:i + width]) for i in range(0, max(len(u), 1), width)] if u else []
    (d / "in.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    out = d / "out.csv"
    argv = ["simulate", plant, "--x0", ",".join(repr(v) for v in x0) or "''", "--inputs", str(d / "in.csv"),
            "--out", str(out)] + [f for pair in flags for f in pair]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(argv)  # an exception escaping main() fails the test: that would be a traceback
    err = err.getvalue()
    if rc == 0:
        X = np.loadtxt(out, delimiter=",", skiprows=1, ndmin=2)
        assert np.all(np.isfinite(X)), "a non-finite output was written"
        assert X.shape[0] >= 2
        if any(v != 0 for v in x0) or any(v != 0 for v in u[: (len(u) // width) * width]):
            assert np.any(X[:, 1:] != 0), "an all-zero output for a non-zero start or input"
    else:
        assert rc in (1, 2), (rc, err)
        errors = [ln for ln in err.splitlines() if ln.startswith("controlkit: error:")]
        assert len(errors) == 1 and not out.exists(), err


# compare configs: TOML within and outside the schema; exit 0 with a valid table, or exit 2 with one line
def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if v == v and abs(v) != float("inf") else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(v)


_SCN = st.sampled_from(["qube/balance", "mcpilco-cartpole/balance", "qube/nope", "", 3])
_CTL_NAME = st.sampled_from(["lqr", "zero", "lqr-cheap", "bogus"])
_SETTINGS = st.dictionaries(st.sampled_from(["r", "q_floor", "horizon", "solver", "zzz"]),
                            st.one_of(st.sampled_from([0.5, -1.0, 0, 1e300, "ipopt", "x"]), st.floats(width=32)),
                            max_size=2)
_CONTROLLER = st.fixed_dictionaries({"name": _CTL_NAME}, optional={
    "kind": st.sampled_from(["lqr", "zero", "nmpc", "nokind", 1]), "settings": _SETTINGS,
    "scenarios": st.lists(_SCN, max_size=2), "extra": st.just(1),
    "seeds": st.sampled_from(["0..1", "2..1", [0], [-1], "x", 3]),
    "wall_budget_s": st.sampled_from([60, 0, -1.0, "x", 1e300, True])})
_CONFIG = st.fixed_dictionaries({}, optional={
    "seeds": st.one_of(st.integers(-2, 3), st.sampled_from(["0..1", "2..1", "x", "101..102", [0, 1], [-1], [0.5]])),
    "scenarios": st.lists(_SCN, max_size=2), "metrics": st.lists(st.sampled_from(["success", "total_cost", "bogus"]),
                                                                   max_size=2),
    "title": st.sampled_from(["t", 5]), "seedz": st.just(1),
    "order": st.sampled_from(["controllers", "scenarios", "random", 3])})


# configs inside the schema (cheap cells), often with one field replaced from the wide strategies above
_VALID = st.fixed_dictionaries({"seeds": st.sampled_from([1, 2, "101..102", [0, 3]]),
                                "scenarios": st.lists(st.sampled_from(["qube/balance", "mcpilco-cartpole/balance"]),
                                                      min_size=1, max_size=2, unique=True)},
                               optional={"metrics": st.sampled_from([["success"], ["success", "total_cost"]])})
_VALID_CTL = st.lists(st.fixed_dictionaries({"name": st.sampled_from(["lqr", "zero"])},
                                            optional={"settings": st.sampled_from([{}, {"r": 0.5}])}),
                      min_size=1, max_size=2, unique_by=lambda c: c["name"])


@st.composite
def _configs(draw):
    if draw(st.booleans()):
        return draw(_CONFIG), draw(st.lists(_CONTROLLER, max_size=2))
    cfg, ctls = draw(_VALID), draw(_VALID_CTL)
    if draw(st.booleans()):  # one field from outside the schema
        wild = draw(_CONFIG)
        if wild:
            k = draw(st.sampled_from(sorted(wild)))
            cfg = {**cfg, k: wild[k]}
        else:
            ctls = ctls + [draw(_CONTROLLER)]
    return cfg, ctls


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(parts=_configs(), garbage=st.sampled_from(["", "", "", "", "[[", "= 1"]))
def test_fuzz_compare_configs_exit_0_with_a_table_or_2_with_one_line(tmp_path_factory, parts, garbage):
    cfg, controllers = parts
    d = tmp_path_factory.mktemp("cf")
    text = "\n".join(f"{k} = {_toml_value(v)}" for k, v in cfg.items()) + "\n"
    for c in controllers:
        text += "\n[[controller]]\n" + "\n".join(f"{k} = {_toml_value(v)}" for k, v in c.items()) + "\n"
    (d / "c.toml").write_text(text + garbage + "\n")
    out, err = d / "out", io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = main(["compare", str(d / "c.toml"), "--out", str(out), "--quiet", "--no-figures"])
    err = err.getvalue()
    event(f"rc {rc}")
    if rc == 0:
        from controlkit.compare import Results

        res = Results.load(out)
        assert len(res.frame) > 0 and set(res.frame.columns) == {"scenario", "controller", "seed", "metric", "value"}
        assert (res.cells["status"].isin(["ok", "failed"])).all()
    else:
        assert rc == 2, (rc, err, text)
        assert err.startswith("controlkit: error:") and err.count("\n") == 1, (err, text)
        assert not out.exists() or not any(p for p in out.iterdir()), "a refused run left files"


def test_bad_inputs_found_by_trying_are_one_line_errors(tmp_path, capfd):
    """A config that is not UTF-8, a GP input that names no state, a setting out of range: one line, exit 2."""
    bad = tmp_path / "bin.toml"
    bad.write_bytes(b"\xff\xfe seeds = 1\n")
    assert main(["compare", str(bad), "--out", str(tmp_path / "o1")]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "is not UTF-8 text" in err
    cfg = tmp_path / "c.toml"
    cfg.write_text('seeds = 1\nscenarios = ["qube/balance"]\n[[controller]]\nname = "g"\nkind = "gp-mpc"\n'
                   'settings = { gp_drop_inputs = ["nonexistent"] }\n[[controller]]\nname = "n"\nkind = "nmpc"\n'
                   'settings = { horizon = -3 }\n')
    assert main(["compare", str(cfg), "--out", str(tmp_path / "o2")]) == 2  # refused before any cell runs
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and "gp_drop_inputs names states the plant does not have: ['nonexistent']" in err
    assert "n on qube/balance: ConfigError: horizon must be an integer >= 1, got -3" in err
    assert "cannot run as configured" in err and not (tmp_path / "o2").exists()


def test_rollout_refuses_what_is_not_a_controller_or_a_task():
    from controlkit.rollout import rollout
    from controlkit.scenarios import build

    b = build("qube/balance")
    with pytest.raises(ConfigError, match="controller must be a Controller"):
        rollout(b.sim, 5, b.task)
    with pytest.raises(ConfigError, match="task must be a controlkit Task, got str"):
        rollout(b.sim, LQR.from_plant(b.plant, *b.plant.equilibria()["up"], np.eye(4), np.eye(1), b.task.dt),
                "task")
