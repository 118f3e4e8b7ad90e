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


class _Solver:
    """Reports a solver status per step, fails every third step, and draws from its reset seed."""

    def reset(self, *, seed=None):
        self.rng = np.random.default_rng(seed)
        self.k = 0

    def __call__(self, t, x):
        self.k += 1
        self.step_info = {"iterations": self.k, "failed": self.k % 3 == 0, "status": "ok" if self.k % 3 else "max_iter"}
        return np.array([self.rng.uniform(-1, 1)])


def test_rollout_records_controller_info_compute_time_and_reset_seed(tmp_path):
    plant = plants.Qube()
    task = plants.qube.swing_up_task(duration=0.1)
    sim = Simulator(plant, 0.01)
    a = rollout(sim, _Solver(), task, seed=7)
    b = rollout(sim, _Solver(), task, seed=7)
    c = rollout(sim, _Solver(), task, seed=8)
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.array_equal(a.u, c.u)
    np.testing.assert_array_equal(a.info["iterations"], np.arange(1, 11))
    assert a.info["failed"].dtype == bool and a.info["failed"].sum() == 3
    assert list(a.info["status"][:3]) == ["ok", "ok", "max_iter"]
    assert a.compute_s.shape == (10,) and np.all(a.compute_s > 0) and np.all(a.compute_s < 0.1)
    assert a.meta["angle_states"] == ["theta", "alpha"] and a.meta["position_states"] == ["theta", "alpha"]
    a.save(tmp_path / "a.npz")
    back = type(a).load(tmp_path / "a.npz")
    for k, v in a.info.items():
        np.testing.assert_array_equal(back.info[k], v)
    np.testing.assert_array_equal(back.compute_s, a.compute_s)
    assert back.meta == a.meta


def test_both_simulators_satisfy_the_protocol():
    from controlkit.core import SimulatorProtocol
    from plants._mujoco import MujocoSimulator

    cas = Simulator(plants.Qube(), 0.01)
    ur5 = plants.UR5()
    mj = MujocoSimulator(ur5)
    assert isinstance(cas, SimulatorProtocol) and isinstance(mj, SimulatorProtocol)
    assert (cas.nx, cas.nu, mj.nx, mj.nu) == (4, 1, 12, 6)
    # a MuJoCo simulator at another control period steps that many physics steps
    sim10 = ur5.make_simulator(dt=0.01)
    assert sim10.dt == pytest.approx(0.01) and sim10.n_substeps == 10
    x0 = mj.reset(np.concatenate([plants.ur5.ur5.Q0, np.zeros(6)]))
    u = np.full(6, 0.2)
    np.testing.assert_allclose(sim10.step(sim10.step(x0, u), u), mj.step(x0, u), rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="whole number"):
        ur5.make_simulator(dt=0.0105)


def test_rollout_says_when_it_chose_the_generator():
    from controlkit.scenarios import build

    b = build("mcpilco-cartpole/balance")
    a = rollout(b.sim, ZeroInput(1), b.task)
    assert a.meta["rng"].startswith("default_rng(0)")
    assert rollout(b.sim, ZeroInput(1), b.task, rng=np.random.default_rng(3)).meta["rng"] == "given"
