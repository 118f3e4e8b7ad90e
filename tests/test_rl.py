"""Model-free baselines: the scenario environment, and PPO/TRPO through the Learner contract."""

import json
import tempfile

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from controlkit.controllers.registry import load_controller
from controlkit.controllers.rl import ActionRepeat, ScenarioEnv, observation, rl_available
from controlkit.core.errors import ConfigError
from controlkit.scenarios import build


@pytest.fixture(scope="module")
def balance():
    return build("mcpilco-cartpole/balance")


def test_scenario_env_passes_gymnasium_checks_and_scores_the_task_cost(balance):
    env = ScenarioEnv(balance.sim, balance.task)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    x0 = env.x.copy()
    assert obs.shape == (5,) and obs.dtype == np.float32  # p, p_dot, theta_dot, sin θ, cos θ
    _, r, term, trunc, _ = env.step(np.array([0.5], np.float32))
    assert r == pytest.approx(-float(balance.task.cost.numpy(x0, np.array([5.0]))))  # a = 0.5 -> u = 5 N
    assert not term and not trunc
    env.reset(seed=3)
    np.testing.assert_array_equal(env.x, x0)  # seeded resets repeat
    n = 1
    while not env.step(np.zeros(1, np.float32))[3]:
        n += 1
    assert n == balance.task.n_steps


def test_action_repeat_equals_k_steps_of_the_wrapped_env(balance):
    plain, held = ScenarioEnv(balance.sim, balance.task), ActionRepeat(ScenarioEnv(balance.sim, balance.task), 4)
    check_env(held, skip_render_check=True)
    a = np.array([0.3], np.float32)
    o1, _ = plain.reset(seed=5)
    o2, _ = held.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    out = [plain.step(a) for _ in range(4)]
    obs, r, term, trunc, info = held.step(a)
    np.testing.assert_array_equal(obs, out[-1][0])
    rewards = [o[1] for o in out]
    np.testing.assert_array_equal(held.unwrapped.x, plain.x)
    assert r == pytest.approx(sum(rewards), rel=1e-12) and info["repeated"] == 4
    # the last decision of an episode whose length k does not divide repeats only what is left
    n, steps = balance.task.n_steps, 4
    while not (trunc or term):
        obs, r, term, trunc, info = held.step(a)
        steps += info["repeated"]
    assert steps == n and info["repeated"] == n - 4 * ((n - 1) // 4)
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ConfigError, match="action repeat"):
            ActionRepeat(plain, bad)


def test_observation_encodes_angles_continuously():
    a = observation(np.array([1.0, np.pi - 1e-9, 2.0]), [1])
    b = observation(np.array([1.0, -np.pi + 1e-9, 2.0]), [1])
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(a, [1.0, 2.0, 0.0, -1.0], atol=1e-6)


def test_scenario_env_needs_an_input_box(balance):
    import dataclasses

    from controlkit.core import Constraints

    task = dataclasses.replace(balance.task, constraints=Constraints())
    with pytest.raises(ConfigError, match="input box"):
        ScenarioEnv(balance.sim, task)


@pytest.mark.parametrize("algorithm", ["ppo", "trpo", "sac"])
def test_short_training_through_the_learner_contract_saves_and_reloads(balance, tmp_path_factory, algorithm,
                                                                      monkeypatch):
    tmp_path = tmp_path_factory.mktemp("run")
    if rl_available() is not None:
        kind = load_controller(algorithm)
        reason = kind.build({}).check(balance.plant, balance.sim, balance.task)
        assert "rl extra" in reason  # the kind says what is missing instead of failing in a cell
        pytest.skip(rl_available())
    kind = load_controller(algorithm)
    algo_kwargs = {"ppo": {"n_steps": 64}, "trpo": {"n_steps": 64, "batch_size": 64},
                   "sac": {"learning_starts": 64, "batch_size": 32, "buffer_size": 1000}}[algorithm]
    factory = kind.build({"total_steps": 256, "n_envs": 2, "algo_kwargs": algo_kwargs})
    assert factory.check(balance.plant, balance.sim, balance.task) is None
    learner = factory(balance.plant, balance.sim, balance.task, np.random.default_rng(0))
    scratch = tmp_path_factory.mktemp("tmp")
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    c, rep = learner.fit(balance.sim, balance.task, rng=np.random.default_rng(1), run_dir=tmp_path)
    assert rep.plant_steps >= 256 and (tmp_path / "policy.zip").is_file()
    assert list(scratch.glob("SB3-*")) == []  # no logger folder left in the temporary directory
    x = balance.task.initial_state.mean
    u = c(0.0, x)
    assert u.shape == (1,) and abs(u[0]) <= 10.0
    c2, rep2 = learner.fit(balance.sim, balance.task, rng=np.random.default_rng(1), run_dir=tmp_path)
    assert rep2.extra.get("loaded") and np.array_equal(c2(0.0, x), u)


def test_a_normalized_policy_applies_the_frozen_observation_scaling(balance, tmp_path):
    if rl_available() is not None:
        pytest.skip(rl_available())
    from controlkit.controllers.rl import SB3Learner

    learner = SB3Learner("ppo", total_steps=128, n_envs=2, normalize=True, algo_kwargs={"n_steps": 64})
    c, _ = learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path)
    assert c._norm is not None and c._norm.mean.shape == (5,)
    x = balance.task.initial_state.mean
    c2, rep = learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path)
    assert rep.extra.get("loaded") and np.array_equal(c2(0.0, x), c(0.0, x))
    obs = np.ones(5, np.float32)
    np.testing.assert_allclose(c._norm(obs), np.clip((1 - c._norm.mean) / np.sqrt(c._norm.var + 1e-8), -10, 10),
                               rtol=1e-6)


def test_unknown_reward_kinds_are_named(balance):
    from controlkit.controllers.rl import SB3Learner

    with pytest.raises(ConfigError, match="reward must be"):
        ScenarioEnv(balance.sim, balance.task, reward="return")
    with pytest.raises(ConfigError, match="reward must be"):
        SB3Learner("ppo", reward="return")
    with pytest.raises(ConfigError, match="the task has none"):
        ScenarioEnv(balance.sim, balance.task, reward="task")  # the balance task has a cost, no reward


def test_the_best_evaluated_policy_is_kept_with_its_scaling(balance, tmp_path):
    if rl_available() is not None:
        pytest.skip(rl_available())
    from controlkit.controllers.rl import SB3Learner
    from controlkit.controllers.rl.learner import ObsNormalizer, deterministic_return

    learner = SB3Learner("ppo", total_steps=256, n_envs=2, normalize=True, eval_every=64, eval_episodes=2,
                         algo_kwargs={"n_steps": 32, "batch_size": 32, "learning_rate": 3e-3})
    c, rep = learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path)
    ev = rep.extra["evaluations"]
    assert [e["plant_steps"] for e in ev] == [64, 128, 192, 256, 256]  # and the final policy
    assert all(e["eval_steps"] == 2 * balance.task.n_steps for e in ev)
    best = max(ev, key=lambda e: e["return"])
    assert ev[-1]["chosen_steps"] == best["plant_steps"]
    assert len({round(e["return"], 9) for e in ev}) > 1  # the policies differ, so the choice matters
    # the returned policy and scaling score the best evaluation's return on the same initial states
    env = ScenarioEnv(balance.sim, balance.task)
    ret, _ = deterministic_return(c.model, env, 2, seed=7919, norm=ObsNormalizer(**vars(c._norm)))
    assert ret == pytest.approx(best["return"], rel=1e-9)
    _, rep2 = learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path)
    assert rep2.extra["loaded"] and rep2.extra["evaluations"] == json.loads(json.dumps(ev))


def test_keep_best_false_deploys_the_final_policy_and_a_budget_stops_training(balance, tmp_path):
    if rl_available() is not None:
        pytest.skip(rl_available())
    from controlkit.controllers.rl import SB3Learner
    from controlkit.controllers.rl.learner import ObsNormalizer, deterministic_return
    from controlkit.core.budget import wall_budget

    learner = SB3Learner("ppo", total_steps=256, n_envs=2, normalize=True, eval_every=64, eval_episodes=2,
                         keep_best=False, algo_kwargs={"n_steps": 32, "batch_size": 32, "learning_rate": 3e-3})
    c, rep = learner.fit(balance.sim, balance.task, seed=0)
    ev = rep.evaluations
    assert ev[-1]["chosen_steps"] == 256 and rep.stopped is None
    assert ev[0]["interaction_s"] == pytest.approx(64 * balance.task.dt)
    env = ScenarioEnv(balance.sim, balance.task)
    ret, _ = deterministic_return(c.model, env, 2, seed=7919, norm=ObsNormalizer(**vars(c._norm)))
    assert ret == pytest.approx(ev[-1]["return"], rel=1e-9)  # the final policy, not the best one
    with wall_budget(1e-3):
        c2, rep2 = learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path / "cut")
    assert rep2.stopped == "wall budget" and rep2.plant_steps < 256
    assert not (tmp_path / "cut" / "log.json").exists()  # a cut run is not saved as a finished one


def test_a_run_directory_of_other_settings_or_a_users_files_is_refused_untouched(balance, tmp_path):
    if rl_available() is not None:
        pytest.skip(rl_available())
    from controlkit.core.rundir import RunDirError

    kind = load_controller("ppo")
    small = {"total_steps": 128, "n_envs": 2, "algo_kwargs": {"n_steps": 64}}
    learner = kind.build(small)(balance.plant, balance.sim, balance.task, np.random.default_rng(0))
    learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path / "run")
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["format"].startswith("controlkit.SB3Learner/") and cfg["seed"] == 0
    before = {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()}
    other = kind.build({**small, "total_steps": 192})(balance.plant, balance.sim, balance.task,
                                                      np.random.default_rng(0))
    with pytest.raises(RunDirError, match="total_steps"):
        other.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path / "run")
    with pytest.raises(RunDirError, match="seed"):
        learner.fit(balance.sim, balance.task, seed=1, run_dir=tmp_path / "run")
    assert {p.name: p.read_bytes() for p in (tmp_path / "run").iterdir()} == before
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    with pytest.raises(RunDirError, match="not empty"):
        learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path / "mine")
    assert [p.name for p in (tmp_path / "mine").iterdir()] == ["notes.txt"]
    (tmp_path / "run" / "log.json").write_text("{")
    with pytest.raises(RunDirError, match="log.json is damaged"):
        learner.fit(balance.sim, balance.task, seed=0, run_dir=tmp_path / "run")
