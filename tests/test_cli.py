"""The command line: describe, simulate round trips, and every bad input."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from controlkit.cli import main
from controlkit.core import make_plant
from controlkit.sim import Simulator

CASES = [("mcpilco-cartpole", None, "0,0,0.1,0"), ("qube", None, "0.1,-0.2,0,0"),
         ("ball-balancer", None, "0,0,0.05,-0.03,0,0,0,0"), ("quanser-cartpole", "short", "0,0.1,0,0"),
         ("quanser-cartpole", "long", "0,3.0,0,0")]


def _write_inputs(path, names, U):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        w.writerows(U.tolist())


def _read(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.mark.parametrize("plant_name,variant,x0", CASES)
def test_describe_json(plant_name, variant, x0, capsys):
    args = ["describe", plant_name, "--json"] + (["--variant", variant] if variant else [])
    assert main(args) == 0
    d = json.loads(capsys.readouterr().out)
    plant = make_plant(plant_name, variant)
    assert [s["name"] for s in d["states"]] == list(plant.state_names)
    assert [s["name"] for s in d["inputs"]] == list(plant.input_names)
    for s in d["states"]:
        assert {"name", "unit", "low", "high", "angle"} <= set(s)
    for s in d["inputs"]:
        assert {"name", "unit", "low", "high"} <= set(s)
    assert d["params"] == plant.params.to_dict()
    assert main(["describe", plant_name] + (["--variant", variant] if variant else [])) == 0
    assert "params:" in capsys.readouterr().out


@pytest.mark.parametrize("scheme", ["reference", "rk4"])
@pytest.mark.parametrize("plant_name,variant,x0", CASES)
def test_simulate_round_trip(plant_name, variant, x0, scheme, tmp_path):
    plant = make_plant(plant_name, variant)
    U = np.random.default_rng(0).uniform(-3, 3, (25, plant.nu))
    _write_inputs(tmp_path / "in.csv", plant.input_names, U)
    args = ["simulate", plant_name, "--x0", x0, "--inputs", str(tmp_path / "in.csv"),
            "--out", str(tmp_path / "out.csv"), "--scheme", scheme] + (["--variant", variant] if variant else [])
    assert main(args) == 0
    header, data = _read(tmp_path / "out.csv")
    assert header == ["t", *plant.state_names]
    assert data.shape == (26, plant.nx + 1)
    sim = Simulator.reference(plant) if scheme == "reference" else Simulator(plant, plant.reference().dt, scheme="rk4")
    expected = sim.simulate(plant.complete_state(np.array(x0.split(","), float)), U)
    np.testing.assert_allclose(data[:, 1:], expected, rtol=1e-15, atol=0)  # repr() round-trips float64
    np.testing.assert_allclose(data[:, 0], np.arange(26) * plant.reference().dt, rtol=1e-12)


def test_simulate_options_dt_substeps_and_seeded_noise(tmp_path):
    _write_inputs(tmp_path / "in.csv", ["V"], np.ones((10, 1)))
    base = ["simulate", "quanser-cartpole", "--x0", "0,0,0,0", "--inputs", str(tmp_path / "in.csv")]
    assert main(base + ["--out", str(tmp_path / "a.csv"), "--dt", "0.01", "--scheme", "cvodes"]) == 0
    _, a = _read(tmp_path / "a.csv")
    assert a[-1, 0] == pytest.approx(0.1)
    for name in ("n1", "n2"):
        assert main(base + ["--out", str(tmp_path / f"{name}.csv"), "--action-noise", "1e-6", "--seed", "7"]) == 0
    assert main(base + ["--out", str(tmp_path / "n0.csv")]) == 0
    n1, n2, n0 = (_read(tmp_path / f"{n}.csv")[1] for n in ("n1", "n2", "n0"))
    np.testing.assert_array_equal(n1, n2)
    assert 0 < np.abs(n1 - n0).max() < 1e-6


BAD = [
    (["simulate", "segway", "--x0", "0"], "unknown plant 'segway'"),
    (["simulate", "qube", "--x0", "0,0,0"], "--x0 has 3 values, expected 4"),
    (["simulate", "qube", "--x0", "0,a,0,0"], "--x0 must be comma-separated numbers"),
    (["simulate", "qube", "--x0", "0,nan,0,0"], "--x0 must be finite"),
    (["simulate", "qube", "--x0", "0,0,0,0", "--scheme", "rk45"], "unknown scheme"),
    (["simulate", "qube", "--x0", "0,0,0,0", "--dt", "-1"], "--dt must be"),
    (["simulate", "qube", "--x0", "0,0,0,0", "--substeps", "0"], "--substeps must be"),
    (["simulate", "quanser-cartpole", "--variant", "medium", "--x0", "0,0,0,0"], "unknown QuanserCartPole variant"),
]


@pytest.mark.parametrize("args,message", BAD)
def test_bad_arguments(args, message, tmp_path, capsys):
    _write_inputs(tmp_path / "in.csv", ["V"], np.zeros((3, 1)))
    out = tmp_path / "out.csv"
    rc = main(args + ["--inputs", str(tmp_path / "in.csv"), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("content,message", [
    ("U\n1\n", "does not match the plant's inputs V"),
    ("V,W\n1,2\n", "does not match"),
    ("V\n1\nabc\n", "line 3, column V: 'abc' is not a number"),
    ("V\n1\nnan\n", "is not finite"),
    ("V\n", "no input rows"),
    ("", "is empty"),
    ("V\n1,2\n", "2 cells, expected 1"),
])
def test_bad_input_csv(content, message, tmp_path, capsys):
    (tmp_path / "in.csv").write_text(content)
    out = tmp_path / "out.csv"
    rc = main(["simulate", "qube", "--x0", "0,0,0,0", "--inputs", str(tmp_path / "in.csv"), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_missing_input_file(tmp_path, capsys):
    rc = main(["simulate", "qube", "--x0", "0,0,0,0", "--inputs", str(tmp_path / "nope.csv"),
               "--out", str(tmp_path / "o.csv")])
    assert rc == 2 and "cannot read" in capsys.readouterr().err


def test_console_script_runs_in_a_subprocess(tmp_path):
    (tmp_path / "in.csv").write_text("V\n1\n")
    exe = [sys.executable, "-m", "controlkit.cli"]
    ok = subprocess.run(exe + ["simulate", "qube", "--x0", "0,0,0,0", "--inputs", str(tmp_path / "in.csv"),
                               "--out", str(tmp_path / "o.csv")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run(exe + ["simulate", "qube", "--x0", "0,0", "--inputs", str(tmp_path / "in.csv"),
                                "--out", str(tmp_path / "p.csv")], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("controlkit: error:")
    assert not (tmp_path / "p.csv").exists()


def test_demo_writes_summary_and_plot(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for name in ("mcpilco-cartpole", "qube", "quanser-cartpole"):
        assert summary[name]["final_state_error_norm"] < 0.05
    assert (tmp_path / "lqr_balance.png").stat().st_size > 10000


def test_mcpilco_help_lists_every_registered_preset(capsys):
    from controlkit.controllers.mcpilco.experiments import PRESETS

    assert main(["mcpilco", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert len(PRESETS) == 12 and all(name in text for name in PRESETS)
