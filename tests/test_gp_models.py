"""GP dynamics models against the textbook equations, gpytorch's own MLL, gradcheck, and data."""


import weakref

import gpytorch
import numpy as np
import pytest
import torch

import plants
from controlkit.core import ConfigError, DiscretizationSpec, NonFiniteError, ShapeError, SolverError
from controlkit.data import DeltaTarget, VelocityTarget
from controlkit.models import (
    CasadiTorch,
    GPConfig,
    GPDynamicsModel,
    KernelConfig,
    PhysicsPrior,
    PolynomialKernel,
    SODConfig,
    rollout_mean,
    rollout_samples,
)
from controlkit.models.casadi_torch import c_compiler
from controlkit.sim import Simulator
from controlkit.testing import DoubleIntegrator

torch.set_default_dtype(torch.float64)


def _di_data(n=15, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 2))
    U = rng.uniform(-1, 1, (n, 1))
    Xn = X + 0.1 * np.column_stack([X[:, 1], U[:, 0]]) + 0.05 * np.sin(3 * X) + 0.01 * rng.standard_normal((n, 2))
    return X, U, Xn


def _np_kernel(model, j, A, B):
    """SE + P(d) written from the formulas with the model's hyperparameters (numpy)."""
    K = np.zeros((A.shape[0], B.shape[0]))
    kern = model.kernel
    parts = kern.kernels if isinstance(kern, gpytorch.kernels.AdditiveKernel) else [kern]
    for k in parts:
        if isinstance(k, gpytorch.kernels.ScaleKernel):
            ell = k.base_kernel.lengthscale.detach().numpy()[j, 0]
            s2 = float(k.outputscale.detach().numpy()[j])
            d2 = (((A[:, None, :] - B[None, :, :]) / ell) ** 2).sum(-1)
            K += s2 * np.exp(-0.5 * d2)
        else:
            W = k.weights.detach().numpy()[j]
            prod = np.ones_like(K)
            for r in range(k.degree):
                prod *= W[r, 0] + (A * W[r, 1:]) @ B.T
            K += prod
    return K


@pytest.mark.parametrize("kind", ["se", "poly", "se+poly"])
def test_posterior_equals_direct_numpy_gp(kind):
    plant = DoubleIntegrator()
    X, U, Xn = _di_data()
    cfg = GPConfig(kernel=KernelConfig(kind=kind), max_iters=30)
    model = GPDynamicsModel(plant.states, 1, DeltaTarget(plant.states), cfg)
    model.fit(X, U, Xn)
    Xs, Us, _ = _di_data(7, seed=1)
    mean, var = model.predict_outputs(torch.tensor(Xs), torch.tensor(Us))
    Z, Zs = np.hstack([X, U]), np.hstack([Xs, Us])
    Y = Xn - X
    for j in range(2):
        mu, sd = Y[:, j].mean(), Y[:, j].std(ddof=1)
        ys = (Y[:, j] - mu) / sd
        s2 = float(model.noise_var[j])
        K = _np_kernel(model, j, Z, Z) + s2 * np.eye(len(Z))
        Ks = _np_kernel(model, j, Zs, Z)
        kss = np.diag(_np_kernel(model, j, Zs, Zs))
        m_np = mu + sd * Ks @ np.linalg.solve(K, ys)
        v_np = sd**2 * (kss - np.einsum("ij,ji->i", Ks, np.linalg.solve(K, Ks.T)))
        np.testing.assert_allclose(mean[:, j].detach().numpy(), m_np, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(var[:, j].detach().numpy(), v_np, rtol=1e-7, atol=1e-10)


def test_marginal_likelihood_equals_gpytorch_exact_mll():
    plant = DoubleIntegrator()
    X, U, Xn = _di_data(20)
    model = GPDynamicsModel(plant.states, 1, DeltaTarget(plant.states), GPConfig(max_iters=20))
    model.fit(X, U, Xn)
    ours = model.marginal_log_likelihood()
    Z = torch.tensor(np.hstack([X, U]))
    c = model.posterior
    for j in range(2):
        y = c.Y[j]
        lik = gpytorch.likelihoods.GaussianLikelihood(noise_constraint=gpytorch.constraints.GreaterThan(1e-12))
        lik.noise = model.noise_var[j].detach()

        class Single(gpytorch.models.ExactGP):
            def __init__(self):
                super().__init__(Z, y, lik)
                self.mean_module = gpytorch.means.ZeroMean()

            def forward(self, x):
                K = model.kernel(x.expand(2, *x.shape), x.expand(2, *x.shape)).to_dense()[j]
                return gpytorch.distributions.MultivariateNormal(self.mean_module(x), K)

        gp = Single()
        gp.train()
        lik.train()
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(lik, gp)
        with gpytorch.settings.fast_computations(False, False, False):
            value = float(mll(gp(Z), y).detach()) * len(y)
        assert ours[j] == pytest.approx(value, rel=1e-9)


def test_polynomial_kernel_is_the_product_of_linear_kernels_and_psd():
    k = PolynomialKernel(3, 4)
    k.weights = torch.rand(3, 5) + 0.1
    A, B = torch.randn(6, 4), torch.randn(5, 4)
    W = k.weights.detach()
    expected = torch.ones(6, 5)
    for r in range(3):
        expected *= W[r, 0] + (A * W[r, 1:]) @ B.T
    torch.testing.assert_close(k.forward(A, B), expected)
    torch.testing.assert_close(k.forward(A, A, diag=True), torch.diagonal(k.forward(A, A)))
    assert torch.linalg.eigvalsh(k.forward(A, A)).min() > -1e-10


def _cartpole_model(kind="se+poly", prior=None, sod=None):
    p = plants.MCPilcoCartPole()
    return GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                           GPConfig(kernel=KernelConfig(kind=kind), max_iters=40, sod=sod), prior=prior)


def _cartpole_data(seed, T=40):
    p = plants.MCPilcoCartPole()
    sim = Simulator.reference(p)
    rng = np.random.default_rng(seed)
    U = rng.uniform(-10, 10, (T, 1))
    X = sim.simulate(rng.normal(0, 0.01, 4), U)
    Y = X + rng.normal(0, 0.01, X.shape)
    return Y[:-1], U, Y[1:], X


def test_gradcheck_particle_prediction_and_samples():
    X, U, Xn, _ = _cartpole_data(0, 25)
    wrong = plants.MCPilcoCartPole(plants.MCPilcoCartPoleParams(pole_mass=0.4))
    for prior in (None, PhysicsPrior(wrong, DiscretizationSpec(dt=0.05, scheme="rk4", substeps=2))):
        model = _cartpole_model(prior=prior).fit(X, U, Xn)
        x = torch.tensor(X[:5] + 0.1, requires_grad=True)
        u = torch.tensor(U[:5] * 0.3, requires_grad=True)
        eps = torch.randn(5, 2)
        assert torch.autograd.gradcheck(lambda a, b: model.predict(a, b), (x, u), eps=1e-6, atol=1e-6)
        assert torch.autograd.gradcheck(lambda a, b: model.sample(a, b, eps), (x, u), eps=1e-6, atol=1e-6)


def test_casadi_torch_bridge_matches_casadi_and_gradcheck():
    plant = plants.Qube()
    F = plant.discretize(0.01, substeps=2)
    bridge = CasadiTorch(F)
    x = torch.randn(7, 4, requires_grad=True)
    u = torch.randn(7, 1, requires_grad=True)
    out = bridge(x, u)
    expected = np.array([np.asarray(F(a, b)).ravel() for a, b in zip(x.detach().numpy(), u.detach().numpy())])
    np.testing.assert_allclose(out.detach().numpy(), expected, rtol=1e-14)
    assert torch.autograd.gradcheck(bridge, (x, u), eps=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="expected"):
        bridge(torch.zeros(3, 4), torch.zeros(2, 1))


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_compiled_casadi_torch_bridge_equals_the_virtual_machine(monkeypatch):
    F = plants.MCPilcoCartPole().discretize(DiscretizationSpec(dt=0.05, scheme="rk4", substeps=1))
    vm, cc = CasadiTorch(F), CasadiTorch(F, compile=True)
    assert cc.compiled and not vm.compiled
    g = torch.Generator().manual_seed(3)
    x = torch.randn(9, 4, generator=g, dtype=torch.float64) * torch.tensor([0.5, 2.0, 3.0, 6.0], dtype=torch.float64)
    u = torch.randn(9, 1, generator=g, dtype=torch.float64) * 5
    w = torch.randn(9, 4, generator=g, dtype=torch.float64)
    outs = []
    for b in (vm, cc):
        xx, uu = x.clone().requires_grad_(), u.clone().requires_grad_()
        y = b(xx, uu)
        (y * w).sum().backward()
        outs.append((y.detach(), xx.grad, uu.grad))
    for a, b in zip(*outs):
        torch.testing.assert_close(b, a, rtol=1e-13, atol=1e-13)
    assert not torch.equal(outs[0][0], x)  # it stepped
    assert torch.autograd.gradcheck(cc, (x[:4].clone().requires_grad_(), u[:4].clone().requires_grad_()),
                                    eps=1e-6, atol=1e-7)
    for b in (vm, cc):  # nothing keeps a call's output alive once it is dropped (no reference cycle)
        y = b(x.clone().requires_grad_(), u)
        alive = weakref.ref(y)
        del y
        assert alive() is None
    monkeypatch.setenv("CC", "/nonexistent/cc-for-test")
    with pytest.raises(RuntimeError, match="needs a C compiler"):
        CasadiTorch(F, compile=True)


def test_fast_cross_kernel_with_a_collapsed_lengthscale_is_exact_and_finite():
    # a lengthscale fitted to ~1e-119 (seen under the physics prior) puts the SE exponent near -1e238;
    # the floored exponent must still give the exact kernel (SE part zero) and zero, finite gradients
    from controlkit.models.gp_cross import FastCross, dense_kernel
    from controlkit.models.kernels import make_kernel

    g = torch.Generator().manual_seed(0)
    Z = torch.randn(2, 30, 3, generator=g, dtype=torch.float64)
    kern = make_kernel(KernelConfig(kind="se+poly"), 3, torch.Size([2])).to(torch.float64)
    se = kern.kernels[0]
    se.base_kernel.lengthscale = torch.tensor([[[0.7, 1.3, 2.0]], [[1e-119, 0.9, 1.1]]], dtype=torch.float64)
    fast = FastCross(kern, Z)
    z = torch.randn(2, 5, 3, generator=g, dtype=torch.float64, requires_grad=True)
    Ks = fast.cross(z)
    with torch.no_grad():
        ref, poly_only = dense_kernel(kern, z, Z), dense_kernel(kern.kernels[1], z, Z)
    torch.testing.assert_close(Ks.detach(), ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(Ks[1].detach(), poly_only[1], rtol=1e-12, atol=0)  # SE part exactly gone
    (gz,) = torch.autograd.grad((Ks[1] ** 2).sum(), z)
    (gp,) = torch.autograd.grad((dense_kernel(kern.kernels[1], z, Z)[1] ** 2).sum(), z)
    assert torch.isfinite(gz).all()
    torch.testing.assert_close(gz, gp, rtol=1e-12, atol=1e-12)
    # lengthscale 1e-30 on inputs of 0.1 with queries 1e-12 from training points: the expansion
    # |a|² + |b|² - 2a·b of 1e57-sized terms cancels to about ±1e41 (exp = inf, seen in a fitted
    # Ball Balancer GP) where the true exponent is -5e35; that output takes the difference form
    Z = 0.1 * torch.randn(2, 30, 3, generator=g, dtype=torch.float64)
    se.base_kernel.lengthscale = torch.tensor([[[0.7, 1.3, 2.0]], [[1e-30, 0.9, 1.1]]], dtype=torch.float64)
    fast = FastCross(kern, Z)
    assert fast.direct == [1]
    z = Z[:, :5].clone()
    z[..., 0] += 1e-12
    z.requires_grad_()
    Ks = fast.cross(z)
    with torch.no_grad():
        poly_only = dense_kernel(kern.kernels[1], z, Z)
        ref0 = dense_kernel(kern, z, Z)[0]
    torch.testing.assert_close(Ks[1].detach(), poly_only[1], rtol=1e-12, atol=0)
    torch.testing.assert_close(Ks[0].detach(), ref0, rtol=1e-12, atol=1e-14)  # the expanded output: as before
    (gz,) = torch.autograd.grad(Ks.sum(), z)
    assert torch.isfinite(gz).all()


def test_sod_drops_duplicates_and_threshold_is_monotone():
    X, U, Xn, _ = _cartpole_data(1, 40)
    Xd, Ud, Xnd = np.vstack([X, X]), np.vstack([U, U]), np.vstack([Xn, Xn])
    m = _cartpole_model(sod=SODConfig(threshold=1.0, mode="relative")).fit(Xd, Ud, Xnd)
    for kept in m._sod_idx:
        rows = {tuple(np.round(np.hstack([Xd[i], Ud[i]]), 12)) for i in kept}
        assert len(rows) == len(kept), "a duplicated point was kept twice"
        assert len(kept) <= 40
    counts = []
    for thr in (0.01, 0.5, 2.0, 50.0):
        mm = _cartpole_model(sod=SODConfig(threshold=thr, mode="relative"))
        mm.kernel = None
        counts.append(mm.fit(X, U, Xn).fit_log["n_kept"])
    assert all(a >= b for a, b in zip(counts[0], counts[1])) and counts[0] != counts[-1]
    huge = _cartpole_model(sod=SODConfig(threshold=1e6, mode="absolute")).fit(X, U, Xn)
    assert huge.fit_log["n_kept"] == [1, 1]


def test_sod_rule_and_inducing_pivots_equal_direct_solves():
    """greedy_subset keeps exactly the points whose latent variance given the kept ones, by a direct
    solve, exceeds the threshold²; pivoted_cholesky_pivots picks each largest Schur-complement diagonal
    of the direct formula; bad arguments raise, naming them."""
    from controlkit.models.gp_approx import pivoted_cholesky_pivots
    from controlkit.models.gp_sod import greedy_subset

    rng = np.random.default_rng(5)
    Z = rng.normal(size=(40, 3))
    K = np.exp(-0.5 * ((Z[:, None] - Z[None]) ** 2).sum(-1) / 0.8**2)
    noise, thr = 0.01, 0.3
    order = rng.permutation(40)
    kept = [order[0]]
    for i in order[1:]:
        S = np.array(kept)
        k = K[S, i]
        if K[i, i] - k @ np.linalg.solve(K[np.ix_(S, S)] + noise * np.eye(len(S)), k) > thr**2:
            kept.append(i)
    got = greedy_subset(K, noise, thr, order)
    assert 3 < len(got) < 40 and got.tolist() == sorted(kept)
    piv: list[int] = []
    for _ in range(20):
        R = K - (K[:, piv] @ np.linalg.solve(K[np.ix_(piv, piv)], K[piv]) if piv else 0)
        d = np.diag(R).copy()
        d[piv] = -np.inf
        piv.append(int(np.argmax(d)))
    assert pivoted_cholesky_pivots(K, 20) == piv
    with pytest.raises(ShapeError, match="square"):
        greedy_subset(K[:5], noise, thr, order)
    with pytest.raises(NonFiniteError, match="K"):
        greedy_subset(np.where(np.eye(40) > 0, np.nan, K), noise, thr, order)
    with pytest.raises(ConfigError, match="noise"):
        greedy_subset(K, -1.0, thr, order)
    with pytest.raises(ConfigError, match="threshold"):
        greedy_subset(K, noise, 0.0, order)
    with pytest.raises(ConfigError, match="permutation"):
        greedy_subset(K, noise, thr, np.zeros(40, dtype=int))
    with pytest.raises(ShapeError, match="square"):
        pivoted_cholesky_pivots(K[:5], 3)
    with pytest.raises(ConfigError, match="m must"):
        pivoted_cholesky_pivots(K, 0)


def test_errors():
    X, U, Xn, _ = _cartpole_data(2, 20)
    m = _cartpole_model()
    with pytest.raises(RuntimeError, match="not fitted"):
        m.predict(torch.zeros(2, 4), torch.zeros(2, 1))
    bad = X.copy()
    bad[3, 2] = np.nan
    with pytest.raises(NonFiniteError, match="row"):
        m.fit(bad, U, Xn)
    with pytest.raises(ValueError, match="too few"):
        m.fit(X[:2], U[:2], Xn[:2])
    with pytest.raises(ShapeError):
        m.fit(X, U[:5], Xn)
    m.fit(X, U, Xn)
    with pytest.raises(ShapeError):
        m.predict(torch.zeros(2, 3), torch.zeros(2, 1))
    # Identical inputs with different targets, zero noise and no jitter: Cholesky must fail loudly.
    p = plants.MCPilcoCartPole()
    cfg = GPConfig(kernel=KernelConfig(kind="se"), train_noise=False, noise_init=1e-9, noise_min=1e-12,
                   max_jitter_tries=0, max_iters=0, standardize=False)
    strict = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05), cfg)
    Xs = np.vstack([X[:5], X[:5]])
    with pytest.raises(SolverError, match="p_dot.*condition number"):
        strict.fit(Xs, np.vstack([U[:5], U[:5]]), np.vstack([Xn[:5], Xn[:5] + 1.0]))


def test_save_load_round_trip(tmp_path):
    X, U, Xn, _ = _cartpole_data(3, 30)
    wrong = plants.MCPilcoCartPole(plants.MCPilcoCartPoleParams(friction=0.3))
    prior = PhysicsPrior(wrong, DiscretizationSpec(dt=0.05, scheme="rk4", substeps=2))
    m = _cartpole_model(prior=prior, sod=SODConfig(threshold=0.3)).fit(X, U, Xn)
    m.save(tmp_path / "gp")
    back = GPDynamicsModel.load(tmp_path / "gp", prior=prior)
    x, u = torch.tensor(X[:8] + 0.05), torch.tensor(U[:8])
    for a, b in zip(m.predict(x, u), back.predict(x, u)):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="prior"):
        GPDynamicsModel.load(tmp_path / "gp")
    assert not list((tmp_path / "gp").glob("*.tmp"))
    with pytest.raises(FileNotFoundError, match="holds no saved GPDynamicsModel"):
        GPDynamicsModel.load(tmp_path)
    (tmp_path / "config.json").write_text("[1]")
    with pytest.raises(ValueError, match="does not hold a saved GPDynamicsModel"):
        GPDynamicsModel.load(tmp_path)
    (tmp_path / "config.json").write_text("{")
    with pytest.raises(ValueError, match="config.json is damaged"):
        GPDynamicsModel.load(tmp_path)


def test_rollouts_shapes_and_determinism():
    X, U, Xn, _ = _cartpole_data(4, 30)
    m = _cartpole_model().fit(X, U, Xn)
    mean = rollout_mean(m, X[0], U[:10], 10)
    assert mean.shape == (11, 4)
    x0 = torch.tensor(np.tile(X[0], (50, 1)))
    a = rollout_samples(m, x0, U[:10], 10, torch.Generator().manual_seed(0))
    b = rollout_samples(m, x0, U[:10], 10, torch.Generator().manual_seed(0))
    assert a.shape == (11, 50, 4)
    torch.testing.assert_close(a, b)
    assert float(a[-1].std(0).max()) > 0


def _accuracy(kind, prior, train_seed=10, test_seed=11):
    p = plants.MCPilcoCartPole()
    sim = Simulator.reference(p)
    rng = np.random.default_rng(train_seed)
    U = rng.uniform(-10, 10, (60, 1))
    Xtrue = sim.simulate(rng.normal(0, 0.01, 4), U)
    Y = Xtrue + rng.normal(0, 0.01, Xtrue.shape)
    model = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                            GPConfig(kernel=KernelConfig(kind=kind)), prior=prior).fit(Y[:-1], U, Y[1:])
    rng = np.random.default_rng(test_seed)
    Ut = rng.uniform(-10, 10, (60, 1))
    Xt = sim.simulate(rng.normal(0, 0.01, 4), Ut)
    Yt = Xt + rng.normal(0, 0.01, Xt.shape)
    mean, _ = model.predict(torch.tensor(Yt[:-1]), torch.tensor(Ut))
    one_step = np.sqrt(np.mean((mean.detach().numpy() - Xt[1:]) ** 2, axis=0))
    roll = rollout_mean(model, Yt[0], Ut[:20], 20).detach().numpy()
    rollout_err = np.sqrt(np.mean((roll - Xt[:21]) ** 2, axis=0))
    return one_step, rollout_err, model.marginal_log_likelihood()


def test_physics_prior_beats_se_and_structured_kernel_fits_better_on_cartpole():
    """3 s of random forces at 0.05 s, noise 0.01. Full table: benchmarks/gp_models.py.

    The prior (a cart-pole with a 20 % lighter pole and doubled friction) must beat the plain SE
    model on held-out one-step velocity error and the 20-step rollout, in the median over seeds.
    SE+P(2) nests SE, so its trained marginal likelihood must be at least SE's; whether it also
    predicts held-out data better depends on coverage (see BENCHMARKS.md), so that is measured
    there, not asserted here.
    """
    wrong = plants.MCPilcoCartPole(plants.MCPilcoCartPoleParams(pole_mass=0.4, friction=0.2))
    prior = PhysicsPrior(wrong, DiscretizationSpec(dt=0.05, scheme="rk4", substeps=4))
    se, phys, mll_gap = [], [], []
    for seed in (10, 30, 50):
        a = _accuracy("se", None, seed, seed + 1)
        b = _accuracy("se", prior, seed, seed + 1)
        c = _accuracy("se+poly", None, seed, seed + 1)
        se.append((a[0][3], a[1][2]))
        phys.append((b[0][3], b[1][2]))
        mll_gap.append(c[2] - a[2])
    assert np.all(np.median(phys, 0) < np.median(se, 0))
    assert np.min(mll_gap) > -1.0  # nats; L-BFGS from a different start may land marginally lower


def test_noise_floor_is_respected_in_target_units():
    X, U, Xn, _ = _cartpole_data(5, 40)
    p = plants.MCPilcoCartPole()
    m = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                        GPConfig(kernel=KernelConfig(kind="se+poly"), noise_floor=0.02, max_iters=50)).fit(X, U, Xn)
    assert min(m.fit_log["noise_std"]) >= 0.02 * (1 - 1e-9)
    with pytest.raises(ValueError, match="noise_floor"):
        GPConfig(noise_floor=-1.0)


def test_sparse_predictor_with_all_points_is_exact_and_float32_is_close_when_well_conditioned():
    plant = DoubleIntegrator()
    X, U, Xn = _di_data(25)
    model = GPDynamicsModel(plant.states, 1, DeltaTarget(plant.states),
                            GPConfig(kernel=KernelConfig(kind="se"), max_iters=20, noise_floor=0.01)).fit(X, U, Xn)
    xq, uq = torch.tensor(X[:7] + 0.05), torch.tensor(U[:7])
    m0, v0 = model.predict_outputs(xq, uq)
    full = model.approximate("sparse", n_inducing=25)
    m1, v1 = full.predict_outputs(xq, uq)
    torch.testing.assert_close(m1, m0, rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(v1, v0, rtol=1e-4, atol=1e-8)
    few = model.approximate("sparse", n_inducing=5)
    assert few._approx["n_inducing"] == 5
    m2, v2 = few.predict_outputs(xq, uq)
    assert torch.all(v2 >= 0) and torch.all(torch.isfinite(m2))
    f32 = model.approximate("float32")
    m3, v3 = f32.predict_outputs(xq, uq)
    assert m3.dtype == torch.float64 and torch.all(v3 >= 0)
    torch.testing.assert_close(m3, m0, rtol=1e-3, atol=1e-4)
    assert model.approximation == "exact" and few.approximation == "sparse"  # the original is untouched
    with pytest.raises(ValueError, match="approximation kind"):
        model.approximate("magic")


def test_fresh_restart_keeps_the_better_start_per_output():
    """A warm start from hyperparameters fitted on other data can stay in a poor basin; with
    ``fresh_restart`` the fit keeps, output by output, the higher marginal likelihood of the warm
    and the fresh start, so it is never below either of them alone."""
    X0, U0, Xn0 = _cartpole_data(3, T=20)[:3]
    X1, U1, Xn1 = (np.vstack(a) for a in zip(_cartpole_data(4, T=40)[:3], _cartpole_data(5, T=40)[:3]))

    def fitted(**cfg):
        m = _cartpole_model("se+poly")
        m.config = GPConfig(kernel=m.config.kernel, **cfg)
        if cfg.get("warm_start", True):
            m.fit(X0, U0, Xn0)
        return m.fit(X1, U1, Xn1)

    warm = fitted(fresh_restart=False).marginal_log_likelihood()
    fresh = fitted(warm_start=False).marginal_log_likelihood()
    both = fitted()
    assert np.all(both.marginal_log_likelihood() >= np.maximum(warm, fresh) - 1e-6)
    assert set(both.fit_log["start"]) <= {"warm", "fresh"}
    for name, mll in (("warm", warm), ("fresh", fresh)):
        picked = [j for j, s in enumerate(both.fit_log["start"]) if s == name]
        np.testing.assert_allclose(both.marginal_log_likelihood()[picked], mll[picked], rtol=1e-8)


def test_velocity_target_round_trip_and_trapezoid_in_numpy_and_torch():
    """assemble(x, targets(x, x⁺)) = x⁺ when x⁺ obeys the trapezoid rule, and the position update is
    q + dt (v + v⁺)/2, written out by hand (interleaved p, ṗ, θ, θ̇ order)."""
    p = plants.MCPilcoCartPole()
    tgt = VelocityTarget(p.states, 0.05)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(7, 4))
    dv = rng.normal(size=(7, 2))
    v_next = x[:, [1, 3]] + dv
    expected = np.column_stack([x[:, 0] + 0.025 * (x[:, 1] + v_next[:, 0]), v_next[:, 0],
                                x[:, 2] + 0.025 * (x[:, 3] + v_next[:, 1]), v_next[:, 1]])
    np.testing.assert_allclose(tgt.assemble(x, dv), expected, rtol=0, atol=1e-14)
    xt = torch.as_tensor(x, dtype=torch.float64)
    np.testing.assert_allclose(tgt.assemble(xt, torch.as_tensor(dv)).numpy(), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(tgt.targets(x, expected), dv, rtol=0, atol=1e-12)


def _posterior_cov_numpy(model, j, za, zb):
    """Latent posterior covariance of output j between feature rows za and zb, target units (numpy)."""
    c = model.posterior
    Z = c.Z[j].numpy()
    Ky = _np_kernel(model, j, Z, Z) + float(c.noise[j]) * np.eye(Z.shape[0])
    cov = _np_kernel(model, j, za, zb) - _np_kernel(model, j, za, Z) @ np.linalg.solve(Ky, _np_kernel(model, j, Z, zb))
    return cov * float(c.sd[j]) ** 2


@pytest.mark.parametrize("kind", ["se", "poly", "se+poly"])
def test_function_samples_have_the_posterior_moments_and_covariance(kind):
    """Whole-function draws: at one input, the predictive mean and variance; between two nearby
    inputs, the posterior correlation (which independent per-step draws do not have: theirs is zero).
    Checked against the GP equations in numpy, with Monte Carlo tolerances; the polynomial prior is
    exact, the SE prior's Fourier features add an error that the conditioning carries into posterior
    variances much smaller than the prior's (0.95-1.10 of the exact variance measured here)."""
    X, U, Xn, _ = _cartpole_data(0, 40)
    model = _cartpole_model(kind).fit(X, U, Xn)
    n = 5000
    paths = model.draw_paths(n, torch.Generator().manual_seed(0), n_features=2048)
    rows = [5, 17, 30]
    xa, ua = torch.as_tensor(X[rows]), torch.as_tensor(U[rows])
    xb, ub = xa + 0.02, ua + 0.2
    fa = torch.stack([paths.predict_outputs(xa[i].expand(n, 4), ua[i].expand(n, 1)) for i in range(3)])
    fb = torch.stack([paths.predict_outputs(xb[i].expand(n, 4), ub[i].expand(n, 1)) for i in range(3)])
    mean, var = model.predict_outputs(xa, ua)  # (3, m)
    assert torch.all((fa.mean(1) - mean).abs() < 5 * (var / n).sqrt())
    tol_var = 0.1 if kind == "poly" else 0.2  # 5 Monte Carlo sd of a variance: 5 √(2/n) = 0.1
    np.testing.assert_allclose((fa.var(1) / var).numpy(), 1.0, atol=tol_var)
    za, zb = model.features(xa, ua).numpy(), model.features(xb, ub).numpy()
    checked = 0
    for j in range(model.m):
        for i in range(3):
            a, b = za[i:i + 1], zb[i:i + 1]
            var_a, var_b = _posterior_cov_numpy(model, j, a, a)[0, 0], _posterior_cov_numpy(model, j, b, b)[0, 0]
            exact = _posterior_cov_numpy(model, j, a, b)[0, 0] / np.sqrt(var_a * var_b)
            emp = float(torch.corrcoef(torch.stack([fa[i, :, j], fb[i, :, j]]))[0, 1])
            if np.isfinite(exact):
                assert abs(emp - exact) < 0.05, (kind, j, i, emp, exact)  # 0.01-0.02 measured
                checked += exact > 0.5
    # correlated inputs, where a per-step draw (correlation 0) fails; the SE+P(2) fit here has a short
    # SE lengthscale and correlations of 0.02-0.03 only
    assert checked >= (0 if kind == "se+poly" else 4)


def test_function_samples_gradients_noise_and_errors():
    X, U, Xn, _ = _cartpole_data(1, 25)
    model = _cartpole_model().fit(X, U, Xn)
    paths = model.draw_paths(3, torch.Generator().manual_seed(1), n_features=16)
    x = torch.as_tensor(X[:3]).clone().requires_grad_()
    u = torch.as_tensor(U[:3]).clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: paths.predict_outputs(a, b), (x, u), eps=1e-4, atol=1e-6)
    # without the model's noise, eps is ignored: a particle follows its function exactly
    eps = torch.randn(3, 2, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(paths.sample(x, u, eps), paths.sample(x, u, torch.zeros(3, 2)))
    same = model.draw_paths(3, torch.Generator().manual_seed(1), n_features=16)
    torch.testing.assert_close(same.predict_outputs(x, u), paths.predict_outputs(x, u), rtol=0, atol=0)
    noisy = _cartpole_model()
    noisy.config = GPConfig(kernel=noisy.config.kernel, max_iters=40, include_noise=True)
    noisy.fit(X, U, Xn)
    p = noisy.draw_paths(3, torch.Generator().manual_seed(1), n_features=16)
    step = p.sample(x, u, eps) - p.sample(x, u, torch.zeros(3, 2))
    noise_sd = noisy.posterior.noise.sqrt() * noisy.posterior.sd
    torch.testing.assert_close(step[:, [1, 3]], noise_sd * eps)
    with pytest.raises(ShapeError, match="one row per function sample"):
        paths.predict_outputs(x[:2], u[:2])
    with pytest.raises(ShapeError, match="eps"):
        paths.sample(x, u, torch.zeros(3, 3))
    with pytest.raises(ValueError, match="exact predictor"):
        model.approximate("float32").draw_paths(3)
    with pytest.raises(ValueError, match="n_features"):
        model.draw_paths(3, n_features=0)


# ---------------------------------------------------------------------------- mirror symmetry (odd GPs)
@pytest.mark.parametrize("plant", [plants.MCPilcoCartPole(), plants.Qube(), plants.QuanserCartPole(),
                                   plants.BallBalancer()], ids=lambda p: type(p).__name__)
def test_the_plants_are_mirror_symmetric(plant):
    """The assumption of ``symmetry="odd"``: the discrete map is odd, F(-x, -u) = -F(x, u)."""
    F = plant.discretize(0.02, substeps=4)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.normal(size=plant.nx), rng.normal(size=plant.nu)
        a, b = np.asarray(F(x, u)).ravel(), np.asarray(F(-x, -u)).ravel()
        np.testing.assert_allclose(b, -a, rtol=0, atol=1e-12 * (1 + np.abs(a).max()))


def _odd_np_kernel(model, j, A, B):
    flip = np.asarray(model.features.reflection())
    return 0.5 * (_np_kernel(model, j, A, B) - _np_kernel(model, j, A, B * flip))


@pytest.mark.parametrize("kind", ["se", "poly", "se+poly"])
def test_odd_gp_posterior_equals_direct_numpy_gp_and_is_odd(kind):
    """The odd GP against the GP equations in numpy with the kernel ½[k(z, z') - k(z, Rz')] and
    uncentred, RMS-scaled targets; its mean is odd, its variance even, both zero at the mirror-
    invariant input (cart at 0, pole upright at rest, no force)."""
    X, U, Xn, _ = _cartpole_data(0, 40)
    p = plants.MCPilcoCartPole()
    model = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                            GPConfig(kernel=KernelConfig(kind=kind), max_iters=40, symmetry="odd")).fit(X, U, Xn)
    assert model.features.reflection() == [-1.0, -1.0, -1.0, 1.0, -1.0, -1.0]  # p, ṗ, θ̇, cos θ, sin θ, u
    rng = np.random.default_rng(3)
    xq, uq = X[:9] + rng.normal(0, 0.1, (9, 4)), U[:9] * 0.5
    mean, var = model.predict_outputs(torch.tensor(xq), torch.tensor(uq))
    Z, Zq = model.features(X, U), model.features(xq, uq)
    Y = model.target.targets(X, Xn)
    for j in range(2):
        sd = np.sqrt(np.mean(Y[:, j] ** 2))
        assert float(model.posterior.mu[j]) == 0.0 and float(model.posterior.sd[j]) == pytest.approx(sd, rel=1e-12)
        K = _odd_np_kernel(model, j, Z, Z) + float(model.noise_var[j]) * np.eye(len(Z))
        Ks = _odd_np_kernel(model, j, Zq, Z)
        kss = np.diag(_odd_np_kernel(model, j, Zq, Zq))
        m_np = sd * Ks @ np.linalg.solve(K, Y[:, j] / sd)
        v_np = sd**2 * (kss - np.einsum("ij,ji->i", Ks, np.linalg.solve(K, Ks.T)))
        np.testing.assert_allclose(mean[:, j].numpy(), m_np, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(var[:, j].numpy(), v_np, rtol=1e-7, atol=1e-10)
    m2, v2 = model.predict_outputs(-torch.tensor(xq), -torch.tensor(uq))
    torch.testing.assert_close(m2, -mean, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(v2, var, rtol=1e-12, atol=1e-12)
    m0, v0 = model.predict_outputs(torch.tensor([[0.0, 0.0, np.pi, 0.0]]), torch.zeros(1, 1))
    assert float(m0.abs().max()) < 1e-10 and float(v0.max()) < 1e-10
    # the plain GP on the same data is not odd, and not zero upright at rest
    plain = _cartpole_model(kind).fit(X, U, Xn)
    assert float(plain.predict_outputs(torch.tensor([[0.0, 0.0, np.pi, 0.0]]), torch.zeros(1, 1))[0].abs().max()) > 1e-3


def test_odd_gp_predicts_held_out_cartpole_data_better():
    """3 s of random forces (60 points): the odd SE+P(2) GP's held-out one-step velocity errors are
    lower than the plain one's in the median over four seeds (measured: 7 of the 8 seed-by-output
    errors drop, one of them from 0.51 to 0.077 rad/s)."""
    p = plants.MCPilcoCartPole()
    sim = Simulator.reference(p)

    def data(seed):
        rng = np.random.default_rng(seed)
        U = rng.uniform(-10, 10, (60, 1))
        X = sim.simulate(rng.normal(0, 0.01, 4), U)
        return X + rng.normal(0, 0.01, X.shape), U, X

    errs = {"none": [], "odd": []}
    for seed in (10, 30, 50, 70):
        Y, U, _ = data(seed)
        Yt, Ut, Xt = data(seed + 1)
        for sym in errs:
            m = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05), GPConfig(symmetry=sym))
            m.fit(Y[:-1], U, Y[1:])
            mean, _ = m.predict(torch.tensor(Yt[:-1]), torch.tensor(Ut))
            errs[sym].append(np.sqrt(np.mean((mean.numpy() - Xt[1:]) ** 2, axis=0))[[1, 3]])
    assert np.all(np.median(errs["odd"], 0) < np.median(errs["none"], 0))


def test_odd_gp_function_samples_save_load_and_approximations(tmp_path):
    """Whole-function draws of the odd GP are odd functions with the predictive mean; the model
    survives save/load; the sparse predictor on every point equals the exact one, and float32 is close."""
    X, U, Xn, _ = _cartpole_data(2, 30)
    p = plants.MCPilcoCartPole()
    model = GPDynamicsModel(p.states, 1, VelocityTarget(p.states, 0.05),
                            GPConfig(max_iters=30, symmetry="odd")).fit(X, U, Xn)
    n = 4000
    paths = model.draw_paths(n, torch.Generator().manual_seed(1), n_features=1024)
    x, u = torch.tensor(X[4] + 0.05).expand(n, 4), torch.tensor(U[4] * 0.5).expand(n, 1)
    f, f_mirror = paths.predict_outputs(x, u), paths.predict_outputs(-x, -u)
    torch.testing.assert_close(f_mirror, -f, rtol=1e-10, atol=1e-12)  # each drawn function is odd
    mean, var = model.predict_outputs(x[:1], u[:1])
    assert torch.all((f.mean(0) - mean[0]).abs() < 5 * (var[0] / n).sqrt())
    model.save(tmp_path / "gp")
    back = GPDynamicsModel.load(tmp_path / "gp")
    assert back.config.symmetry == "odd"
    xq, uq = torch.tensor(X[:6] - 0.03), torch.tensor(U[:6])
    for a, b in zip(model.predict(xq, uq), back.predict(xq, uq), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-14)
    # the sparse predictor's check needs a well-conditioned kernel matrix (as in the plain GP's test)
    di = DoubleIntegrator()
    Xd, Ud, Xdn = _di_data(25)
    model = GPDynamicsModel(di.states, 1, DeltaTarget(di.states), GPConfig(
        kernel=KernelConfig(kind="se"), max_iters=20, noise_floor=0.01, symmetry="odd")).fit(Xd, Ud, Xdn)
    xq, uq = torch.tensor(Xd[:7] + 0.05), torch.tensor(Ud[:7])
    m0, v0 = model.predict_outputs(xq, uq)
    m1, v1 = model.approximate("sparse", n_inducing=25).predict_outputs(xq, uq)
    # equal up to the sparse predictor's 1e-8 relative jitter on K_mm, amplified by its condition
    # number (the odd part of the kernel has smaller eigenvalues): 2.9e-8 measured here
    torch.testing.assert_close(m1, m0, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(v1, v0, rtol=1e-4, atol=1e-8)
    m3, _ = model.approximate("float32").predict_outputs(xq, uq)
    torch.testing.assert_close(m3, m0, rtol=1e-3, atol=1e-4)
    with pytest.raises(ValueError, match="symmetry"):
        GPConfig(symmetry="even")


def test_velocity_target_with_delta_states_learns_the_ball_balancers_plate_angles_as_changes():
    """Ball Balancer: 4 position/velocity pairs integrated by the trapezoid rule, the 2 plate angles (no
    velocity) as Δx outputs; written out by hand, in numpy and torch, and round-tripped through its config."""
    from controlkit.data.features import make_target

    p = plants.make_plant("ball-balancer")
    names = list(p.states.names)
    with pytest.raises(ConfigError, match="plate_a"):
        VelocityTarget(p.states, 0.02)  # the plate angles are neither
    with pytest.raises(ConfigError, match="velocity pair"):
        VelocityTarget(p.states, 0.02, delta=("plate_a", "plate_b", "x"))
    with pytest.raises(ConfigError, match="does not have"):
        VelocityTarget(p.states, 0.02, delta=("plate_c",))
    tgt = VelocityTarget(p.states, 0.02, delta=("plate_a", "plate_b"))
    assert tgt.n_outputs == 6 and [names[i] for i in tgt.vel_idx][-2:] == ["plate_a", "plate_b"]
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(9, 10)), rng.normal(size=(9, 6))
    expected = x.copy()
    for j, (q, v) in enumerate(zip(tgt.pos_idx, tgt.vel_idx[:4])):
        expected[:, v] = x[:, v] + y[:, j]
        expected[:, q] = x[:, q] + 0.01 * (x[:, v] + expected[:, v])
    expected[:, 8] = x[:, 8] + y[:, 4]
    expected[:, 9] = x[:, 9] + y[:, 5]
    np.testing.assert_allclose(tgt.assemble(x, y), expected, rtol=0, atol=1e-14)
    np.testing.assert_allclose(tgt.assemble(torch.as_tensor(x), torch.as_tensor(y)).numpy(), expected, atol=1e-14)
    np.testing.assert_allclose(tgt.targets(x, expected), y, atol=1e-12)
    var = rng.uniform(size=(9, 6))
    v = tgt.assemble_var(var)
    np.testing.assert_allclose(v[:, [8, 9]], var[:, 4:])
    np.testing.assert_allclose(v[:, tgt.pos_idx], 1e-4 * var[:, :4])
    again = make_target(tgt.to_config(), p.states)
    assert again.vel_idx == tgt.vel_idx and again.delta == tgt.delta


def test_given_subsets_are_the_points_the_gps_train_on_and_bad_ones_are_named():
    """fit(subsets=...) trains and predicts from exactly the given points: the SOD rule's own
    choice given back reproduces the SOD fit bit for bit; targets outside a subset change nothing
    (unstandardised, so that they do not enter the scaling either), one inside it does; the SOD
    rule is not applied on top."""
    X, U, Xn, _ = _cartpole_data(3, 40)
    xq, uq = torch.as_tensor(X[:7] + 0.05), torch.as_tensor(U[:7])
    sod = _cartpole_model(sod=SODConfig(threshold=10.0)).fit(X, U, Xn)
    assert min(sod.fit_log["n_kept"]) < 40
    again = _cartpole_model().fit(X, U, Xn, subsets=[i[::-1] for i in sod._sod_idx])
    assert again.fit_log["n_kept"] == sod.fit_log["n_kept"]
    for a, b in zip(again.predict_outputs(xq, uq), sod.predict_outputs(xq, uq)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)

    def raw(Xn_):
        m = GPDynamicsModel(plants.MCPilcoCartPole().states, 1, VelocityTarget(plants.MCPilcoCartPole().states, 0.05),
                            GPConfig(kernel=KernelConfig(kind="se+poly"), max_iters=40, standardize=False,
                                     sod=SODConfig(threshold=50.0)))
        return m.fit(X, U, Xn_, subsets=[idx[:10], idx])

    idx = np.random.default_rng(0).choice(40, 23, replace=False)
    base = raw(Xn)
    assert base.fit_log["n_kept"] == [10, 23]
    assert [list(i) for i in base._sod_idx] == [sorted(idx[:10]), sorted(idx)]
    outside, inside = np.setdiff1d(np.arange(40), idx)[0], idx[0]
    for row, same in ((outside, True), (inside, False)):
        Xn2 = Xn.copy()
        Xn2[row, [1, 3]] += 0.3
        for a, b in zip(raw(Xn2).predict_outputs(xq, uq), base.predict_outputs(xq, uq)):
            assert torch.equal(a, b) is same or (not same and not torch.allclose(a, b))
    m = _cartpole_model()
    for bad, msg in (([idx], "one index array per output"), ([idx, []], "'theta_dot' must be a non-empty"),
                     ([idx, idx + 0.5], "'theta_dot' must be a non-empty"), ([idx, [0, 40]], r"in 0\.\.39"),
                     ([[-1, 2], idx], "'p_dot' must hold indices"), ([idx, [3, 5, 3]], "repeats index 3"),
                     ("ab", "one index array per output")):
        with pytest.raises(ConfigError, match=msg):
            m.fit(X, U, Xn, subsets=bad)
