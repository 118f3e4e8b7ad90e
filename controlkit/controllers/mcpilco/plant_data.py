"""What an MC-PILCO run takes from the plant: exploration inputs, online estimates, transitions."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...core.task import Task
from ...core.trajectory import Trajectory
from ...data import TransitionDataset
from ...estimators import DifferentiatingFilter, KinematicKalmanFilter, zero_phase_states
from ...policies.exploration import PDReference, SumOfSinusoids, UniformRandom
from .config import MCPilcoConfig

__all__ = ["exploration_policy", "online_estimator", "transitions"]


def exploration_policy(cfg: MCPilcoConfig, task: Task, u_max: np.ndarray, seed: int) -> Any:
    """The controller of the exploration rollout (`MCPilcoConfig.exploration`)."""
    if cfg.exploration == "uniform":
        return UniformRandom(u_max, seed=seed)
    if cfg.exploration == "sinusoids":
        return SumOfSinusoids(u_max, seed=seed)
    kp, kd = cfg.exploration_pd
    return PDReference(task.reference, task.dt, kp, kd, u_max)


def online_estimator(cfg: MCPilcoConfig, sim: Any) -> DifferentiatingFilter | KinematicKalmanFilter | None:
    """MC-PILCO4PMS's online velocity estimator on the plant (None for a fully measured one)."""
    if cfg.pms is None:
        return None
    if cfg.pms.online == "kalman":
        return KinematicKalmanFilter(sim.measurement, sim.dt, accel_std=cfg.pms.kalman_accel_std,
                                     v0_std=cfg.pms.kalman_v0_std)
    cutoff_hz = cfg.pms.online_cutoff * 0.5 / sim.dt
    return DifferentiatingFilter.finite_difference_lowpass(sim.measurement, sim.dt, cutoff_hz, cfg.pms.online_order)


def transitions(cfg: MCPilcoConfig, traj: Trajectory, sim: Any) -> tuple[TransitionDataset, int]:
    """The GP's training transitions of a rollout and how many `MCPilcoConfig.data_limits` left out.

    The states are the measured ones, or their zero-phase estimate (PMS); a transition is left out
    when a limited state reaches its limit at either end.
    """
    if cfg.pms is None:
        S = traj.y
    else:
        S = zero_phase_states(traj.y, sim.measurement, sim.dt, cutoff_hz=cfg.pms.offline_cutoff_hz)
    X, U, Xn = S[:-1], traj.u, S[1:]
    if not cfg.data_limits:
        return TransitionDataset(X, U, Xn), 0
    idx = sim.plant.states.indices([n for n, _ in cfg.data_limits])
    lim = np.array([v for _, v in cfg.data_limits])
    keep = ~((np.abs(X[:, idx]) >= lim) | (np.abs(Xn[:, idx]) >= lim)).any(axis=1)
    return TransitionDataset(X[keep], U[keep], Xn[keep]), int((~keep).sum())
