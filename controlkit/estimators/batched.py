"""Estimators on batches of particles (torch): what MC-PILCO4PMS runs inside every particle.

Each class takes the plant-side estimator it mirrors and applies the same filter to (P, ·)
particle tensors, so the particles see the estimates the deployed policy will see; the states
returned carry the estimated positions and velocities in place of the true ones.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy import signal

from .kinematic import KinematicKalmanFilter
from .lowpass import DifferentiatingFilter

__all__ = ["BatchedDifferentiatingFilter", "BatchedKinematicKalman"]


class BatchedDifferentiatingFilter:
    """A `DifferentiatingFilter` run on a batch of particles at once (torch, differentiable).

    MC-PILCO4PMS's online velocity estimate inside every particle: the same IIR filter (its b, a and
    steady-state initial conditions) on particle tensors (P, n_pos), with measurement noise added.
    """

    def __init__(self, filt: DifferentiatingFilter, pos_idx: list[int], vel_idx: list[int], noise_std: np.ndarray):
        self.b = torch.as_tensor(filt.b)
        self.a = torch.as_tensor(filt.a)
        self.zi = torch.as_tensor(signal.lfilter_zi(filt.b, filt.a))
        self.pos_idx, self.vel_idx = pos_idx, vel_idx
        self.noise_std = torch.as_tensor(noise_std)

    def reset(self, p0: torch.Tensor) -> list[torch.Tensor]:
        """The filter's state for particles at rest at positions p0 (P, n_pos)."""
        return [self.zi[i] * p0 for i in range(len(self.zi))]

    def step(self, z: list[torch.Tensor], x: torch.Tensor, eps: torch.Tensor):
        """Estimate (P, nx) from the true particle state x and noise eps (P, n_pos)."""
        p = x[:, self.pos_idx] + self.noise_std * eps
        v = self.b[0] * p + z[0]
        new = []
        for i in range(len(z)):
            nxt = z[i + 1] if i + 1 < len(z) else 0.0
            new.append(self.b[i + 1] * p + nxt - self.a[i + 1] * v)
        cols = list(x.unbind(-1))
        for j, i in enumerate(self.pos_idx):
            cols[i] = p[:, j]
        for j, i in enumerate(self.vel_idx):
            cols[i] = v[:, j]
        return torch.stack(cols, -1), new


class BatchedKinematicKalman:
    """A `KinematicKalmanFilter` run on a batch of particles at once (torch, differentiable).

    MC-PILCO4PMS's Kalman variant (``PMSConfig(online="kalman")``): the plant filter's own
    (data-independent) gain sequence, applied to every particle tensor.
    """

    def __init__(self, kf: KinematicKalmanFilter, n_steps: int):
        self.pos_idx, self.vel_idx = kf.pos_idx, kf.vel_idx
        self.noise_std = torch.as_tensor(kf.measurement.noise_std[kf.meas_idx])
        self.FT = torch.as_tensor(kf.F.T.copy())
        self.KT = torch.as_tensor(kf.gains(n_steps).transpose(0, 2, 1).copy())  # (T, n, 2n)
        self.n = kf.n

    def reset(self, p0: torch.Tensor) -> list:
        """The filter's state (estimate, step) for particles at positions p0 (P, n_pos), at rest."""
        return [torch.cat([p0, torch.zeros_like(p0)], -1), 0]

    def step(self, z: list, x: torch.Tensor, eps: torch.Tensor):
        """Estimate (P, nx) from the true particle state x and noise eps (P, n_pos)."""
        xhat, k = z
        if k >= self.KT.shape[0]:
            raise IndexError(f"the particle Kalman filter has gains for {self.KT.shape[0]} steps, step {k} asked")
        p = x[:, self.pos_idx] + self.noise_std * eps
        if k:
            xhat = xhat @ self.FT
        xhat = xhat + (p - xhat[:, : self.n]) @ self.KT[k]
        cols = list(x.unbind(-1))
        for j, i in enumerate(self.pos_idx):
            cols[i] = xhat[:, j]
        for j, i in enumerate(self.vel_idx):
            cols[i] = xhat[:, self.n + j]
        return torch.stack(cols, -1), [xhat, k + 1]
