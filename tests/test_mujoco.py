"""MuJoCo plants: compiled model vs the tables, dynamics identities, CasADi twin, control, rendering."""

import csv
import json
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from controlkit.cli import main
from controlkit.controllers import ComputedTorque, JointPD
from controlkit.core import DivergenceError, FixedState, NonFiniteError, ShapeError, Task
from controlkit.rollout import rollout
from controlkit.sim import Simulator
from plants._mujoco import MujocoSimulator, mujoco
from plants.mujoco_cartpole import MujocoCartPole, MujocoCartPoleODE, MujocoCartPoleParams, swing_up_task
from plants.ur5 import UR5, reference_trajectory, tracking_rmse
from plants.ur5.ur5 import BODIES

# Compiled values from the reference table (independent of our MJCF text).
CARTPOLE_TABLE = {"cart": (10.47197551196598, [0, 0, 0],
                           [0.12671090369478838, 0.12671090369478838, 0.04817108735504351]),
                  "pole": (5.018591641363306, [0.0005, 0, 0.3], [0.1887497668730885, 0.1887497668730885,
                                                                  0.0059064963098460705])}
Q0 = np.array([0.0, -1.48, 1.85, -0.47, 1.48, 0.0])


def _bid(model, name):
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)


def test_models_compile_to_the_tabulated_inertials():
    cp = MujocoCartPole().model
    for name, (mass, com, inertia) in CARTPOLE_TABLE.items():
        b = _bid(cp, name)
        assert cp.body_mass[b] == pytest.approx(mass, abs=1e-6)
        np.testing.assert_allclose(cp.body_ipos[b], com, atol=1e-6)
        np.testing.assert_allclose(np.sort(cp.body_inertia[b]), np.sort(inertia), atol=1e-6)
    assert cp.opt.timestep == 0.01 and cp.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    ur = UR5().model
    for name, b in BODIES.items():
        i = _bid(ur, name)
        assert ur.body_mass[i] == pytest.approx(b["mass"], abs=1e-6)
        np.testing.assert_allclose(ur.body_ipos[i], b["com"], atol=1e-6)
        np.testing.assert_allclose(np.sort(ur.body_inertia[i]), np.sort(b["inertia"]), atol=1e-6)
        np.testing.assert_allclose(ur.body_pos[i], b["pos"], atol=1e-9)
    assert ur.body_mass.sum() == pytest.approx(10.087047, abs=1e-6)
    assert ur.opt.timestep == 0.001 and ur.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert ur.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert ur.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    np.testing.assert_allclose(ur.dof_damping, [65, 65, 65, 45, 45, 45])
    np.testing.assert_allclose(ur.actuator_gear[:, 0], 101)
    np.testing.assert_allclose(ur.actuator_ctrlrange[:, 1], [2, 2, 2, 1, 1, 1])


def test_step_is_deterministic():
    for plant in (MujocoCartPole(), UR5()):
        rng = np.random.default_rng(0)
        x = rng.normal(0, 0.5, plant.nx)
        u = rng.uniform(-1, 1, plant.nu)
        assert np.array_equal(plant.step(x, u), plant.step(x, u))
        assert plant.dt == pytest.approx(0.05 if isinstance(plant, MujocoCartPole) else 0.02)


def test_cartpole_is_mirror_symmetric_but_for_the_pole_offset():
    """The assumption of odd GPs, F(-x, -u) = -F(x, u): exact with the pole's COM put on its axis,
    and off by less than 1e-2 (θ̇ after one 0.05 s step, about 2.4e-3 at the upright) with the
    reference's 0.5 mm offset."""
    from plants._mujoco import MujocoPlant
    from plants.mujoco_cartpole import XML

    centred = XML.replace('fromto="0 0 0 0.001 0 0.6"', 'fromto="0 0 0 0 0 0.6"').replace(
        '<inertial pos="0.0005 0 0.3"', '<inertial pos="0 0 0.3"').replace(
        'quat="0.0008333324652792869 0 -0.9999996527784408 0"', 'quat="0 0 1 0"')
    assert centred != XML
    offset, exact = MujocoCartPole(), MujocoPlant(centred, 5)
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(5):
        x, u = rng.normal(0, 0.5, 4), rng.uniform(-1, 1, 1)
        np.testing.assert_array_equal(exact.step(-x, -u), -exact.step(x, u))
        worst = max(worst, float(np.abs(offset.step(-x, -u) + offset.step(x, u)).max()))
    assert 1e-4 < worst < 1e-2
    assert offset.step(np.zeros(4), np.zeros(1))[3] == pytest.approx(2.4e-3, rel=0.05)


def test_inverse_dynamics_identity_and_mass_matrix():
    p = UR5()
    rng = np.random.default_rng(1)
    for _ in range(10):
        q, qd, qdd = rng.normal(0, 1, 6), rng.normal(0, 1, 6), rng.normal(0, 2, 6)
        M = p.mass_matrix(q)
        np.testing.assert_allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 0
        np.testing.assert_allclose(M @ qdd + p.bias(q, qd) - p.passive(q, qd), p.inverse_dynamics(q, qd, qdd),
                                   rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.diag(p.step_mass_matrix(Q0) - p.mass_matrix(Q0)), 0.001 * p.model.dof_damping)


def test_site_jacobian_matches_finite_differences_of_kinematics():
    p = UR5()
    q = Q0 + np.random.default_rng(2).normal(0, 0.3, 6)
    jp, _ = p.site_jacobian(q, "ee")
    h = 1e-6
    fd = np.column_stack([(p.site_pose(q + h * e, "ee")[0] - p.site_pose(q - h * e, "ee")[0]) / (2 * h)
                          for e in np.eye(6)])
    np.testing.assert_allclose(jp, fd, atol=1e-7)
    pos, _ = p.site_pose(np.zeros(6), "ee")
    # zero pose of the UR5 (CB) chain: reach = a2 + a3 along the arm, d1 above the base at z = 1
    assert np.linalg.norm(pos - [0, 0, 1]) > 0.8


def test_energy_conserved_without_damping_and_dissipated_with_it():
    p = UR5()
    x0 = np.concatenate([Q0, np.zeros(6)])
    X = p.simulate(x0, np.zeros((25, 6)))
    E = np.array([p.energy(x) for x in X])
    assert np.all(np.diff(E) <= 1e-9) and E[-1] < E[0]
    p.model.dof_damping[:] = 0.0
    X = p.simulate(x0, np.zeros((25, 6)))  # 0.5 s of free fall, semi-implicit Euler at 1 ms
    E = np.array([p.energy(x) for x in X])
    swing = np.ptp([p.site_pose(x[:6], "ee")[0][2] for x in X])
    assert swing > 0.05
    assert np.max(np.abs(E - E[0])) < 0.02 * abs(E).max()


def test_casadi_twin_agrees_with_mujoco_cartpole():
    p = MujocoCartPole()
    ode = MujocoCartPoleODE(MujocoCartPoleParams.from_model(p.model))
    rng = np.random.default_rng(3)
    x0 = np.array([0.1, 2.5, 0.3, -1.0])
    U = rng.uniform(-2.5, 2.5, (20, 1))  # 1 s
    X = p.simulate(x0, U)
    same_scheme = Simulator(ode, ode.reference()).simulate(x0, U)
    np.testing.assert_allclose(X, same_scheme, atol=1e-10)
    accurate = Simulator(ode, 0.05, scheme="cvodes").simulate(x0, U)
    assert np.abs(X - accurate).max() < 1e-4  # MuJoCo's RK4 truncation error at 0.01 s
    Ad2, Bd2 = ode.linearize_discrete(x0, U[0], ode.reference())  # exact CasADi AD
    with pytest.raises(mujoco.FatalError, match="RK4"):
        p.linearize_discrete(x0, U[0], method="mujoco")
    for method in ("auto", "fd"):
        Ad, Bd = p.linearize_discrete(x0, U[0], method=method)
        np.testing.assert_allclose(Ad, Ad2, atol=1e-6)
        np.testing.assert_allclose(Bd, Bd2, atol=1e-6)
    ur = UR5()
    xu = np.concatenate([Q0, np.full(6, 0.1)])
    A1, B1 = ur.linearize_discrete(xu, np.zeros(6), method="mujoco")
    A2, B2 = ur.linearize_discrete(xu, np.zeros(6), method="fd")
    np.testing.assert_allclose(A1, A2, atol=1e-5)
    np.testing.assert_allclose(B1, B2, atol=1e-5)
    for name, (x, u) in ode.equilibria().items():
        assert np.abs(ode.f(x, u)).max() < 1e-12, name
        np.testing.assert_allclose(p.step(x, u), x, atol=1e-12)


def test_computed_torque_beats_pd_and_is_exact_at_the_physics_rate():
    exact = UR5(n_substeps=1)
    ref = reference_trajectory(dt=0.001)
    task = Task(name="t", dt=0.001, duration=4.0, initial_state=FixedState(ref[0]))
    tr = rollout(MujocoSimulator(exact), ComputedTorque(exact, ref, 0.001, 0.0, 0.0), task, clip_inputs=False)
    assert tracking_rmse(tr.x, ref) < 1e-4  # feed-forward alone, 1 ms: the dynamics are MuJoCo's own
    p = UR5()
    ref = reference_trajectory()
    task = Task(name="t", dt=0.02, duration=4.0, initial_state=FixedState(ref[0]))
    ct = ComputedTorque(p, ref, 0.02, kp=900.0, kd=60.0, u_low=p.inputs.low, u_high=p.inputs.high)
    pd = JointPD(ref, 0.02, 1.0, 0.01, u_low=-np.ones(6), u_high=np.ones(6))
    e_ct = tracking_rmse(rollout(MujocoSimulator(p), ct, task).x, ref)
    e_pd = tracking_rmse(rollout(MujocoSimulator(p), pd, task).x, ref)
    assert e_ct < 0.05 < e_pd


def test_reference_trajectory_is_smooth_and_consistent():
    ref = reference_trajectory()
    assert ref.shape == (201, 12)
    np.testing.assert_allclose(ref[0, :6], Q0)
    np.testing.assert_allclose(ref[0, 6:], 0)
    np.testing.assert_allclose(np.gradient(ref[:, :6], 0.02, axis=0)[1:-1], ref[1:-1, 6:], atol=5e-3)


def test_rendering_produces_a_non_blank_frame(tmp_path):
    for plant, x in ((MujocoCartPole(), np.array([0.5, 0.3, 0, 0])), (UR5(), np.concatenate([Q0, np.zeros(6)]))):
        img = plant.render(x, width=160, height=120)
        assert img.shape == (120, 160, 3) and img.dtype == np.uint8
        assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50
    X = MujocoCartPole().simulate(np.array([0.0, 3.0, 0, 0]), np.zeros((5, 1)))
    MujocoCartPole().save_video(X, tmp_path / "v.gif", width=64, height=48)
    MujocoCartPole().frame_strip(X, tmp_path / "s.png", n_frames=3, width=64, height=48)
    assert (tmp_path / "v.gif").stat().st_size > 1000 and (tmp_path / "s.png").stat().st_size > 500
    # beside a reference: each frame is the rollout and the reference side by side
    arm = UR5()
    Xa = np.tile(np.concatenate([Q0, np.zeros(6)]), (2, 1))
    arm.save_video(Xa, tmp_path / "r.gif", reference=Xa + 0.3, width=48, height=32)
    import imageio.v2 as imageio

    assert imageio.mimread(tmp_path / "r.gif")[0].shape[:2] == (32, 96)
    with pytest.raises(ValueError, match="reference"):
        arm.save_video(Xa, tmp_path / "bad.gif", reference=Xa[:1])


def test_bad_input():
    p = MujocoCartPole()
    with pytest.raises(ShapeError, match="actuators"):
        p.step(np.zeros(4), np.zeros(2))
    with pytest.raises(NonFiniteError):
        p.step(np.zeros(4), [np.nan])
    with pytest.raises(NonFiniteError):
        p.step([0, np.nan, 0, 0], [0.0])
    with pytest.raises(DivergenceError, match="diverged"):
        p.step(np.array([0.0, 0.5, 0.0, 1e8]), [0.0])


@pytest.mark.filterwarnings("ignore:.*(infinity|symmetric and normalized).*")
@pytest.mark.parametrize("env_id", ["controlkit/MujocoCartPole-v0", "controlkit/UR5Tracking-v0"])
def test_gym_envs(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped)
    env.reset(seed=0)
    assert env.render().shape == (360, 480, 3)

    def episode(seed):
        e = gym.make(env_id, measurement_noise_std=1e-3)
        e.action_space.seed(seed)
        out = [e.reset(seed=seed)[0]]
        for _ in range(5):
            out.append(e.step(e.action_space.sample())[0])
        return np.concatenate(out)

    np.testing.assert_array_equal(episode(1), episode(1))


@pytest.mark.parametrize("name,x0,n", [("mujoco-cartpole", "0,3.0,0,0", 1),
                                        ("ur5", ",".join(map(str, [*Q0, *[0] * 6])), 6)])
def test_cli_describe_and_simulate(name, x0, n, tmp_path, capsys):
    assert main(["describe", name, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    plant = {"mujoco-cartpole": MujocoCartPole, "ur5": UR5}[name]()
    assert [s["name"] for s in d["states"]] == list(plant.state_names) and len(d["inputs"]) == n
    U = np.random.default_rng(0).uniform(-0.5, 0.5, (10, n))
    with open(tmp_path / "in.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(plant.input_names)
        w.writerows(U.tolist())
    args = ["simulate", name, "--x0", x0, "--inputs", str(tmp_path / "in.csv"), "--out", str(tmp_path / "o.csv")]
    assert main(args) == 0
    with open(tmp_path / "o.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["t", *plant.state_names]
    np.testing.assert_allclose(np.array(rows[1:], float)[:, 1:], plant.simulate(np.array(x0.split(","), float), U),
                               rtol=1e-15)
    assert main(args[:-1] + [str(tmp_path / "p.csv"), "--scheme", "rk4"]) == 2
    assert main(args[:-1] + [str(tmp_path / "q.csv"), "--dt", "0.0015"]) == 2
    assert not (tmp_path / "p.csv").exists() and not (tmp_path / "q.csv").exists()


def test_swing_up_task_cost_targets_upright():
    task = swing_up_task()
    assert task.cost.numpy(np.zeros(4), np.zeros(1)) == pytest.approx(0.0)
    hanging = task.cost.numpy(np.array([0, math.pi, 0, 0]), np.zeros(1))
    assert hanging == pytest.approx(1 - math.exp(-((math.pi / 3) ** 2)))
