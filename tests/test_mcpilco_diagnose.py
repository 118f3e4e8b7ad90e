"""The MC-PILCO diagnosis against hand counts, the true model and a run's own files."""

import numpy as np
import pytest
import torch

from controlkit.cli import main
from controlkit.controllers.mcpilco.diagnose import diagnose_run, one_step_error, particle_envelope, saturation
from controlkit.core import DiscretizationSpec
from controlkit.core.rundir import RunDirError
from controlkit.core.trajectory import Trajectory
from controlkit.scenarios import build


def test_saturation_and_the_particle_envelope_count_by_hand():
    u = np.array([[9.95, 0.0], [1.0, -1.5], [-10.0, 0.5], [3.0, 1.99]])
    assert saturation(u, np.array([10.0, 2.0])) == pytest.approx(3 / 4)  # rows 0, 2 and 3 within 1 %
    assert saturation(u, np.array([10.0, 2.0]), within=0.0) == pytest.approx(1 / 4)
    g = np.random.default_rng(0)
    particles = g.uniform(-1, 1, (6, 50, 2))
    x = np.zeros((6, 2))
    x[4:, 1] = 5.0  # the plant leaves at sample 4
    assert particle_envelope(x, particles) == (pytest.approx(4 / 6), 4)
    assert particle_envelope(np.zeros((6, 2)), particles) == (1.0, None)
    from controlkit.core import ShapeError

    with pytest.raises(ShapeError, match="u_max must be 2 finite bounds > 0"):
        saturation(u, np.array([10.0, 0.0]))
    with pytest.raises(ShapeError, match="u must be"):
        saturation(u[:, 0], np.array([10.0]))
    with pytest.raises(ShapeError, match="particles"):
        particle_envelope(x, particles[:, :, :1])


class _TrueModel:
    """The plant's own discrete map with a predict(x, u) -> (mean, var) like a dynamics model's."""

    def __init__(self, plant, dt, offset=0.0):
        self.F, self.offset = plant.discretize(DiscretizationSpec(dt=dt, scheme="rk4", substeps=4)), offset

    def predict(self, X, U):
        m = np.stack([np.asarray(self.F(x, u)).ravel() for x, u in zip(X.numpy(), U.numpy())]) + self.offset
        return torch.as_tensor(m), torch.zeros_like(torch.as_tensor(m))


def test_one_step_error_is_zero_for_the_true_model_and_an_offset_over_the_rms_change():
    b = build("mcpilco-cartpole/swing-up")
    F = b.plant.discretize(DiscretizationSpec(dt=0.05, scheme="rk4", substeps=4))
    g = np.random.default_rng(1)
    x, u = [np.array([0.0, 0.0, 0.3, 0.0])], g.uniform(-5, 5, (30, 1))
    for k in range(30):
        x.append(np.asarray(F(x[-1], u[k])).ravel())
    x = np.array(x)
    np.testing.assert_allclose(one_step_error(_TrueModel(b.plant, 0.05), x, u), 0.0, atol=1e-12)
    change = np.sqrt(np.mean(np.diff(x, axis=0) ** 2, axis=0))
    np.testing.assert_allclose(one_step_error(_TrueModel(b.plant, 0.05, offset=0.01), x, u), 0.01 / change)
    from controlkit.core import ShapeError

    with pytest.raises(ShapeError, match=r"x must be \(T\+1, nx\) and u \(T, nu\)"):
        one_step_error(_TrueModel(b.plant, 0.05), x[:-1], u)


def test_a_runs_diagnosis_reads_its_trials(tmp_path):
    out = tmp_path / "run"
    assert main(["mcpilco", "cartpole-se-p2", "--smoke", "--trials", "2", "--seed", "3", "--out", str(out),
                 "--quiet"]) == 0
    t = diagnose_run(out)
    assert list(t["trial"]) == [0, 1]
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert list(t["success"]) == [bool(r["success"]) for r in summary["trials"]]
    tr = Trajectory.load(out / "trial_01" / "rollout.npz")
    u_max = np.asarray(json.loads((out / "config.json").read_text())["u_max"])
    assert t["saturation"].iloc[1] == saturation(tr.u, u_max)
    assert np.isfinite(t["model_error"]).all() and set(t["model_error_state"]) <= set(tr.state_names)
    assert ((0 <= t["inside"]) & (t["inside"] <= 1)).all()
    with pytest.raises(RunDirError, match="holds no MC-PILCO run"):
        diagnose_run(tmp_path / "none")
