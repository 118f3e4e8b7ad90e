"""Particles through a GP model: MC-PILCO's Monte Carlo rollout and its compiled step.

`particle_rollout` propagates M particles of the closed loop (policy on the particles' states,
or, for MC-PILCO4PMS, on the positions filtered inside every particle) through reparameterised
GP samples and returns states, inputs and the mean cost, differentiable in the policy's
parameters; `compiled_particle_step` is the same step fused by ``torch.compile``.

References:
    Amadio, Dalla Libera, Antonello, Nikovski, Carli, Romeres, "Model-based policy search using
    Monte Carlo gradient estimation with real systems application", IEEE T-RO 38(6), 2022.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import torch
from scipy import signal

from ...core.task import Task
from ...estimators.kinematic import KinematicKalmanFilter
from ...estimators.lowpass import DifferentiatingFilter
from ...models.gp import GPDynamicsModel, GPFunctionSamples

__all__ = ["compiled_particle_step", "particle_rollout"]

class _ParticleFilter:
    """The online velocity filter of MC-PILCO4PMS, on particle tensors (P, n_pos)."""

    def __init__(self, filt: DifferentiatingFilter, pos_idx: list[int], vel_idx: list[int], noise_std: np.ndarray):
        self.b = torch.as_tensor(filt.b)
        self.a = torch.as_tensor(filt.a)
        self.zi = torch.as_tensor(signal.lfilter_zi(filt.b, filt.a))
        self.pos_idx, self.vel_idx = pos_idx, vel_idx
        self.noise_std = torch.as_tensor(noise_std)

    def reset(self, p0: torch.Tensor) -> list[torch.Tensor]:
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


class _ParticleKalman:
    """The kinematic Kalman filter of MC-PILCO4PMS (``PMSConfig(online="kalman")``) on particles.

    The plant filter's own (data-independent) gain sequence, applied to every particle tensor.
    """

    def __init__(self, kf: KinematicKalmanFilter, n_steps: int):
        self.pos_idx, self.vel_idx = kf.pos_idx, kf.vel_idx
        self.noise_std = torch.as_tensor(kf.measurement.noise_std[kf._src])
        self.FT = torch.as_tensor(kf.F.T.copy())
        self.KT = torch.as_tensor(kf.gains(n_steps).transpose(0, 2, 1).copy())  # (T, n, 2n)
        self.n = kf.n

    def reset(self, p0: torch.Tensor) -> list:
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


def particle_rollout(model: GPDynamicsModel | GPFunctionSamples, policy: torch.nn.Module, task: Task, x0: torch.Tensor,
                     generator: torch.Generator | None = None, *, noise: torch.Tensor | None = None,
                     pms: _ParticleFilter | _ParticleKalman | None = None, pms_noise: torch.Tensor | None = None,
                     dropout_masks: torch.Tensor | None = None,
                     step: ParticleStep | None = None,
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Particles through the model under the policy.

    Args:
        model: The fitted GP model (per-step draws), or function samples of it, one per particle.
        policy: The policy (train mode applies dropout).
        task: Gives the horizon and the cost.
        x0: Initial particles (P, nx).
        generator: Randomness of the GP samples (and PMS measurement noise) when not given.
        noise: Fixed GP noise (T, P, m) (common random numbers).
        pms: The particle velocity filter or Kalman filter (MC-PILCO4PMS).
        pms_noise: Fixed measurement noise (T, P, n_pos).
        dropout_masks: Fixed dropout masks (T, P, n_basis).
        step: The same particle step as one function ``(x, eps, mask) -> (x_next, u, stage cost)``
            (`compiled_particle_step`); full-state rollouts only.

    Returns:
        States (T+1, P, nx), inputs (T, P, nu), per-particle total cost (P,).
    """
    T = task.n_steps
    P = x0.shape[0]
    x = x0
    xs, us = [x0], []
    total = torch.zeros(P, dtype=x0.dtype)
    if step is not None:
        if pms is not None:
            raise ValueError("a fused particle step covers full-state rollouts only (pms is set)")
        for k in range(T):
            eps = noise[k] if noise is not None else torch.randn(P, model.n_outputs, generator=generator, dtype=x.dtype)
            x, u, c = step(x, eps, dropout_masks[k] if dropout_masks is not None else None)
            total = total + c
            xs.append(x)
            us.append(u)
        return torch.stack(xs), torch.stack(us), total
    z = pms.reset(x0[:, pms.pos_idx]) if pms is not None else None
    act = policy.prepared() if hasattr(policy, "prepared") else policy
    for k in range(T):
        if pms is not None:
            e = pms_noise[k] if pms_noise is not None else torch.randn(P, len(pms.pos_idx), generator=generator,
                                                                         dtype=x.dtype)
            x_in, z = pms.step(z, x, e)
        else:
            x_in = x
        mask = dropout_masks[k] if dropout_masks is not None else None
        u = act(x_in, k, dropout_mask=mask)
        total = total + task.cost.at(k).torch(x, u)
        eps = noise[k] if noise is not None else torch.randn(P, model.n_outputs, generator=generator, dtype=x.dtype)
        x = model.sample(x, u, eps)
        xs.append(x)
        us.append(u)
    return torch.stack(xs), torch.stack(us), total


#: ``(x, eps, dropout mask or None) -> (next state, input, stage cost)``
ParticleStep = Callable[[torch.Tensor, torch.Tensor, torch.Tensor | None],
                        tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


def compiled_particle_step(model: GPDynamicsModel | GPFunctionSamples, policy: torch.nn.Module, task: Task, *,
                           pms: _ParticleFilter | _ParticleKalman | None = None) -> tuple[ParticleStep | None, str]:
    """One particle step, policy → stage cost → GP draw, through ``torch.compile`` (inductor).

    Eager PyTorch runs the step as ~65 small operations whose elementwise passes over the
    (outputs, particles, training points) cross-kernel tensors are memory-bound; inductor fuses them
    into a few C++ loops, forward and backward (BENCHMARKS.md). The function refers
    to ``model``, ``policy`` and the task's cost, so a refit model or new policy parameters are seen
    at the next call (guarded recompilation: a new training-set size triggers one recompile with a
    dynamic size, then none).

    Returns:
        ``(step, "")``, or ``(None, why)`` when the step depends on the time index (a tracking policy,
        a time-varying cost) or carries an estimator state (``pms``, MC-PILCO4PMS), which the fused
        step does not take.
    """
    if pms is not None:
        return None, "MC-PILCO4PMS rollouts carry an estimator state"
    if getattr(policy, "tracking", False):
        return None, "the policy tracks a reference (its input depends on the step)"
    cost = task.cost.at(0)
    if task.cost.at(task.n_steps - 1) is not cost:
        return None, "the stage cost depends on the step"
    cost.torch(torch.zeros(1, cost.nx, dtype=torch.float64), torch.zeros(1, cost.nu, dtype=torch.float64))  # its ops

    def step(x: torch.Tensor, eps: torch.Tensor, mask: torch.Tensor | None):
        u = policy(x, 0, dropout_mask=mask)
        return model.sample(x, u, eps), u, cost.torch(x, u)

    # torch's own inductor lowering calls a helper that torch itself deprecates (torch 2.13): not ours
    # to fix, and printed once per compiled step it buries the run's output
    warnings.filterwarnings("ignore", message=r"`torch\._prims_common\.check` is deprecated", category=FutureWarning)
    return torch.compile(step), ""


def _dropout_free_rollout(model, policy, task, x0, noise, pms, pms_noise) -> tuple[torch.Tensor, torch.Tensor]:
    """(states, per-particle cost) of the policy without dropout on fixed random numbers, no gradients.

    The policy's train/eval mode is restored afterwards.
    """
    was_training = policy.training
    policy.eval()
    try:
        with torch.no_grad():
            xs, _, per = particle_rollout(model, policy, task, x0, None, noise=noise, pms=pms, pms_noise=pms_noise)
    finally:
        policy.train(was_training)
    return xs, per
