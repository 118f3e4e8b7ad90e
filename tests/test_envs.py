"""Gymnasium environments: the checker, seeding, and the reference semantics of each env."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import plants
from plants.envs import ENV_IDS

from . import reference_sims as ref


@pytest.mark.filterwarnings("ignore:.*(infinity|symmetric and normalized).*")  # reference spaces, kept
@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.spec.max_episode_steps == ENV_IDS[env_id]["max_episode_steps"]


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_same_seed_same_episode(env_id):
    def episode(seed):
        env = gym.make(env_id, measurement_noise_std=0.001)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(50):
            obs, r, term, trunc, _ = env.step(env.action_space.sample())
            out.append(np.append(obs, r))
        return np.concatenate(out)

    a, b, c = episode(3), episode(3), episode(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_qube_reset_runs_three_hidden_substeps_and_reward_is_pre_step():
    env = gym.make("controlkit/Qube-v0").unwrapped
    obs, info = env.reset(seed=0)
    x = 0.01 * np.random.default_rng(0).standard_normal(4).astype(np.float32).astype(np.float64)
    x = ref.qube_ctrl_step(x, 0.0, n_sub=1)
    x = ref.qube_ctrl_step(x, 0.0, n_sub=2)
    np.testing.assert_allclose(info["state"], x, rtol=0, atol=1e-15)
    a = 7.0  # outside the ±5 V space: the reward still uses the commanded value
    th, al, thd, ald = x
    al_mod = al % (2 * np.pi) - np.pi
    r_expected = np.exp(-(al_mod**2 + 5e-3 * ald**2 + 1e-1 * th**2 + 2e-2 * thd**2 + 3e-3 * a**2)) * 0.01
    _, r, term, _, info = env.step(np.array([a]))
    assert r == pytest.approx(float(np.float32(r_expected)), rel=1e-6)
    np.testing.assert_allclose(info["state"], ref.qube_ctrl_step(x, a), atol=1e-15)
    assert not term


def test_qube_terminates_on_pre_step_state_but_still_steps():
    env = gym.make("controlkit/Qube-v0").unwrapped
    env.reset(seed=0)
    env.state = np.array([2.05, 0.1, -1.0, 0.0])
    _, _, term, _, info = env.step(np.array([0.0]))
    assert term
    np.testing.assert_allclose(info["state"], ref.qube_ctrl_step([2.05, 0.1, -1.0, 0.0], 0.0), atol=1e-15)


def test_ball_balancer_reset_exact_state_filter_and_effective_action_reward():
    env = gym.make("controlkit/BallBalancer-v0").unwrapped
    obs0, info = env.reset(seed=1)
    s = info["state"]
    np.testing.assert_allclose(obs0, s[:8].astype(np.float32))
    r_ring = np.hypot(s[2], s[3])
    assert 0.09625 - 1e-6 <= r_ring <= 0.11 + 1e-6 and np.all(s[4:6] == 0) and np.all(s[8:] == 0)
    a1 = np.exp(-50 * 0.004)
    p_prev, v = s[:4].copy(), np.zeros(4)
    st, plate = s[:8].copy(), np.zeros(2)
    for a in ([0.3, 0.2], [2.0, -3.0], [9.0, -0.1]):  # dead zone on both, none, clip + dead zone on y
        obs, r, term, _, info = env.step(np.array(a))
        st, plate = ref.bb_step(st, plate, a)
        np.testing.assert_allclose(info["state"], np.concatenate([st, plate]), rtol=1e-12, atol=1e-15)
        v = a1 * v + 50 * (st[:4] - p_prev)
        p_prev = st[:4].copy()
        np.testing.assert_allclose(obs[4:], v.astype(np.float32), rtol=1e-6, atol=1e-7)
        e = -np.concatenate([st[:4], v])
        Q = np.array([1e-2, 1e-2, 1, 1, 1e-4, 1e-4, 1e-2, 1e-2])
        ua = ref.bb_effective(a)
        r_expected = np.exp(-93.10922016226553 * (e @ (Q * e) + 1e-4 * ua @ ua))
        assert r == pytest.approx(r_expected, rel=1e-6)
    np.testing.assert_array_equal(info["u_applied"], [5.0, 0.0])


def test_quanser_cartpole_reset_steps_once_and_done_zeroes_action():
    env = gym.make("controlkit/CartpoleSwingShort-v0").unwrapped
    obs, info = env.reset(seed=2, options={"x0": [0.0, 0.01, 0.0, 0.0]})
    p = ref.qcp_params()
    x1 = ref.qcp_step([0.0, 0.01, 0.0, 0.0], 0.0, p)
    np.testing.assert_allclose(info["state"], x1, atol=1e-15)
    np.testing.assert_allclose(obs[3:], ((x1[:2] - [0.0, 0.01]) / 0.002).astype(np.float32), rtol=1e-5)
    env.state = np.array([0.31, 0.5, 0.2, 0.0])  # beyond 0.407 - 0.1
    _, r, term, _, info = env.step(np.array([20.0]))
    assert term
    assert r == pytest.approx(float(np.float32(-np.cos(0.5))) + 1.0)
    np.testing.assert_allclose(info["state"], ref.qcp_step([0.31, 0.5, 0.2, 0.0], 0.0, p), atol=1e-15)


def test_quanser_cartpole_stab_reset_and_threshold():
    env = gym.make("controlkit/CartpoleStabLong-v0").unwrapped
    for seed in range(10):
        _, info = env.reset(seed=seed)
        th = env.wrap(info["state"][1])
        assert abs(abs(th) - np.pi) < 0.1 + 0.01
    env.state = np.array([0.0, np.pi - 0.3, 0.0, 0.0])
    assert env.step(np.array([0.0]))[2]


def test_measurement_noise_changes_only_the_observation():
    e0 = gym.make("controlkit/Qube-v0").unwrapped
    e1 = gym.make("controlkit/Qube-v0", measurement_noise_std=0.05).unwrapped
    o0, i0 = e0.reset(seed=0)
    o1, i1 = e1.reset(seed=0)
    np.testing.assert_array_equal(i0["state"], i1["state"])
    assert np.abs(o0 - o1).max() > 1e-3


def test_env_errors():
    env = gym.make("controlkit/Qube-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected \\(1,\\)"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="render_mode"):
        plants.envs.QubeEnv(render_mode="human")


def test_other_schemes_are_available():
    e = gym.make("controlkit/Qube-v0", scheme="rk4", substeps=4).unwrapped
    e.reset(seed=0)
    obs, *_ = e.step(np.array([1.0]))
    assert np.all(np.isfinite(obs))


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_rgb_array_frames_follow_the_state(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    a = env.render()
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3 and a.std() > 0
    for _ in range(10):
        env.step(env.action_space.high)  # push hard one way: the picture must change
    assert np.any(env.render() != a)
    assert env.metadata["render_fps"] == round(1 / env.unwrapped.task.dt)
    plain = gym.make(env_id)
    plain.reset(seed=0)
    assert plain.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        gym.make(env_id, render_mode="ansi")


def test_render2d_draws_where_the_geometry_is():
    from plants.render2d import Capsule, Disk, Frame, rasterize

    img = rasterize([Disk((0.5, 0.5), 0.1, (255, 0, 0)), Capsule((-1, -0.5), (1, -0.5), 0.05, (0, 0, 255))],
                    Frame(-1, 1, -1, 1), width=200, height=200)
    assert tuple(img[50, 150]) == (255, 0, 0)  # (x, y) = (0.5, 0.5) is column 150, row 50
    assert tuple(img[150, 10]) == (0, 0, 255) and tuple(img[100, 100]) == (250, 250, 250)
    red = np.all(img == (255, 0, 0), axis=-1).sum()
    assert red == pytest.approx(np.pi * 10**2, rel=0.1)  # a disk of radius 10 px


@pytest.fixture
def float32_torch():
    """sb3 builds its networks in torch's default dtype; other test modules set float64 for the GPs."""
    torch = pytest.importorskip("torch")
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    yield
    torch.set_default_dtype(old)


@pytest.fixture
def sb3_logdir(tmp_path, monkeypatch):
    """sb3's default logger makes an SB3-<date> folder at every learn(): inside the test's folder, not /tmp."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_sb3_vectorised_envs_and_a_short_ppo_run(env_id, float32_torch, sb3_logdir):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(env_id, n_envs=2, seed=0)
    obs = venv.reset()
    assert obs.shape[0] == 2
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=32)
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (2, venv.action_space.shape[0])
    venv.close()


def test_sb3_contrib_trpo_runs_on_the_qube(float32_torch, sb3_logdir):
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("controlkit/Qube-v0", n_envs=2, seed=0)
    TRPO("MlpPolicy", venv, n_steps=32, batch_size=32, seed=0, device="cpu").learn(total_timesteps=64)
    venv.close()
