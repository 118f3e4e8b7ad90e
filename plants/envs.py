"""Gymnasium environments for every CasADi plant, reproducing the reference environments.

Each environment steps the plant's discrete map (the reference scheme by default, or any other
scheme with ``scheme=``), computes the reference observation, reward and termination, and draws
its reset states from ``self.np_random`` (seeded through ``reset(seed=...)``). Optional Gaussian
measurement noise (``measurement_noise_std``) is added to the observed states, also from
``self.np_random``.

Differences from the originals, on purpose: the state is float64 (the Qube original is float32);
the Quanser cart-pole's 1e-6 V action noise is off unless ``action_noise_std`` is given, and then
drawn from the seeded env RNG rather than numpy's global RNG.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from controlkit.core import DiscretizationSpec, SymbolicPlant, Task
from controlkit.core.errors import ConfigError, NonFiniteError, check_nonnegative

from . import ball_balancer, mcpilco_cartpole, quanser_cartpole, qube, render2d

__all__ = ["BallBalancerEnv", "MCPilcoCartPoleEnv", "PlantEnv", "QuanserCartPoleEnv", "QubeEnv"]


class PlantEnv(gym.Env):
    """Base class: a plant, its discretisation and a task.

    Args:
        plant: The plant.
        task: The task (timing, resets, rewards).
        scheme: ``"reference"`` (the plant's reference simulator) or one of ``rk4``, ``cvodes``,
            ``semi-implicit-euler``, ``euler`` at the task's dt.
        substeps: Sub-steps for fixed-step schemes other than the reference (default: the
            reference's count).
        measurement_noise_std: Std of Gaussian noise on the observed states (scalar or per state).
        render_mode: ``None`` or ``"rgb_array"`` (`render` returns an (H, W, 3) uint8 frame drawn by
            `plants.render2d`: the cart and pole, the Qube's arm and pendulum, the ball on the plate).
        render_size: (width, height) of the frames in pixels.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, plant: SymbolicPlant, task: Task, *, scheme: str = "reference",
                 substeps: int | None = None, measurement_noise_std: float | np.ndarray = 0.0,
                 render_mode: str | None = None, render_size: tuple[int, int] = (400, 300)) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"render_mode={render_mode!r} is not supported by {type(self).__name__}; "
                              "use None or 'rgb_array'")
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.metadata = {**self.metadata, "render_fps": round(1 / task.dt)}
        self.plant, self.task = plant, task
        ref = plant.reference()
        if scheme == "reference":
            self.spec = ref if np.isclose(ref.dt, task.dt) else DiscretizationSpec(
                dt=task.dt, scheme=ref.scheme, substeps=ref.substeps, input_map=ref.input_map,
                input_map_name=ref.input_map_name)
        else:
            self.spec = DiscretizationSpec(dt=task.dt, scheme=scheme, substeps=substeps or ref.substeps)
        self.scheme = scheme
        self._F = plant.discretize(self.spec)
        std = np.broadcast_to(np.asarray(measurement_noise_std, dtype=np.float64), (plant.nx,)).copy()
        for s in std:
            check_nonnegative("measurement_noise_std", float(s))
        self.measurement_noise_std = std
        lo, hi = plant.inputs.low, plant.inputs.high
        self.action_space = spaces.Box(lo.astype(np.float32), hi.astype(np.float32), dtype=np.float32)
        self.state = np.zeros(plant.nx)

    def render(self) -> np.ndarray | None:
        """The current state as an (H, W, 3) uint8 frame with ``render_mode="rgb_array"``, else None."""
        if self.render_mode != "rgb_array":
            return None
        prims, frame = self._scene(self.state)
        return render2d.rasterize(prims, frame, *self.render_size)

    def _scene(self, x: np.ndarray) -> tuple[list, Any]:  # pragma: no cover - every env overrides it
        raise NotImplementedError

    # helpers --------------------------------------------------------------------------------
    def _step_plant(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        xn = np.asarray(self._F(x, u)).ravel()
        if not np.all(np.isfinite(xn)):
            raise NonFiniteError(f"{type(self).__name__}: state became non-finite after u={u.tolist()}")
        return xn

    def _noisy(self, x: np.ndarray) -> np.ndarray:
        if np.any(self.measurement_noise_std > 0):
            return x + self.measurement_noise_std * self.np_random.standard_normal(x.shape)
        return x

    def _action(self, action: Any) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.plant.nu,):
            raise ValueError(f"action has shape {np.shape(action)}, expected ({self.plant.nu},) "
                             f"for inputs {self.plant.input_names}")
        if not np.all(np.isfinite(a)):
            raise NonFiniteError(f"action must be finite, got {a.tolist()}")
        return a


# --------------------------------------------------------------------------------------- Qube
class QubeEnv(PlantEnv):
    """``Qube-100-v0``: obs [cos θ, sin θ, cos α, sin α, θ̇, α̇] (float32), reward ≤ 0.01 per step.

    The reward uses the pre-step state and the commanded (unclipped) voltage; ``terminated`` is
    True when the pre-step state leaves the state box (the step is still executed, as in the
    reference). Reset draws 0.01·N(0, I) (float32) and runs three hidden zero-voltage sub-steps.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(qube.Qube(), qube.swing_up_task(), **kwargs)
        high = np.array([1, 1, 1, 1, 30, 40], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._reward = self.task.reward
        ref = self.spec
        self._F_sub = self.plant.discretize(DiscretizationSpec(
            dt=ref.dt / ref.substeps, scheme=ref.scheme, substeps=1, input_map=ref.input_map,
            input_map_name=ref.input_map_name))
        # The reference limiter clips inside the map; other schemes clip here.
        self._clip = self.scheme != "reference"

    def _scene(self, x: np.ndarray):
        return render2d.qube_scene(x[0], x[1], self.plant.params.Lr, self.plant.params.Lp)

    def _obs(self, x: np.ndarray) -> np.ndarray:
        th, al, thd, ald = self._noisy(x)
        return np.array([np.cos(th), np.sin(th), np.cos(al), np.sin(al), thd, ald], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reference reset; ``options={"x0": [...]}`` sets the sampled state instead."""
        super().reset(seed=seed)
        if options and "x0" in options:
            x = self.plant.check_state(options["x0"], "x0")
        else:
            x = 0.01 * self.np_random.standard_normal(4).astype(np.float32).astype(np.float64)
        x = np.asarray(self._F_sub(x, 0.0)).ravel()  # _calibrate: one zero-voltage sim step
        x = np.asarray(self._F(x, 0.0)).ravel()  # reset's step(0): one control step
        self.state = x
        return self._obs(x), {"state": x.copy()}

    def step(self, action: Any):
        """One 0.01 s control step."""
        a = self._action(action)
        x = self.state
        r = float(np.float32(self._reward.numpy(x, a)))
        terminated = not self.task.constraints.state_ok(x)
        u = np.clip(a, -qube.V_MAX, qube.V_MAX) if self._clip else a
        self.state = self._step_plant(x, u)
        return self._obs(self.state), r, terminated, False, {"state": self.state.copy()}


# ------------------------------------------------------------------------------ Ball Balancer
class BallBalancerEnv(PlantEnv):
    """``BallBalancerSim-v0``: obs [θx, θy, x, y, filtered velocities] (float32), reward in (0, 1].

    Args:
        simplified: Simplified ball dynamics (``BallBalancerSimSimpleDyn-v0``).
        **kwargs: See `PlantEnv`.
    """

    def __init__(self, *, simplified: bool = False, **kwargs: Any) -> None:
        plant = ball_balancer.BallBalancer(simplified=simplified)
        super().__init__(plant, ball_balancer.stabilize_task(), **kwargs)
        high = ball_balancer.STATE_HIGH.astype(np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._reward = self.task.reward
        self._filter = ball_balancer.VelocityFilter(self.task.dt, 4)
        self._state_high = high.astype(np.float64)

    def _scene(self, x: np.ndarray):
        return render2d.ball_balancer_scene(x[2], x[3])

    def _effective(self, a: np.ndarray) -> np.ndarray:
        P = self.plant.params
        v = np.clip(a, -ball_balancer.V_MAX, ball_balancer.V_MAX)
        for j, ax in enumerate(("x", "y")):
            if getattr(P, f"V_thold_{ax}_neg") <= v[j] <= getattr(P, f"V_thold_{ax}_pos"):
                v[j] = 0.0
        return v

    def _obs_vector(self, x: np.ndarray, vel: np.ndarray) -> np.ndarray:
        return np.concatenate([x[:4], vel])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Ball on the reference ring (or ``options={"x0": [...8 or 10 values]}``); no step."""
        super().reset(seed=seed)
        if options and "x0" in options:
            x = self.plant.complete_state(options["x0"])
        else:
            x = self.task.initial_state.sample(self.np_random)
        self.state = x
        xm = self._noisy(x)
        self._filter.reset(xm[:4])
        # The reference returns the exact state at reset, not the filtered one.
        obs = xm[:8].astype(np.float32)
        return obs, {"state": x.copy()}

    def step(self, action: Any):
        """One 0.004 s step: clip + dead zone, semi-implicit Euler, filter, reward."""
        a = self._effective(self._action(action))
        self.state = self._step_plant(self.state, a)
        xm = self._noisy(self.state)
        vel = self._filter(xm[:4])
        obs = self._obs_vector(xm, vel)
        r = float(self._reward.numpy(np.concatenate([obs, [0.0, 0.0]]), a))
        s8 = self.state[:8]
        terminated = not bool(np.all(np.abs(s8) <= self._state_high))
        return obs.astype(np.float32), r, terminated, False, {"state": self.state.copy(), "u_applied": a}


# --------------------------------------------------------------------------- Quanser cart-pole
class QuanserCartPoleEnv(PlantEnv):
    """``CartpoleSwingShort-v0`` and relatives: obs [x, sin θ, cos θ, ẋ, θ̇], reward 1 - cos θ.

    Args:
        long_pole: The long pole (0.23 kg, 0.641 m) instead of the short one.
        stabilization: The ``Stab`` variant (start near upright, end if |θ - ±π| > 0.25).
        action_noise_std: Std of Gaussian noise added to the voltage on every step, drawn from the
            env RNG (the reference adds 1e-6 from numpy's global RNG); default 0.
        **kwargs: See `PlantEnv`.
    """

    def __init__(self, *, long_pole: bool = False, stabilization: bool = False,
                 action_noise_std: float = 0.0, **kwargs: Any) -> None:
        plant = quanser_cartpole.QuanserCartPole.from_variant("long" if long_pole else "short")
        task = quanser_cartpole.stabilize_task() if stabilization else quanser_cartpole.swing_up_task()
        super().__init__(plant, task, **kwargs)
        self.stabilization = stabilization
        self.action_noise_std = check_nonnegative("action_noise_std", action_noise_std)
        high = np.array([quanser_cartpole.X_LIM, 1, 1, np.inf, np.inf], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._reward = self.task.reward
        self._x_done = quanser_cartpole.X_LIM - quanser_cartpole.SAFE_RANGE
        self._prev_pos = np.zeros(2)

    @staticmethod
    def wrap(theta: float) -> float:
        """θ wrapped to [-π, π), as in the reference env state."""
        return (theta + np.pi) % (2 * np.pi) - np.pi

    def _scene(self, x: np.ndarray):
        return render2d.cartpole_scene(x[0], x[1], 2 * self.plant.params.pl, quanser_cartpole.X_LIM)

    def _obs(self, x: np.ndarray, prev_pos: np.ndarray) -> np.ndarray:
        xm = self._noisy(x)
        vel = (xm[:2] - prev_pos) / self.task.dt  # reference NoFilter: finite differences
        obs = np.array([xm[0], np.sin(xm[1]), np.cos(xm[1]), vel[0], vel[1]], dtype=np.float32)
        return obs, xm[:2].copy()

    def _done(self, x: np.ndarray) -> bool:
        th = self.wrap(x[1])
        out = abs(x[0]) > self._x_done
        if self.stabilization:
            out = out or abs(th - np.sign(th) * np.pi) > quanser_cartpole.STABILIZATION_TH
        return bool(out)

    def _advance(self, a: np.ndarray):
        x = self.state
        r = float(np.float32(-np.cos(x[1]))) + 1.0
        done = self._done(x)
        if done:
            a = a * 0.0  # the reference applies a zero action once done is flagged
        if self.action_noise_std > 0:
            a = a + self.action_noise_std * self.np_random.standard_normal(1)
        self.state = self._step_plant(x, a)
        obs, self._prev_pos = self._obs(self.state, self._prev_pos)
        return obs, r, done

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reference reset (x = 0, θ from the task's distribution), then one zero step."""
        super().reset(seed=seed)
        if options and "x0" in options:
            x = self.plant.check_state(options["x0"], "x0")
        else:
            x = self.task.initial_state.sample(self.np_random)
        self.state = x
        self._prev_pos = x[:2].copy()
        obs, _, _ = self._advance(np.zeros(1))
        return obs, {"state": self.state.copy()}

    def step(self, action: Any):
        """One 0.002 s step (voltage not clipped, as in the reference)."""
        obs, r, done = self._advance(self._action(action))
        return obs, r, done, False, {"state": self.state.copy()}


# ------------------------------------------------------------------------ MC-PILCO cart-pole
class MCPilcoCartPoleEnv(PlantEnv):
    """MC-PILCO cart-pole swing-up: obs [p, ṗ, cos θ, sin θ, θ̇], reward = -saturating cost.

    MC-PILCO ships no gym environment; this one uses MC-PILCO's Scenario 1 task (0.05 s, 3 s,
    x0 ~ N(0, 1e-4 I), |u| ≤ 10 N) and the reference CVODES integration.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(mcpilco_cartpole.MCPilcoCartPole(), mcpilco_cartpole.swing_up_task(), **kwargs)
        high = np.full(5, np.inf, dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)

    def _scene(self, x: np.ndarray):
        return render2d.cartpole_scene(x[0], x[2], self.plant.params.pole_length, 1.0)

    def _obs(self, x: np.ndarray) -> np.ndarray:
        p, pd, th, thd = self._noisy(x)
        return np.array([p, pd, np.cos(th), np.sin(th), thd], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """x0 ~ N(0, 1e-4 I) (or ``options={"x0": [...]}``)."""
        super().reset(seed=seed)
        if options and "x0" in options:
            self.state = self.plant.check_state(options["x0"], "x0")
        else:
            self.state = self.task.initial_state.sample(self.np_random)
        return self._obs(self.state), {"state": self.state.copy()}

    def step(self, action: Any):
        """One 0.05 s ZOH step; force clipped to ±10 N."""
        a = np.clip(self._action(action), self.task.constraints.u_low, self.task.constraints.u_high)
        r = -float(self.task.cost.numpy(self.state, a))
        self.state = self._step_plant(self.state, a)
        return self._obs(self.state), r, False, False, {"state": self.state.copy()}


ENV_IDS: dict[str, dict[str, Any]] = {
    "controlkit/Qube-v0": {"entry_point": "plants.envs:QubeEnv", "max_episode_steps": 600},
    "controlkit/BallBalancer-v0": {"entry_point": "plants.envs:BallBalancerEnv", "max_episode_steps": 1000},
    "controlkit/BallBalancerSimpleDyn-v0": {"entry_point": "plants.envs:BallBalancerEnv",
                                            "max_episode_steps": 1000, "kwargs": {"simplified": True}},
    "controlkit/CartpoleSwingShort-v0": {"entry_point": "plants.envs:QuanserCartPoleEnv",
                                         "max_episode_steps": 10000, "kwargs": {}},
    "controlkit/CartpoleSwingLong-v0": {"entry_point": "plants.envs:QuanserCartPoleEnv",
                                        "max_episode_steps": 10000, "kwargs": {"long_pole": True}},
    "controlkit/CartpoleStabShort-v0": {"entry_point": "plants.envs:QuanserCartPoleEnv",
                                        "max_episode_steps": 10000, "kwargs": {"stabilization": True}},
    "controlkit/CartpoleStabLong-v0": {"entry_point": "plants.envs:QuanserCartPoleEnv",
                                       "max_episode_steps": 10000,
                                       "kwargs": {"stabilization": True, "long_pole": True}},
    "controlkit/MCPilcoCartPole-v0": {"entry_point": "plants.envs:MCPilcoCartPoleEnv", "max_episode_steps": 60},
    "controlkit/MujocoCartPole-v0": {"entry_point": "plants.envs_mujoco:MujocoCartPoleEnv", "max_episode_steps": 60},
    "controlkit/UR5Tracking-v0": {"entry_point": "plants.envs_mujoco:UR5TrackingEnv", "max_episode_steps": 200},
}


def register_envs() -> None:
    """Register every environment id with gymnasium (idempotent)."""
    for env_id, spec in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, **spec)
