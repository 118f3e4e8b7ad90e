"""Model-free baselines: PPO (stable-baselines3) and TRPO (sb3-contrib) behind the Learner contract.

``fit`` trains on `ScenarioEnv` copies of the scenario's simulator (vectorised, seeded from the
cell's generator), logs every finished episode's return against the environment steps so far, and
returns a `SB3Policy` controller (the deterministic policy). With a run directory the policy is
saved as ``policy.zip`` (stable-baselines3's own format), then the log as ``log.json``, in a run
directory whose ``config.json`` says what was trained; a finished run of the same settings is
loaded instead of retrained, one of other settings refused.

Both libraries are the optional ``rl`` extra (``pip install -e ".[rl]"``); without it the kinds
report that they need it.
"""

from __future__ import annotations

import contextlib
import copy
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ...core.budget import budget_spent
from ...core.contracts import LearnReport
from ...core.errors import ConfigError, check_int
from ...core.rundir import RunDir
from .available import ALGORITHMS, rl_available
from .env import ScenarioEnv, observation

__all__ = ["ALGORITHMS", "SB3Learner", "SB3Policy", "deterministic_return", "rl_available"]



@contextlib.contextmanager
def _float32():
    """Float32 as torch's default dtype while stable-baselines3 builds, trains and runs a policy.

    sb3's networks are float32 for float32 observations; a process that made float64 the default
    (for GP work) would otherwise give it float64 layers.
    """
    import torch

    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


def _algorithm(name: str):
    if name == "ppo":
        from stable_baselines3 import PPO

        return PPO
    if name == "trpo":
        from sb3_contrib import TRPO

        return TRPO
    if name == "sac":
        from stable_baselines3 import SAC

        return SAC
    raise ConfigError(f"algorithm must be one of {list(ALGORITHMS)}, got {name!r}")


class ObsNormalizer:
    """The observation scaling `VecNormalize` learned in training, frozen: clip((o - mean)/√(var + ε), ±clip)."""

    def __init__(self, mean: Any, var: Any, epsilon: float, clip: float) -> None:
        self.mean, self.var = np.asarray(mean, np.float64), np.asarray(var, np.float64)
        self.epsilon, self.clip = float(epsilon), float(clip)

    @classmethod
    def from_vec_normalize(cls, vn: Any) -> dict[str, Any]:
        """JSON-ready settings of a trained ``VecNormalize``."""
        return {"mean": vn.obs_rms.mean.tolist(), "var": vn.obs_rms.var.tolist(), "epsilon": float(vn.epsilon),
                "clip": float(vn.clip_obs)}

    def __call__(self, obs: NDArray) -> NDArray[np.float32]:
        z = (np.asarray(obs, np.float64) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)


def deterministic_return(model: Any, env: Any, episodes: int, *, seed: int,
                         norm: ObsNormalizer | None = None) -> tuple[float, int]:
    """Mean return of ``model``'s deterministic actions over ``episodes`` episodes, and the steps spent.

    Episode e starts from ``env.reset(seed=seed + e)``, so repeated calls see the same initial states.
    """
    rets, n = [], 0
    for e in range(check_int("episodes", episodes, low=1)):
        obs, _ = env.reset(seed=seed + e)
        done, ret = False, 0.0
        while not done:
            a, _ = model.predict(norm(obs) if norm is not None else obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(a)
            ret, n, done = ret + float(r), n + 1, term or trunc
        rets.append(ret)
    return float(np.mean(rets)), n


class SB3Policy:
    """A trained stable-baselines3 policy as a `Controller` (deterministic actions).

    Args:
        model: The trained algorithm (PPO, TRPO).
        env: The `ScenarioEnv` it was trained on (observation and action scaling).
    """

    def __init__(self, model: Any, env: ScenarioEnv, obs_norm: dict[str, Any] | None = None) -> None:
        self.model, self._env = model, env
        self._measured = list(env.sim.states.indices(env.sim.measurement.measured))
        self._norm = None if obs_norm is None else ObsNormalizer(**obs_norm)
        self.step_info: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None) -> None:
        """Nothing to forget (the policy is memoryless and deterministic)."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """The policy's action at the estimate (its measured components, as in training)."""
        obs = observation(np.asarray(x_hat, dtype=np.float64)[self._measured], self._env.angle_columns)
        if self._norm is not None:
            obs = self._norm(obs)
        with _float32():
            action, _ = self.model.predict(obs, deterministic=True)
        return self._env.input(action)


class SB3Learner:
    """PPO, TRPO or SAC on the scenario as a `Learner`.

    Args:
        algorithm: ``"ppo"``, ``"trpo"`` or ``"sac"`` (off-policy; one environment is its usual setting).
        total_steps: Environment steps of training.
        n_envs: Parallel environments (one process, ``DummyVecEnv``).
        reward: ``"cost"`` (minus the task's stage cost) or ``"task"`` (its reference reward).
        policy_kwargs: Passed to the policy (e.g. ``{"net_arch": [64, 64]}``).
        algo_kwargs: Passed to the algorithm (``learning_rate``, ``n_steps``, ``gamma`` ...).
        normalize: Train behind ``VecNormalize`` (running observation and reward scaling, as the RL
            zoo does for small or badly scaled rewards); the controller applies the frozen
            observation scaling.
        eval_every: Every this many training steps, run the deterministic policy for
            ``eval_episodes`` episodes on a separate environment (the same seeded initial states
            each time) and keep the best-scoring policy with its observation scaling, as the RL zoo's
            best-model evaluation does; the trained policy is then the best one evaluated (the final
            policy is evaluated too). None: the final policy. The evaluation episodes' steps are
            counted apart (`evaluations`).
        eval_episodes: Episodes per evaluation.
        keep_best: With ``eval_every``, deploy the best policy evaluated (True, the RL zoo's rule)
            or the final one (False: the evaluations are only the learning curve).

    Training stops early, keeping the policy it has, when a `controlkit.core.budget` wall budget
    is spent (the report's ``stopped`` says so).
    """

    def __init__(self, algorithm: str = "ppo", *, total_steps: int = 200_000, n_envs: int = 4,
                 reward: str = "cost", policy_kwargs: dict[str, Any] | None = None,
                 algo_kwargs: dict[str, Any] | None = None, normalize: bool = False,
                 eval_every: int | None = None, eval_episodes: int = 5, keep_best: bool = True) -> None:
        if algorithm not in ALGORITHMS:
            raise ConfigError(f"algorithm must be one of {list(ALGORITHMS)}, got {algorithm!r}")
        self.algorithm = algorithm
        self.total_steps = check_int("total_steps", total_steps, low=1)
        self.n_envs = check_int("n_envs", n_envs, low=1)
        if reward not in ("cost", "task"):
            raise ConfigError(f"reward must be 'cost' (minus the stage cost) or 'task' (its reward), got {reward!r}")
        self.reward = reward
        self.policy_kwargs = dict(policy_kwargs or {})
        self.algo_kwargs = dict(algo_kwargs or {})
        self.normalize = bool(normalize)
        self.eval_every = None if eval_every is None else check_int("eval_every", eval_every, low=1)
        self.eval_episodes = check_int("eval_episodes", eval_episodes, low=1)
        if not isinstance(keep_best, bool):
            raise ConfigError(f"keep_best must be true or false, got {keep_best!r}")
        self.keep_best = keep_best
        #: why the last training stopped early (``"wall budget"``), None when it ran to the end
        self.stopped: str | None = None
        #: the last training's evaluations: environment steps, mean return, steps spent evaluating
        self.evaluations: list[dict[str, Any]] = []

    def settings(self) -> dict[str, Any]:
        """What defines a trained policy (stored beside it)."""
        out = {"algorithm": self.algorithm, "total_steps": self.total_steps, "n_envs": self.n_envs,
               "reward": self.reward, "policy_kwargs": self.policy_kwargs, "algo_kwargs": self.algo_kwargs,
               "normalize": self.normalize}
        if self.eval_every is not None:  # absent otherwise, so runs saved before the option still load
            out |= {"eval_every": self.eval_every, "eval_episodes": self.eval_episodes}
            if not self.keep_best:
                out["keep_best"] = False
        return out

    def learn_env(self, make_env: Any, *, seed: int, progress: bool = False,
                  dt: float | None = None) -> tuple[Any, list[dict[str, Any]], dict[str, Any] | None]:
        """Train on ``n_envs`` environments from ``make_env()`` (any gymnasium env, e.g. a reference one).

        Returns the trained algorithm, the log of finished episodes (environment steps so far,
        return, length; with ``dt`` also the interaction time so far) and the frozen observation
        scaling (None without ``normalize``).
        """
        why = rl_available()
        if why is not None:
            raise ConfigError(f"{self.algorithm}: {why}")
        import torch
        from stable_baselines3.common.logger import Logger
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        vec = DummyVecEnv([lambda: Monitor(make_env()) for _ in range(self.n_envs)])
        vec.seed(seed)
        if self.normalize:
            vec = VecNormalize(vec, gamma=float(self.algo_kwargs.get("gamma", 0.99)))
        torch.manual_seed(seed)
        with _float32():
            model = _algorithm(self.algorithm)("MlpPolicy", vec, seed=seed, device="cpu", verbose=0,
                                               policy_kwargs=self.policy_kwargs or None, **self.algo_kwargs)
        # a logger of our own, without outputs: sb3's default one, even at verbose=0, makes an empty
        # SB3-<date> folder in the temporary directory at every learn() and leaves it there
        model.set_logger(Logger(folder=None, output_formats=[]))
        log: list[dict[str, Any]] = []
        self.evaluations, self.stopped = [], None
        ev = None if self.eval_every is None else _Evaluator(self, model, vec, make_env(), seed, dt)
        with _float32():
            model.learn(total_timesteps=self.total_steps, callback=_callbacks(self, log, dt, ev), progress_bar=progress)
            norm = ObsNormalizer.from_vec_normalize(vec) if self.normalize else None
            if ev is not None:
                ev.evaluate(int(model.num_timesteps))  # the final policy competes too
                if self.keep_best:
                    model.policy.load_state_dict(ev.best["params"])
                    norm = ev.best["norm"]
                self.evaluations[-1]["chosen_steps"] = ev.best["plant_steps"] if self.keep_best \
                    else int(model.num_timesteps)
        return model, log, norm

    def fit(self, sim: Any, task: Any, *, rng: np.random.Generator | None = None, seed: int | None = None,
            run_dir: str | Path | None = None, progress: bool = False) -> tuple[SB3Policy, LearnReport]:
        """Train (or load a finished run's policy) and return the controller and the report."""
        why = rl_available()
        if why is not None:
            raise ConfigError(f"{self.algorithm}: {why}")
        t0 = time.perf_counter()
        seed = int(rng.integers(2**31)) if rng is not None else int(seed or 0)
        env = ScenarioEnv(sim, task, reward=self.reward)
        if run_dir is None:
            return self._train(sim, task, env, seed, None, progress, t0)
        run = rl_run(Path(run_dir))
        with run.lock():
            if run.start({"task": task.name, "seed": seed, **self.settings()}):
                stored = run.read_json("log.json", check=_log_problem, recover="train into a new directory")
                if stored is not None:  # written last: the policy beside it is complete
                    return self._load(run.path, stored, env, task.dt, t0)
            return self._train(sim, task, env, seed, run, progress, t0)

    def _train(self, sim: Any, task: Any, env: Any, seed: int, run: RunDir | None, progress: bool,
               t0: float) -> tuple[SB3Policy, LearnReport]:
        model, log, norm = self.learn_env(lambda: ScenarioEnv(sim, task, reward=self.reward), seed=seed,
                                          progress=progress, dt=task.dt)
        steps = int(model.num_timesteps)
        if run is not None and self.stopped is None:  # a run cut by its budget is not one to reload
            model.save(run.path / "policy.zip")
            run.write_json("log.json", {"plant_steps": steps, "obs_norm": norm, "episodes": log,
                                        "evaluations": self.evaluations})
        return SB3Policy(model, env, norm), LearnReport(interaction_s=steps * task.dt, plant_steps=steps,
                                                        wall_s=time.perf_counter() - t0, trials=log,
                                                        extra={"model": model, "evaluations": self.evaluations},
                                                        evaluations=list(self.evaluations), stopped=self.stopped)

    def _load(self, path: Path, stored: dict[str, Any], env: Any, dt: float,
              t0: float) -> tuple[SB3Policy, LearnReport]:
        with _float32():
            model = _algorithm(self.algorithm).load(path / "policy.zip", device="cpu")
        steps = int(stored["plant_steps"])
        evaluations = list(stored.get("evaluations", []))
        return SB3Policy(model, env, stored.get("obs_norm")), LearnReport(
            interaction_s=steps * dt, plant_steps=steps, wall_s=time.perf_counter() - t0, trials=stored["episodes"],
            extra={"model": model, "loaded": True, "evaluations": evaluations}, evaluations=evaluations)


#: The format marker of a reinforcement-learning run's config.json (`controlkit.core.rundir.RunDir`).
FORMAT = "controlkit.SB3Learner/2"


def rl_run(path: Path) -> RunDir:
    """A PPO / TRPO / SAC run directory: ``config.json`` (what was trained), ``policy.zip``, ``log.json`` (last)."""
    return RunDir(path, FORMAT, what="reinforcement-learning run")


def _log_problem(v: Any) -> str | None:
    if not isinstance(v, dict) or not isinstance(v.get("plant_steps"), int) or not isinstance(v.get("episodes"), list):
        return "no plant_steps and episodes"
    return None


class _Evaluator:
    """The deterministic policy's periodic evaluations (the same seeded episodes each time) and the best one."""

    def __init__(self, learner: SB3Learner, model: Any, vec: Any, env: Any, seed: int, dt: float | None) -> None:
        self.learner, self.model, self.vec, self.env, self.seed, self.dt = learner, model, vec, env, seed, dt
        self.best: dict[str, Any] = {}

    def evaluate(self, steps: int) -> None:
        """Evaluate the policy as it is after ``steps`` environment steps; keep it if it is the best so far."""
        lr = self.learner
        norm = ObsNormalizer.from_vec_normalize(self.vec) if lr.normalize else None
        ret, n = deterministic_return(self.model, self.env, lr.eval_episodes, seed=self.seed + 7919,
                                      norm=None if norm is None else ObsNormalizer(**norm))
        lr.evaluations.append({"plant_steps": steps, "interaction_s": None if self.dt is None else steps * self.dt,
                               "return": ret, "eval_steps": n})
        if not self.best or ret > self.best["return"]:
            self.best.update({"return": ret, "plant_steps": steps, "norm": norm,
                              "params": copy.deepcopy(self.model.policy.state_dict())})


def _callbacks(learner: SB3Learner, log: list[dict[str, Any]], dt: float | None, ev: _Evaluator | None) -> list[Any]:
    """sb3 callbacks: the finished episodes' log, the periodic evaluations, the wall budget's stop."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _Log(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", ()):
                ep = info.get("episode")
                if ep is not None:
                    n = int(self.num_timesteps)
                    log.append({"plant_steps": n, "interaction_s": None if dt is None else n * dt,
                                "return": float(ep["r"]), "length": int(ep["l"])})
            return True

    class _Every(BaseCallback):
        next_at = learner.eval_every

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_at:
                self.next_at += learner.eval_every
                ev.evaluate(int(self.num_timesteps))
            return True

    class _Budget(BaseCallback):
        def _on_step(self) -> bool:
            if budget_spent():
                learner.stopped = "wall budget"
                return False  # sb3 ends learn() here; the policy so far is kept
            return True

    return [_Log()] + ([_Every()] if ev is not None else []) + [_Budget()]
