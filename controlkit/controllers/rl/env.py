"""A gymnasium environment from any simulator and task: what model-free learners train on.

Observation: the measured states (with the simulator's noise), every angle as (sin, cos), so the
policy sees no jump at ±π. Action: [-1, 1]^nu, scaled to the task's input box (the usual
convention of stable-baselines3). Reward: minus the task's stage cost at the true state and the
applied input (the quantity every controller is compared on), or the task's reference reward
with ``reward="task"``. Episodes last the task's ``n_steps`` (truncation, not termination) and start
from ``task.initial_state`` drawn with the environment's seeded RNG.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from ...core.errors import ConfigError, NonFiniteError, SolverError

__all__ = ["ActionRepeat", "ScenarioEnv", "observation"]


def observation(y: NDArray[np.float64], angle_columns: list[int]) -> NDArray[np.float32]:
    """Measured states with the angle columns replaced by (sin, cos) pairs, as float32."""
    keep = [y[..., i] for i in range(y.shape[-1]) if i not in angle_columns]
    trig = [f(y[..., i]) for i in angle_columns for f in (np.sin, np.cos)]
    return np.stack(keep + trig, axis=-1).astype(np.float32)


class ScenarioEnv(gym.Env):
    """``SimulatorProtocol`` + `Task` as a gymnasium environment.

    Args:
        sim: The simulator (stateless: one may serve several environments).
        task: Timing, initial states, cost or reward, input box.
        reward: ``"cost"`` (minus the stage cost) or ``"task"`` (the task's reference reward).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, sim: Any, task: Any, *, reward: Literal["cost", "task"] = "cost") -> None:
        box = task.constraints.finite_input_box()
        if box is None:
            raise ConfigError("a model-free learner acts inside the task's input box; the task gives no finite bounds")
        if reward not in ("cost", "task"):
            raise ConfigError(f"reward must be 'cost' or 'task', got {reward!r}")
        fn = task.cost if reward == "cost" else task.reward
        if fn is None:
            raise ConfigError(f"reward={reward!r} needs the task's {'cost' if reward == 'cost' else 'reward'}; "
                              "the task has none")
        lo, hi = box
        self.sim, self.task, self.reward_kind = sim, task, reward
        self._fn = fn
        self._mid, self._half = (np.asarray(hi) + np.asarray(lo)) / 2, (np.asarray(hi) - np.asarray(lo)) / 2
        measured = list(sim.measurement.measured)
        angles = {sim.state_names[i] for i in sim.states.angles}
        self.angle_columns = [j for j, n in enumerate(measured) if n in angles]
        n_obs = len(measured) + len(self.angle_columns)
        self.observation_space = spaces.Box(-np.inf, np.inf, (n_obs,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (sim.nu,), dtype=np.float32)
        self.x = np.zeros(sim.nx)
        self.k = 0

    def input(self, action: Any) -> NDArray[np.float64]:
        """The plant input of an action in [-1, 1]^nu (clipped to the box)."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self.sim.nu), -1.0, 1.0)
        return self._mid + self._half * a

    def _obs(self) -> NDArray[np.float32]:
        return observation(self.sim.measure(self.x, self.np_random), self.angle_columns)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """A new episode from the task's initial-state distribution."""
        super().reset(seed=seed)
        self.x = self.sim.reset(self.task.initial_state.sample(self.np_random))
        self.k = 0
        return self._obs(), {}

    def step(self, action: Any):
        """One control period."""
        u = self.input(action)
        c = float(self._fn.at(self.k).numpy(self.x, u))
        r = -c if self.reward_kind == "cost" else c
        try:
            self.x = self.sim.step(self.x, u, self.np_random)
        except (SolverError, NonFiniteError):  # the integrator gave up: the state left any sensible range
            self.x = np.full(self.sim.nx, np.nan)
        self.k += 1
        if not np.all(np.isfinite(self.x)):  # a diverged state ends the episode with the worst reward seen
            return np.zeros(self.observation_space.shape, np.float32), r, True, False, {"diverged": True}
        return self._obs(), r, False, self.k >= self.task.n_steps, {}


class ActionRepeat(gym.Wrapper):
    """Hold each action for ``k`` steps of the wrapped environment and sum their rewards.

    The usual action repeat of continuous-control RL (PlaNet, Dreamer, DrQ on dm_control): a
    500 Hz reference environment becomes a 500/k Hz decision problem, so a discount of 0.99 spans
    100·k steps of the plant. The observation is the last step's. An episode that ends inside the
    repetition ends the step there. ``info["repeated"]`` counts the wrapped steps taken, and
    ``info["states"]``, where the wrapped environment reports ``info["state"]``, lists every one
    of them (so a trajectory read off the wrapper keeps the plant's rate). Unlike gymnasium's
    ``MaxAndSkipObservation`` (Atari frame skipping), no maximum over observations is taken.
    """

    def __init__(self, env: gym.Env, k: int) -> None:
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ConfigError(f"action repeat must be a positive integer, got {k!r}")
        super().__init__(env)
        self.k = int(k)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Up to ``k`` steps with ``action``: the last observation, the summed reward, the last flags."""
        total, states, n = 0.0, [], 0
        while n < self.k:
            obs, r, term, trunc, info = self.env.step(action)
            total, n = total + float(r), n + 1
            if "state" in info:
                states.append(info["state"])
            if term or trunc:
                break
        info = dict(info, repeated=n)
        if states:
            info["states"] = states
        return obs, total, term, trunc, info
