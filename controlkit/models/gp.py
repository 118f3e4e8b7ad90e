"""GP dynamics: features × target × kernel, one exact GP per output, batched over outputs.

``GPDynamicsModel`` composes the three independent choices of MC-PILCO's model classes: input
features (angles → sin, cos), the target structure (speed-integration, Δx, x⁺) and the kernel
(SE, P(d), SE+P(d)); optionally a CasADi plant as physics-informed prior mean, and subset-of-data
(SOD) selection.

Training maximises the exact marginal likelihood of every output's GP (one gpytorch batch element
per output; different SOD subsets are handled with exact masking). After ``fit`` the training-side
factors (Cholesky, α = K⁻¹y, K⁻¹) are computed once; `predict` and `sample` only evaluate cross
kernels and matrix products, differentiably in the inputs.

Beside it: the settings (`gp_config`), the hot path's frozen cross-kernel (`gp_cross`), the SOD rule
(`gp_sod`), the approximate predictors (`gp_approx`), pathwise function samples (`gp_paths`) and the
physics prior (`gp_prior`).

References:
    Amadio, Dalla Libera, Antonello, Nikovski, Carli, Romeres, "Model-based policy search using
    Monte Carlo gradient estimation with real systems application", IEEE T-RO 38(6), 2022.
    Rasmussen and Williams, "Gaussian Processes for Machine Learning", MIT Press 2006, ch. 2, 5.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import gpytorch
import numpy as np
import torch
from gpytorch.constraints import GreaterThan
from numpy.typing import ArrayLike, NDArray

from ..core.errors import NonFiniteError, ShapeError, SolverError, as_array
from ..core.io import atomic_write, atomic_write_text, read_saved_config, save_npz
from ..core.signals import SignalSpec, signals_from_json, signals_to_json
from ..data.features import AngleFeatures, Target, make_target
from .gp_approx import build_approximation, predict_approx
from .gp_config import GPConfig, SODConfig
from .gp_cross import FastCross, QuadForm
from .gp_paths import GPFunctionSamples
from .gp_posterior import GPPosterior, symmetric_kernel
from .gp_prior import PhysicsPrior
from .gp_sod import check_subsets, greedy_subset
from .kernels import PolynomialKernel, make_kernel

__all__ = ["GPConfig", "GPDynamicsModel", "GPFunctionSamples", "PhysicsPrior", "SODConfig"]

log = logging.getLogger(__name__)


class GPDynamicsModel:
    """Independent exact GPs per output on angle features, with a chosen target structure.

    Args:
        states: The plant's state signals (angles and velocity pairs are read from them).
        nu: Number of inputs.
        target: What is learned (`VelocityTarget`, `DeltaTarget`, `NextStateTarget`).
        config: `GPConfig`.
        prior: Optional `PhysicsPrior` (the GP then learns the residual).
        drop_inputs: States left out of the GP inputs (see `AngleFeatures`).
    """

    def __init__(self, states: SignalSpec, nu: int, target: Target, config: GPConfig | None = None, *,
                 prior: PhysicsPrior | None = None, drop_inputs: tuple[str, ...] = ()) -> None:
        self.states, self.nu, self.target = states, int(nu), target
        self.nx = len(states)
        self.config = config or GPConfig()
        self.prior = prior
        if prior is not None and (prior.plant.nx != self.nx or prior.plant.nu != self.nu):
            raise ShapeError(f"prior plant has nx={prior.plant.nx}, nu={prior.plant.nu}; "
                             f"model has {self.nx}, {self.nu}")
        self.features = AngleFeatures(states, nu, drop=tuple(drop_inputs))
        self.dim = self.features.dim
        self._flip = (torch.tensor(self.features.reflection(), dtype=torch.float64)
                      if self.config.symmetry == "odd" else None)
        self.m = target.n_outputs
        vel = getattr(target, "vel_idx", list(range(self.nx)))
        self.output_names = tuple(states.names[i] for i in vel)
        self.kernel: gpytorch.kernels.Kernel | None = None
        self.raw_noise: torch.nn.Parameter | None = None
        self._noise_constraint = GreaterThan(self.config.noise_min**2)
        self._floor = torch.zeros(self.m, dtype=torch.float64)
        self.fit_log: dict[str, Any] = {}
        self._posterior: GPPosterior | None = None
        self._approx: dict[str, Any] | None = None
        self._data: dict[str, NDArray[np.float64]] | None = None

    # ------------------------------------------------------------------ parameters
    @property
    def n_outputs(self) -> int:
        """Number of GPs."""
        return self.m

    @property
    def noise_var(self) -> torch.Tensor:
        """Noise variance per output (m,), standardised units (the floor included)."""
        return self._noise_constraint.transform(self.raw_noise) + self._floor

    def _set_floor(self, sd: torch.Tensor) -> None:
        floor = self.config.noise_floor
        self._floor = (floor / sd) ** 2 if floor is not None else torch.zeros(self.m, dtype=torch.float64)

    def parameters(self) -> list[torch.nn.Parameter]:
        """Trainable hyperparameters."""
        ps = [p for p in self.kernel.parameters() if p.requires_grad]
        if self.config.train_noise:
            ps.append(self.raw_noise)
        return ps

    def _init_params(self, Z: torch.Tensor) -> None:
        b = torch.Size([self.m])
        self.kernel = make_kernel(self.config.kernel, self.dim, b).to(torch.float64)
        std = Z.std(0).clamp_min(1e-3)
        ms = (Z**2).mean(0).clamp_min(1e-6)
        for k in (self.kernel.kernels if isinstance(self.kernel, gpytorch.kernels.AdditiveKernel) else [self.kernel]):
            if isinstance(k, gpytorch.kernels.ScaleKernel):
                k.base_kernel.lengthscale = std.expand(self.m, 1, self.dim).clone()
            elif isinstance(k, PolynomialKernel):
                w = torch.empty(self.m, k.degree, 1 + self.dim, dtype=torch.float64)
                w[..., 0] = 0.5
                w[..., 1:] = 0.5 / (self.dim * ms)
                k.weights = w
        noise0 = torch.full((self.m,), self.config.noise_init**2, dtype=torch.float64)
        self.raw_noise = torch.nn.Parameter(self._noise_constraint.inverse_transform(noise0))
        self._flags = {id(p): p.requires_grad for p in self.kernel.parameters()}

    def _set_trainable(self, on: bool) -> None:
        for p in self.kernel.parameters():
            p.requires_grad_(on and self._flags[id(p)])
        self.raw_noise.requires_grad_(on and self.config.train_noise)

    # ------------------------------------------------------------------ data checks
    def _check_data(self, X, U, X_next) -> tuple[NDArray, NDArray, NDArray]:
        X = as_array("X", X, (None, self.nx), finite=False)
        U = as_array("U", U, (X.shape[0], self.nu), finite=False)
        X_next = as_array("X_next", X_next, (X.shape[0], self.nx), finite=False)
        for n, a in (("X", X), ("U", U), ("X_next", X_next)):
            bad = ~np.all(np.isfinite(a), axis=1)
            if bad.any():
                raise NonFiniteError(f"training data {n} has {int(bad.sum())} rows with NaN/inf "
                                     f"(first row {int(np.argmax(bad))}); remove or repair them before fit()")
        if X.shape[0] < self.config.min_points:
            raise ValueError(f"too few training points: {X.shape[0]}, need at least {self.config.min_points}")
        return X, U, X_next

    def _prior_targets(self, X: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        return self.target.targets(X, self.prior(X, U))

    # ------------------------------------------------------------------ fit
    def fit(self, X: ArrayLike, U: ArrayLike, X_next: ArrayLike, *,
            generator: torch.Generator | None = None, warm_start: bool = False,
            subsets: Sequence[ArrayLike] | None = None) -> GPDynamicsModel:
        """Train every output's GP on transitions X (N, nx), U (N, nu) -> X_next (N, nx).

        Args:
            X: States.
            U: Inputs.
            X_next: Next states.
            generator: Randomness for SOD permutation.
            warm_start: Accepted for the `DynamicsModel` contract; a refit always tries both the
                previous hyperparameters and a fresh start and keeps the better one.
            subsets: The points each output's GP is trained on and predicts from, one index array
                per output (in the order of ``output_names``), given instead of chosen by the SOD
                rule (``config.sod`` is then not applied): another implementation's subset, say.

        Returns:
            self, with ``fit_log`` (losses, kept points per GP, time) and prediction caches.

        Raises:
            ShapeError / NonFiniteError / ValueError: bad data.
            SolverError: a Cholesky factorisation failed even with jitter.
        """
        t0 = time.perf_counter()
        X, U, X_next = self._check_data(X, U, X_next)
        if subsets is not None:
            subsets = check_subsets(subsets, self.output_names, X.shape[0])
        Xt, Ut, Xnt = (torch.as_tensor(a) for a in (X, U, X_next))
        Z = self.features(Xt, Ut)
        Y = self.target.targets(Xt, Xnt)
        if self.prior is not None:
            with torch.no_grad():
                Y = Y - self._prior_targets(Xt, Ut)
        if self.config.standardize:
            if self._flip is None:
                mu, sd = Y.mean(0), Y.std(0)
            else:  # an odd function has no offset: scale only
                mu, sd = torch.zeros(self.m, dtype=Y.dtype), Y.square().mean(0).sqrt()
            sd = torch.where(sd > 1e-12, sd, torch.ones_like(sd))
        else:
            mu, sd = torch.zeros(self.m, dtype=Y.dtype), torch.ones(self.m, dtype=Y.dtype)
        Ys = (Y - mu) / sd
        self._set_floor(sd)
        warm = self.kernel is not None and self.config.warm_start
        if not warm:
            self._init_params(Z)
        self._set_trainable(True)
        N = Z.shape[0]
        if subsets is not None:
            idx = subsets
        elif self.config.sod is not None:
            idx = self._select_sod(Z, Ys, sd, generator)
        else:
            idx = [np.arange(N)] * self.m
        Zb, Yb, mask = self._pad(Z, Ys, idx)
        losses = self._optimize(Zb, Yb, mask)
        start = ["warm" if warm else "init"] * self.m
        if warm and self.config.fresh_restart:
            losses, start = self._fresh_restart(Z, Zb, Yb, mask, losses)
        self._set_trainable(False)
        self._build_posterior(Zb, Yb, mask, mu, sd)
        self._data = {"X": X, "U": U, "X_next": X_next}
        self._sod_idx = idx
        self.fit_log = {"n_points": N, "n_kept": [len(i) for i in idx], "losses": losses,
                        "seconds": time.perf_counter() - t0, "iterations": len(losses), "start": start,
                        "noise_std": (self.noise_var.sqrt() * sd).tolist()}
        log.info("GP fit: N=%d, kept %s, loss %.4g -> %.4g in %.2fs", N, self.fit_log["n_kept"],
                 losses[0] if losses else float("nan"), losses[-1] if losses else float("nan"), self.fit_log["seconds"])
        return self

    def _pad(self, Z, Ys, idx):
        n = max(len(i) for i in idx)
        Zb = torch.empty(self.m, n, self.dim, dtype=Z.dtype)
        Yb = torch.zeros(self.m, n, dtype=Z.dtype)
        mask = torch.zeros(self.m, n, dtype=torch.bool)
        for j, ij in enumerate(idx):
            ij = torch.as_tensor(ij)
            Zb[j, : len(ij)] = Z[ij]
            Zb[j, len(ij):] = Z[ij[0]]
            Yb[j, : len(ij)] = Ys[ij, j]
            mask[j, : len(ij)] = True
        return Zb, Yb, mask

    def _k(self, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
        """Dense kernel matrix of the model's GPs (the odd part with ``symmetry="odd"``)."""
        return symmetric_kernel(self.kernel, self._flip, x1, x2)

    def _kmat(self, Zb: torch.Tensor, mask: torch.Tensor, jitter: float = 0.0) -> torch.Tensor:
        K = self._k(Zb, Zb)
        mm = (mask.unsqueeze(-1) & mask.unsqueeze(-2)).to(K.dtype)
        noise = self.noise_var.unsqueeze(-1) * mask + (~mask).to(K.dtype)
        if jitter:
            noise = noise + jitter * K.diagonal(dim1=-2, dim2=-1).mean(-1, keepdim=True) * mask
        return K * mm + torch.diag_embed(noise)

    def _chol(self, Zb, mask) -> torch.Tensor:
        jit = 0.0
        for attempt in range(self.config.max_jitter_tries + 1):
            K = self._kmat(Zb, mask, jit)
            L, info = torch.linalg.cholesky_ex(K)
            if not torch.any(info):
                if attempt:
                    log.warning("GP Cholesky needed jitter %.1e (relative)", jit)
                return L
            jit = self.config.jitter if jit == 0.0 else jit * 10
        bad = int(torch.nonzero(info)[0])
        Kb = K[bad].detach().numpy()
        cond = np.linalg.cond(Kb) if np.all(np.isfinite(Kb)) else float("inf")
        raise SolverError(f"Cholesky failed for the GP of output {self.output_names[bad]!r} even with relative "
                          f"jitter {jit / 10:.1e}; condition number {cond:.3g}. Check for duplicated inputs "
                          "with different targets, or raise noise_min")

    def _mll(self, Zb, Yb, mask) -> torch.Tensor:
        """Log marginal likelihood of each output's GP (m,)."""
        L = self._chol(Zb, mask)
        alpha = torch.cholesky_solve(Yb.unsqueeze(-1), L).squeeze(-1)
        n = mask.sum(-1).to(Yb.dtype)
        logdet = 2 * torch.log(torch.diagonal(L, dim1=-2, dim2=-1)).sum(-1)  # padded diagonal is 1
        return -0.5 * (Yb * alpha).sum(-1) - 0.5 * logdet - 0.5 * n * math.log(2 * math.pi)

    def _neg_mll(self, Zb, Yb, mask) -> torch.Tensor:
        return -(self._mll(Zb, Yb, mask) / mask.sum(-1).to(Yb.dtype)).sum()

    def _fresh_restart(self, Z, Zb, Yb, mask, losses) -> tuple[list[float], list[str]]:
        """Refit from the initial hyperparameters; keep per output the start with the higher MLL."""
        with torch.no_grad():
            mll_warm = self._mll(Zb, Yb, mask)
        warm_state = {k: v.detach().clone() for k, v in self.kernel.state_dict().items()}
        warm_noise = self.raw_noise.detach().clone()
        self._init_params(Z)
        self._set_trainable(True)
        try:
            losses = losses + self._optimize(Zb, Yb, mask)
            with torch.no_grad():
                mll_fresh = self._mll(Zb, Yb, mask)
        except SolverError:
            mll_fresh = torch.full_like(mll_warm, -math.inf)
        keep_warm = ~(mll_fresh > mll_warm)  # also where the fresh fit is NaN
        with torch.no_grad():
            state = self.kernel.state_dict()
            for k, v in state.items():
                if v.ndim and v.shape[0] == self.m:
                    v[keep_warm] = warm_state[k][keep_warm]
            self.raw_noise[keep_warm] = warm_noise[keep_warm]
        return losses, ["warm" if w else "fresh" for w in keep_warm.tolist()]

    def marginal_log_likelihood(self) -> NDArray[np.float64]:
        """Exact log marginal likelihood of each output's GP on its (SOD) training set (m,)."""
        c = self._check_fitted()
        with torch.no_grad():
            return self._mll(c.Z, c.Y, c.mask).numpy()

    def _snapshot(self) -> list[torch.Tensor]:
        return [p.detach().clone() for p in self.parameters()]

    def _restore(self, snap: list[torch.Tensor]) -> None:
        with torch.no_grad():
            for p, v in zip(self.parameters(), snap):
                p.copy_(v)

    def _optimize(self, Zb, Yb, mask) -> list[float]:
        params = self.parameters()
        losses: list[float] = []
        if not params or self.config.max_iters == 0:
            return losses
        best = [math.inf, self._snapshot()]

        def evaluate() -> torch.Tensor:
            loss = self._neg_mll(Zb, Yb, mask)
            if not torch.isfinite(loss):
                raise SolverError("non-finite marginal likelihood")
            value = float(loss.detach())
            losses.append(value)
            if value < best[0]:
                best[0], best[1] = value, self._snapshot()
            return loss

        def adam(n: int) -> None:
            opt = torch.optim.Adam(params, lr=self.config.lr if self.config.optimizer == "adam" else 0.01)
            for _ in range(n):
                opt.zero_grad()
                evaluate().backward()
                opt.step()

        try:
            if self.config.optimizer == "adam":
                adam(self.config.max_iters)
            else:
                opt = torch.optim.LBFGS(params, lr=self.config.lr, max_iter=self.config.max_iters,
                                        line_search_fn="strong_wolfe", tolerance_grad=1e-7, tolerance_change=1e-10,
                                        history_size=20)

                def closure():
                    opt.zero_grad()
                    loss = evaluate()
                    loss.backward()
                    return loss

                opt.step(closure)
        except SolverError as exc:
            # A line search (or a large Adam step) reached hyperparameters where K is numerically
            # singular: go back to the best point seen, and finish the budget with small Adam steps.
            log.warning("GP optimisation hit a singular kernel matrix (%s); restoring the best point "
                        "(loss %.4g) and continuing with Adam", exc, best[0])
            self._restore(best[1])
            remaining = max(0, self.config.max_iters - len(losses))
            try:
                adam(min(remaining, 200))
            except SolverError:
                pass
        self._restore(best[1])
        return losses

    def _build_posterior(self, Zb, Yb, mask, mu, sd) -> None:
        with torch.no_grad():
            L = self._chol(Zb, mask)
            alpha = torch.cholesky_solve(Yb.unsqueeze(-1), L).squeeze(-1) * mask
            Kinv = torch.cholesky_inverse(L) * (mask.unsqueeze(-1) & mask.unsqueeze(-2))
        self._posterior = GPPosterior(Z=Zb, Y=Yb, mask=mask, L=L, alpha=alpha, Kinv=Kinv, mu=mu, sd=sd,
                                      noise=self.noise_var.detach().clone(), kernel=self.kernel, flip=self._flip,
                                      fast=FastCross(self.kernel, Zb, flip=self._flip), full=bool(mask.all()))
        self._approx = None

    @property
    def posterior(self) -> GPPosterior | None:
        """The fitted posterior (None before ``fit``); what every predictor of this model reads."""
        return self._posterior

    @property
    def approximation(self) -> str:
        """``"exact"``, or the kind of `approximate` this copy predicts with."""
        return "exact" if self._approx is None else self._approx["kind"]

    # ------------------------------------------------------------------ approximate predictors
    def approximate(self, kind: Literal["exact", "float32", "sparse"], *, n_inducing: int = 50) -> GPDynamicsModel:
        """A copy of the fitted model whose particle predictor is approximated (hyperparameters shared).

        Args:
            kind: ``"exact"`` (a plain copy), ``"float32"`` (the exact predictive in single precision,
                Cholesky-based variance clamped at zero), or ``"sparse"`` (the deterministic-training-
                conditional predictive on ``n_inducing`` inducing inputs per GP chosen by pivoted
                Cholesky among the training inputs: P·M² instead of P·N² per step).
            n_inducing: Inducing inputs per GP (``sparse``).

        Returns:
            A new model object; the original is unchanged. Its accuracy is what it is: measure it
            (``benchmarks/gp_models.py`` does).

        References:
            Quiñonero-Candela and Rasmussen, "A unifying view of sparse approximate Gaussian process
            regression", JMLR 6, 2005 (DTC / projected process).
        """
        new = copy.copy(self)
        new._approx = build_approximation(self._check_fitted(), kind, n_inducing=n_inducing)
        return new

    # ------------------------------------------------------------------ SOD
    def _select_sod(self, Z, Ys, sd, generator) -> list[NDArray[np.int64]]:
        cfg = self.config.sod
        N = Z.shape[0]
        if cfg.permute:
            if generator is None:
                raise ValueError("SOD with permute=True needs a torch.Generator in fit(generator=...)")
            order = torch.randperm(N, generator=generator).numpy()
        else:
            order = np.arange(N)
        with torch.no_grad():
            K = self._k(Z.expand(self.m, N, self.dim), Z.expand(self.m, N, self.dim)).numpy()
            noise = self.noise_var.numpy()
        thresholds = [cfg.threshold * math.sqrt(noise[j]) if cfg.mode == "relative" else cfg.threshold / float(sd[j])
                      for j in range(self.m)]
        return [greedy_subset(K[j], noise[j], thresholds[j], order) for j in range(self.m)]

    # ------------------------------------------------------------------ prediction
    def _check_fitted(self) -> GPPosterior:
        if self._posterior is None:
            raise RuntimeError("the model is not fitted; call fit(X, U, X_next) first")
        return self._posterior

    def _inputs(self, x: Any, u: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """x, u as float64 tensors (numpy arrays and float32 tensors are converted, gradients kept)."""
        try:
            x = x.to(torch.float64) if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x, np.float64))
            u = u.to(torch.float64) if isinstance(u, torch.Tensor) else torch.as_tensor(np.asarray(u, np.float64))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"x and u must be arrays of numbers (P, {self.nx}) and (P, {self.nu}): {exc}") from None
        return x, u

    def predict_outputs(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and variance of the learned outputs (P, m) in target units (prior included).

        ``x`` (P, nx) and ``u`` (P, nu): tensors or array-likes, converted to float64.
        """
        c = self._check_fitted()
        x, u = self._inputs(x, u)
        if x.ndim != 2 or x.shape[1] != self.nx or u.shape != (x.shape[0], self.nu):
            raise ShapeError(f"x {tuple(x.shape)}, u {tuple(u.shape)}: expected (P, {self.nx}) and (P, {self.nu})")
        z = self.features(x, u)
        P = z.shape[0]
        zb = z.unsqueeze(0).expand(self.m, P, self.dim)
        if self._approx is not None:
            return self._to_target_units(*predict_approx(self._approx, c, zb, x.dtype), x, u)
        Ks = c.fast.cross(zb)  # (m, P, n)
        mean = (Ks @ c.alpha.unsqueeze(-1)).squeeze(-1)
        kss = c.fast.diag(zb)
        if self.config.variance == "inverse":
            quad = QuadForm.apply(Ks, c.Kinv)
        else:
            v = torch.linalg.solve_triangular(c.L, Ks.transpose(-2, -1), upper=False)  # (m, n, P)
            if not c.full:  # padded (SOD) rows of v carry the padding, not data
                v = v * c.mask.unsqueeze(-1)
            quad = (v * v).sum(-2)
        var = (kss - quad).clamp_min(0.0)
        return self._to_target_units(mean, var, x, u)

    def _to_target_units(self, mean, var, x, u) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardised (m, P) latent moments -> (P, m) target moments: noise, scaling, prior mean."""
        c = self._check_fitted()
        if self.config.include_noise:
            var = var + c.noise.unsqueeze(-1)
        return self.latent_to_targets(mean, x, u), var.T * c.sd ** 2

    def latent_to_targets(self, latent: torch.Tensor, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Standardised latent values (m, P) at (x, u) -> targets (P, m): scaling and the prior mean."""
        c = self._check_fitted()
        mean = latent.T * c.sd + c.mu
        if self.prior is not None:
            mean = mean + self._prior_targets(x, u)
        return mean


    def predict(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-state mean and (diagonal) variance, each (P, nx); differentiable in x and u."""
        x, u = self._inputs(x, u)
        mean, var = self.predict_outputs(x, u)
        return self.target.assemble(x, mean), self.target.assemble_var(var)

    def sample(self, x: torch.Tensor, u: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Reparameterised next state (P, nx): outputs mean + std·eps, eps (P, m) standard normal."""
        x, u = self._inputs(x, u)
        mean, var = self.predict_outputs(x, u)
        if eps.shape != mean.shape:
            raise ShapeError(f"eps has shape {tuple(eps.shape)}, expected {tuple(mean.shape)}")
        return self.target.assemble(x, mean + var.clamp_min(1e-30).sqrt() * eps)

    def draw_paths(self, n: int, generator: torch.Generator | None = None, *,
                   n_features: int = 256) -> GPFunctionSamples:
        """``n`` function samples of the posterior, one per particle (see `GPFunctionSamples`)."""
        return GPFunctionSamples(self, n, generator, n_features)

    # ------------------------------------------------------------------ persistence
    def save(self, directory: str | os.PathLike[str]) -> Path:
        """Write ``config.json``, ``state.pt`` (tensors only) and ``data.npz`` atomically."""
        self._check_fitted()
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        cfg = {"format": "controlkit.GPDynamicsModel/1", "config": self.config.to_dict(),
               "states": signals_to_json(self.states), "nu": self.nu, "target": self.target.to_config(),
               "drop_inputs": list(self.features.drop),
               "prior": self.prior.describe() if self.prior is not None else None, "fit_log": {
                   k: v for k, v in self.fit_log.items() if k != "losses"}}
        state = {f"kernel.{k}": v for k, v in self.kernel.state_dict().items()}
        state["raw_noise"] = self.raw_noise.detach()
        c = self._check_fitted()
        state["mu"], state["sd"] = c.mu, c.sd
        save_npz(d / "data.npz", **self._data, **{f"idx{j}": i for j, i in enumerate(self._sod_idx)})
        atomic_write(d / "state.pt", lambda p: torch.save(state, p))
        atomic_write_text(d / "config.json", json.dumps(cfg, indent=2))
        return d

    @classmethod
    def load(cls, directory: str | os.PathLike[str], *, prior: PhysicsPrior | None = None) -> GPDynamicsModel:
        """Rebuild a saved model (no retraining); pass the same ``prior`` if one was used."""
        d = Path(directory)
        cfg = read_saved_config(d, "controlkit.GPDynamicsModel/1", "GPDynamicsModel")
        if (cfg["prior"] is None) != (prior is None):
            raise ValueError("the saved model " + ("used" if cfg["prior"] else "did not use")
                             + " a physics prior; pass prior= accordingly")
        states = signals_from_json(cfg["states"])
        model = cls(states, cfg["nu"], make_target(cfg["target"], states), GPConfig.from_dict(cfg["config"]),
                    prior=prior, drop_inputs=tuple(cfg.get("drop_inputs", ())))
        with np.load(d / "data.npz", allow_pickle=False) as data:
            X, U, Xn = data["X"], data["U"], data["X_next"]
            idx = [data[f"idx{j}"] for j in range(model.m)]
        state = torch.load(d / "state.pt", weights_only=True)
        Xt, Ut, Xnt = (torch.as_tensor(a) for a in (X, U, Xn))
        Z = model.features(Xt, Ut)
        model._init_params(Z)
        model.kernel.load_state_dict({k[len("kernel."):]: v for k, v in state.items() if k.startswith("kernel.")})
        with torch.no_grad():
            model.raw_noise.copy_(state["raw_noise"])
        model._set_trainable(False)
        Y = model.target.targets(Xt, Xnt)
        if prior is not None:
            with torch.no_grad():
                Y = Y - model._prior_targets(Xt, Ut)
        Ys = (Y - state["mu"]) / state["sd"]
        model._set_floor(state["sd"])
        Zb, Yb, mask = model._pad(Z, Ys, idx)
        model._build_posterior(Zb, Yb, mask, state["mu"], state["sd"])
        model._data, model._sod_idx = {"X": X, "U": U, "X_next": Xn}, idx
        model.fit_log = cfg["fit_log"]
        return model


