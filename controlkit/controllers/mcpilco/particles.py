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

import torch

from ...core.task import Task
from ...estimators.batched import BatchedDifferentiatingFilter, BatchedKinematicKalman
from ...models.casadi_torch import eager_under_compile
from ...models.gp import GPDynamicsModel, GPFunctionSamples

__all__ = ["ParticleEstimator", "compiled_particle_step", "dropout_free_rollout", "particle_rollout"]

#: The online estimator copied into every particle (MC-PILCO4PMS), `controlkit.estimators.batched`.
ParticleEstimator = BatchedDifferentiatingFilter | BatchedKinematicKalman



def particle_rollout(model: GPDynamicsModel | GPFunctionSamples, policy: torch.nn.Module, task: Task, x0: torch.Tensor,
                     generator: torch.Generator | None = None, *, noise: torch.Tensor | None = None,
                     pms: ParticleEstimator | None = None, pms_noise: torch.Tensor | None = None,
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
                           pms: ParticleEstimator | None = None) -> tuple[ParticleStep | None, str]:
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
    eager_under_compile()  # a physics prior's CasADi call runs between the compiled parts
    return torch.compile(step), ""


def dropout_free_rollout(model, policy, task, x0, noise, pms, pms_noise) -> tuple[torch.Tensor, torch.Tensor]:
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
