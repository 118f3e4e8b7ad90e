"""Gymnasium environments for the MuJoCo cart-pole and the UR5 (``render_mode="rgb_array"``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controlkit.core.errors import ConfigError, NonFiniteError

from . import mujoco_cartpole, ur5

__all__ = ["MujocoCartPoleEnv", "UR5TrackingEnv"]


class _MujocoEnv(gym.Env):
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, plant, task, *, measurement_noise_std: float = 0.0, render_mode: str | None = None,
                 width: int = 480, height: int = 360) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.plant, self.task, self.render_mode = plant, task, render_mode
        self.metadata = {**self.metadata, "render_fps": round(1 / plant.dt)}
        self.noise = float(measurement_noise_std)
        self.width, self.height = width, height
        self.action_space = spaces.Box(plant.inputs.low.astype(np.float32), plant.inputs.high.astype(np.float32),
                                       dtype=np.float32)
        self.state = np.zeros(plant.nx)

    def _measured(self) -> np.ndarray:
        x = self.state
        if self.noise > 0:
            x = x + self.noise * self.np_random.standard_normal(x.shape)
        return x

    def _action(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.plant.nu,):
            raise ValueError(f"action has shape {np.shape(action)}, expected ({self.plant.nu},)")
        if not np.all(np.isfinite(a)):
            raise NonFiniteError(f"action must be finite, got {a.tolist()}")
        return a

    def render(self):
        """RGB frame (height, width, 3) of the current state."""
        if self.render_mode != "rgb_array":
            return None
        return self.plant.render(self.state, width=self.width, height=self.height)

    def close(self):
        """Release the renderer."""
        if self.plant._renderer is not None:
            self.plant._renderer.close()
            self.plant._renderer = None


class MujocoCartPoleEnv(_MujocoEnv):
    """MC-PILCO's MuJoCo cart-pole swing-up: obs [x, cos θ, sin θ, ẋ, θ̇], reward = -saturating cost."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(mujoco_cartpole.MujocoCartPole(), mujoco_cartpole.swing_up_task(), **kwargs)
        self.action_space = spaces.Box(np.float32(-2.5), np.float32(2.5), shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float32)

    def _obs(self) -> np.ndarray:
        x, th, xd, thd = self._measured()
        return np.array([x, np.cos(th), np.sin(th), xd, thd], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Hanging start (θ ≈ π), or ``options={"x0": [...]}``."""
        super().reset(seed=seed)
        self.state = (self.plant.check_state(options["x0"], "x0") if options and "x0" in options
                      else self.task.initial_state.sample(self.np_random))
        return self._obs(), {"state": self.state.copy()}

    def step(self, action: Any):
        """One 0.05 s control step (5 RK4 physics steps)."""
        a = np.clip(self._action(action), -2.5, 2.5)
        r = -float(self.task.cost.numpy(self.state, a))
        self.state = self.plant.step(self.state, a)
        return self._obs(), r, False, False, {"state": self.state.copy()}


class UR5TrackingEnv(_MujocoEnv):
    """UR5 joint-trajectory tracking: obs [q, q̇, q_ref(t), q̇_ref(t)], reward = -tracking cost."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(ur5.UR5(), ur5.tracking_task(), **kwargs)
        self.ref = self.task.reference
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(24,), dtype=np.float32)
        self.k = 0

    def _obs(self) -> np.ndarray:
        r = self.ref[min(self.k, self.ref.shape[0] - 1)]
        return np.concatenate([self._measured(), r]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start on the reference's first row (plus 1e-3 noise), or ``options={"x0": [...]}``."""
        super().reset(seed=seed)
        self.k = 0
        self.state = (self.plant.check_state(options["x0"], "x0") if options and "x0" in options
                      else self.task.initial_state.sample(self.np_random))
        return self._obs(), {"state": self.state.copy()}

    def step(self, action: Any):
        """One 0.02 s control step (20 Euler physics steps)."""
        a = self._action(action)
        self.state = self.plant.step(self.state, a)
        self.k += 1
        r = -float(ur5.tracking_cost(self.state[None], self.ref[min(self.k, self.ref.shape[0] - 1)][None])[0])
        return self._obs(), r, False, False, {"state": self.state.copy()}
