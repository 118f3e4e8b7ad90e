"""The closed loop: order of operations, costs, errors."""

import numpy as np
import pytest

import plants
from controlkit.controllers import OpenLoop, ZeroInput
from controlkit.core import ConfigError, DivergenceError, FixedState, MeasurementModel, NonFiniteError, ShapeError, Task
from controlkit.rollout import rollout
from controlkit.sim import Simulator


def test_rollout_matches_open_loop_simulation_and_costs():
    plant = plants.MCPilcoCartPole()
    task = plants.mcpilco_cartpole.swing_up_task()
    sim = Simulator.reference(plant)
    U = np.random.default_rng(0).uniform(-10, 10, (task.n_steps, 1))
    tr = rollout(sim, OpenLoop(U, task.dt), task, rng=np.random.default_rng(1))
    np.testing.assert_allclose(tr.x, sim.simulate(tr.x[0], U), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(tr.cost, task.cost.numpy(tr.x[:-1], U))
    assert tr.t[-1] == pytest.approx(3.0) and tr.x.shape == (61, 4)


def test_rollout_clips_to_task_constraints_and_records_measurements():
    plant = plants.Qube()
    task = plants.qube.swing_up_task(duration=0.1)
    meas = MeasurementModel(plant.states, noise_std=0.01)
    tr = rollout(Simulator(plant, 0.01, measurement=meas), OpenLoop(np.full((10, 1), 9.0), 0.01), task,
                 rng=np.random.default_rng(0))
    assert np.all(tr.u == 5.0)
    assert 0.005 < np.std(tr.y - tr.x) < 0.02


class _Bad:
    def __init__(self, out):
        self.out = out

    def reset(self, *, seed=None):
        pass

    def __call__(self, t, x):
        return self.out


def test_rollout_errors():
    plant = plants.Qube()
    task = plants.qube.swing_up_task(duration=0.1)
    sim = Simulator(plant, 0.01)
    with pytest.raises(ShapeError, match="controller returned shape"):
        rollout(sim, _Bad(np.zeros(2)), task)
    with pytest.raises(NonFiniteError, match="non-finite input"):
        rollout(sim, _Bad(np.array([np.nan])), task)
    with pytest.raises(ConfigError, match="sim.dt"):
        rollout(Simulator(plant, 0.02), ZeroInput(1), task)
    partial = Simulator(plant, 0.01, measurement=MeasurementModel(plant.states, ["theta", "alpha"]))
    with pytest.raises(ConfigError, match="estimator"):
        rollout(partial, ZeroInput(1), task)


def test_divergence_is_reported():
    plant = plants.MCPilcoCartPole()
    sim = Simulator(plant, 0.5, scheme="euler")  # far too coarse for a spinning pole
    task = Task(name="spin", dt=0.5, duration=50.0, initial_state=FixedState([0, 0, 3.0, 30.0]))
    with pytest.raises(DivergenceError, match="diverged"):
        rollout(sim, ZeroInput(1), task, clip_inputs=False)
