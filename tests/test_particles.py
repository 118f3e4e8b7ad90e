"""`particle_rollout`'s returned particles satisfy the closed loop they claim, step by step."""

import numpy as np
import pytest
import torch

import plants
from controlkit.controllers.mcpilco import particle_rollout
from controlkit.core import MeasurementModel
from controlkit.data import VelocityTarget
from controlkit.estimators import DifferentiatingFilter
from controlkit.estimators.batched import BatchedDifferentiatingFilter
from controlkit.models import GPConfig, GPDynamicsModel, KernelConfig
from controlkit.policies import RBFPolicy, RBFPolicyConfig
from controlkit.sim import Simulator

torch.set_default_dtype(torch.float64)


@pytest.fixture(scope="module")
def loop():
    p = plants.MCPilcoCartPole()
    rng = np.random.default_rng(0)
    U = rng.uniform(-10, 10, (15, 1))
    X = Simulator.reference(p).simulate(np.zeros(4), U)
    model = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                            GPConfig(kernel=KernelConfig(kind="se+poly"), max_iters=10)).fit(X[:-1], U, X[1:])
    task = plants.mcpilco_cartpole.swing_up_task(duration=0.3)
    policy = RBFPolicy(p.states, 10.0, RBFPolicyConfig(n_basis=4), generator=torch.Generator().manual_seed(0))
    policy.eval()
    g = torch.Generator().manual_seed(1)
    x0 = 0.2 * torch.randn(5, 4, generator=g)
    noise = torch.randn(task.n_steps, 5, 2, generator=g)
    return p, model, task, policy, x0, noise


def test_each_state_is_the_models_draw_from_the_last_under_the_policys_input(loop):
    p, model, task, policy, x0, noise = loop
    with torch.no_grad():
        xs, us, total = particle_rollout(model, policy, task, x0, noise=noise)
        assert xs.shape == (task.n_steps + 1, 5, 4) and us.shape == (task.n_steps, 5, 1) and total.shape == (5,)
        assert torch.equal(xs[0], x0)
        cost = torch.zeros(5)
        for k in range(task.n_steps):
            torch.testing.assert_close(us[k], policy(xs[k], k), rtol=0, atol=0)
            torch.testing.assert_close(xs[k + 1], model.sample(xs[k], us[k], noise[k]), rtol=0, atol=0)
            cost = cost + task.cost.at(k).torch(xs[k], us[k])  # the last state is not charged
        torch.testing.assert_close(total, cost, rtol=1e-14, atol=0)
        # without fixed noise the draws come from the generator, one (P, outputs) block per step in turn
        g = torch.Generator().manual_seed(9)
        drawn = particle_rollout(model, policy, task, x0, torch.Generator().manual_seed(9))[0]
        ref = torch.stack([torch.randn(5, 2, generator=g) for _ in range(task.n_steps)])
        torch.testing.assert_close(drawn, particle_rollout(model, policy, task, x0, noise=ref)[0], rtol=0, atol=0)


def test_dropout_masks_apply_at_their_own_step(loop):
    p, model, task, policy, x0, noise = loop
    T = task.n_steps
    masks = (torch.rand(T, 5, 4, generator=torch.Generator().manual_seed(3)) > 0.5).double() * 2
    with torch.no_grad():
        xs, us, _ = particle_rollout(model, policy, task, x0, noise=noise, dropout_masks=masks)
        for k in range(T):
            torch.testing.assert_close(us[k], policy(xs[k], k, dropout_mask=masks[k]), rtol=0, atol=0)
        assert not torch.allclose(us, particle_rollout(model, policy, task, x0, noise=noise)[1])


def test_the_pms_policy_sees_the_filtered_positions_and_the_model_the_true_state(loop):
    p, model, task, policy, x0, noise = loop
    m = MeasurementModel(p.states, ["p", "theta"], noise_std=0.0)
    pms = BatchedDifferentiatingFilter(DifferentiatingFilter.finite_difference_lowpass(m, 0.05, 5.0, 1), [0, 2], [1, 3],
                                       np.full(2, 0.05))
    pn = torch.randn(task.n_steps, 5, 2, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        xs, us, total = particle_rollout(model, policy, task, x0, noise=noise, pms=pms, pms_noise=pn)
        z = pms.reset(x0[:, pms.pos_idx])
        cost = torch.zeros(5)
        for k in range(task.n_steps):
            seen, z = pms.step(z, xs[k], pn[k])
            torch.testing.assert_close(us[k], policy(seen, k), rtol=0, atol=0)
            torch.testing.assert_close(xs[k + 1], model.sample(xs[k], us[k], noise[k]), rtol=0, atol=0)
            cost = cost + task.cost.at(k).torch(xs[k], us[k])  # the cost is the true state's
        torch.testing.assert_close(total, cost, rtol=1e-14, atol=0)
        assert not torch.allclose(us, particle_rollout(model, policy, task, x0, noise=noise)[1])
