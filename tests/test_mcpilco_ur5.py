"""MC-PILCO's UR5 tracking preset (Scenario 6): the pieces it adds to the trainer, checked by hand."""

import json
import os

import numpy as np
import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from controlkit.controllers.mcpilco import MCPilco, MCPilcoConfig
from controlkit.controllers.mcpilco.experiments import PRESETS, build
from controlkit.core import ConfigError
from controlkit.policies import RBFPolicy, RBFPolicyConfig


def test_ur5_preset_has_scenario_6_settings_and_round_trips():
    cfg = PRESETS["ur5"].config
    assert (cfg.n_trials, cfg.exploration, cfg.exploration_pd, cfg.exploration_duration) == (2, "pd", (1.0, 0.01), 4.0)
    assert cfg.policy.n_basis == 400 and cfg.policy.tracking
    assert (cfg.gp.kernel.kind, cfg.gp.kernel.degree, cfg.gp.sod.mode, cfg.gp.sod.threshold) == \
        ("se+poly", 1, "absolute", 1e-3)
    assert (cfg.policy_opt.n_particles, cfg.policy_opt.max_steps, cfg.policy_opt.lr) == (200, 5000, 0.01)
    assert MCPilcoConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    sim, task, trainer = build("ur5")
    assert task.reference.shape == (task.n_steps + 1, 12) and sim.nx == 12 and sim.nu == 6
    # the model's joints are unlimited (as MC-PILCO's); the arm's own limits are ±2π, the elbow ±π
    limits = np.array([2, 2, 1, 2, 2, 2]) * np.pi
    assert np.all(np.abs(task.reference[:, :6]) < limits)


def test_tracking_policy_sees_the_hand_computed_errors():
    sim, task, _ = build("ur5")
    pol = RBFPolicy(sim.plant.states, np.ones(6), RBFPolicyConfig(n_basis=5, tracking=True),
                    generator=torch.Generator().manual_seed(0), reference=task.reference)
    x = torch.as_tensor(np.random.default_rng(0).normal(size=(3, 12)))
    for k in (0, 7, task.n_steps, task.n_steps + 5):  # past the end: the last reference row
        z = pol.phi(x, k).numpy()
        q, qd = x[:, :6].numpy(), x[:, 6:].numpy()
        ref = task.reference[min(k, task.n_steps)]
        by_hand = np.concatenate([qd, *[np.stack([np.cos(q[:, j]), np.sin(q[:, j])], 1) for j in range(6)],
                                  x.numpy() - ref], 1)
        np.testing.assert_allclose(z, by_hand, rtol=0, atol=1e-15)


def test_pd_exploration_is_the_poorly_tuned_pd_on_the_reference(tmp_path):
    sim, task, trainer = build("ur5", smoke_run=True, n_trials=1)
    ctl, _ = trainer.fit(sim, task, seed=0, run_dir=tmp_path, progress=False)
    from controlkit.core import Trajectory

    ex = Trajectory.load(tmp_path / "exploration.npz")
    ref = task.reference
    k = np.arange(ex.u.shape[0])
    e, de = ref[k, :6] - ex.y[:-1, :6], ref[k, 6:] - ex.y[:-1, 6:]
    np.testing.assert_allclose(ex.u, np.clip(1.0 * e + 0.01 * de, -1, 1), rtol=0, atol=1e-12)
    # the saved tracking policy reloads with its reference and acts as the trained one
    from controlkit.controllers.mcpilco import load_policy

    again, pol = load_policy(tmp_path)
    np.testing.assert_array_equal(pol.reference.numpy(), ref)
    for t in (0.0, 0.3, 0.9):
        np.testing.assert_array_equal(again(t, ex.y[3]), ctl(t, ex.y[3]))


def test_pd_exploration_and_tracking_need_a_reference():
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True)
    cfg = trainer.config
    import dataclasses

    for bad in (dataclasses.replace(cfg, exploration="pd"),
                dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, tracking=True))):
        with pytest.raises(ConfigError, match="no reference"):
            MCPilco(bad, success=trainer.success).fit(sim, task, seed=0, progress=False)
    with pytest.raises(ConfigError, match="'pd'"):
        MCPilcoConfig(exploration="random")
    for bad in ((1.0,), (1.0, float("nan")), (-1.0, 0.0)):
        with pytest.raises(ConfigError, match="exploration_pd"):
            MCPilcoConfig(exploration="pd", exploration_pd=bad)


def test_the_nn_ensemble_stands_in_for_the_gp(tmp_path):
    """MC-PILCO through the dynamics-model interface: an ensemble-backed run, saved, resumed bit for bit."""
    from controlkit.data import VelocityTarget
    from controlkit.models import EnsembleConfig, EnsembleDynamicsModel

    def ensemble(sim):
        return EnsembleDynamicsModel(sim.plant.states, sim.plant.nu,
                                     EnsembleConfig(n_members=3, hidden=(16,), epochs=5),
                                     target=VelocityTarget(sim.plant.states, sim.dt), seed=0)

    def run(d, trials, resume=False):
        sim, task, base = build("cartpole-se-p2", smoke_run=True, n_trials=trials)
        tr = MCPilco(base.config, success=base.success, name="cartpole-se-p2", model=ensemble)
        return tr.fit(sim, task, seed=3, run_dir=d, resume=resume, progress=False)[1]

    full = run(tmp_path / "a", 2)
    assert isinstance(full.model, EnsembleDynamicsModel) and len(full.trials) == 2
    assert all(np.isfinite(t["particle_cost"]) and np.isfinite(t["rollout_cost"]) for t in full.trials)
    assert (tmp_path / "a" / "trial_01" / "model").is_dir() and not (tmp_path / "a" / "trial_01" / "gp").exists()
    run(tmp_path / "b", 1)
    resumed = run(tmp_path / "b", 2, resume=True)
    strip = [{k: v for k, v in t.items() if not k.endswith("_s") or k == "interaction_s"} for t in full.trials]
    assert [{k: v for k, v in t.items() if not k.endswith("_s") or k == "interaction_s"} for t in resumed.trials] \
        == strip


def test_compare_takes_the_ur5_preset_on_the_tracking_scenario():
    from controlkit.compare import ControllerSpec, plan

    cells = plan(["ur5/tracking"], [ControllerSpec(name="mc", kind="mcpilco", settings={"preset": "ur5"})], 1)
    assert len(cells) == 1
    with pytest.raises(ConfigError, match="no tracking policy"):
        plan(["ur5/tracking"], [ControllerSpec(name="mc", kind="mcpilco", settings={"preset": "cartpole-se-p2"})], 1)
