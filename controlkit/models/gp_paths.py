"""Function samples of a fitted GP dynamics model's posterior, held per particle (pathwise conditioning)."""

from __future__ import annotations

import math

import torch

from ..core.errors import ConfigError, ShapeError, check_int
from .gp_posterior import PosteriorModel

__all__ = ["GPFunctionSamples"]


class GPFunctionSamples:
    r"""``n`` whole functions drawn from a fitted GP's posterior, one per particle (pathwise conditioning).

    The per-step sampling of `GPDynamicsModel.sample` draws the next state of every particle
    independently at each step: a particle's model error is white in time, so a systematic error of
    the learned model (a bias in one region of the state space) is never represented, and its effect
    over a horizon is underestimated. Here each particle follows one function drawn from the posterior
    of every output's GP, held for the whole rollout (Wilson et al., "Efficiently sampling functions
    from Gaussian process posteriors", ICML 2020):

    .. math::
        f_p(z) = f^{pr}_p(z) + k(z, Z)\,(K + \sigma^2 I)^{-1}\,(y - f^{pr}_p(Z) - \varepsilon_p),

    with a prior sample :math:`f^{pr}_p` and :math:`\varepsilon_p \sim N(0, \sigma^2 I)` on the
    training inputs. The prior sample is exact for the polynomial kernel (its finite feature map: the
    outer product of the factors' weighted ``[1, z]``) and uses ``n_features`` random Fourier features
    for the SE kernel (shared by the particles; each particle has its own weights), so each
    :math:`f_p` is, up to the Fourier approximation of the SE prior, a draw from the exact posterior:
    marginally at one input it has the predictive mean and variance (tested).

    A sample costs the cross-kernel and a dot product per step, not the predictive variance. The
    model's noise is added per step only where the model's ``include_noise`` says so (``eps``).

    Args:
        model: A fitted `GPDynamicsModel` (exact predictor).
        n: Number of functions (particles).
        generator: Randomness of the draw.
        n_features: Random Fourier features of the SE prior.
    """

    def __init__(self, model: PosteriorModel, n: int, generator: torch.Generator | None = None,
                 n_features: int = 256) -> None:
        c = model.posterior
        if c is None:
            raise RuntimeError("the model is not fitted; call fit(X, U, X_next) first")
        if model.approximation != "exact":
            raise ConfigError("function samples need the exact predictor; draw them before approximate()")
        self.n = check_int("n", n, low=1)
        n_features = check_int("n_features", n_features, low=1)
        self.model = model
        self.states, self.n_outputs = model.states, model.m
        self.posterior = c
        fast, m, dim = c.fast, model.m, model.dim
        Z, Y, mask = c.Z, c.Y, c.mask
        N = Z.shape[1]
        dt = Z.dtype

        def randn(*shape):
            return torch.randn(*shape, generator=generator, dtype=dt)

        with torch.no_grad():
            self._rff = None
            if fast.se is not None:
                ell, *_, s2, center = fast.se
                omega = randn(m, dim, n_features)
                phase = torch.rand(m, 1, n_features, generator=generator, dtype=dt) * (2 * math.pi)
                scale = torch.sqrt(2 * s2 / n_features).view(m, 1, 1)
                self._rff = (center, ell, omega, phase, scale, randn(m, n, n_features))
            self._poly = None
            if fast.poly is not None:
                factors = [(w0.view(m, 1, 1).sqrt(), wx.sqrt()) for w0, _, wx in fast.poly]  # (m,1,1), (m,1,d)
                n_poly = (1 + dim) ** len(factors)
                self._poly = (factors, randn(m, n, n_poly))
            prior_Z = self._prior(Z, train=True)  # (m, N, n)
            eps = randn(m, N, n) * c.noise.sqrt().view(m, 1, 1)
            resid = (Y.unsqueeze(-1) - prior_Z - eps) * mask.unsqueeze(-1)
            v = torch.cholesky_solve(resid, c.L) * mask.unsqueeze(-1)
            self._vT = v.transpose(-2, -1).contiguous()  # (m, n, N)

    def _features_poly(self, z: torch.Tensor) -> torch.Tensor:
        factors, _ = self._poly
        feats = None
        for s0, sx in factors:
            a = torch.cat([s0.expand(*z.shape[:-1], 1), z * sx], -1)  # (m, ., 1 + d)
            feats = a if feats is None else (feats.unsqueeze(-1) * a.unsqueeze(-2)).flatten(-2)
        return feats

    def _prior(self, z: torch.Tensor, train: bool = False) -> torch.Tensor:
        """Prior samples at z: (m, N, n) at the training inputs (``train``), else (m, n) at z (m, n, d).

        With ``symmetry="odd"`` the odd part ½[g(z) - g(Rz)] of a sample g of the base kernel's prior,
        which is a sample of the odd kernel's prior.
        """
        flip = self.posterior.flip
        if flip is None:
            return self._prior_base(z, train)
        return 0.5 * (self._prior_base(z, train) - self._prior_base(z * flip, train))

    def _prior_base(self, z: torch.Tensor, train: bool = False) -> torch.Tensor:
        out = 0.0
        if self._rff is not None:
            center, ell, omega, phase, scale, w = self._rff
            phi = scale * torch.cos(((z - center) / ell) @ omega + phase)
            out = phi @ w.transpose(-2, -1) if train else (phi * w).sum(-1)
        if self._poly is not None:
            feats, A = self._features_poly(z), self._poly[1]
            out = out + (feats @ A.transpose(-2, -1) if train else (feats * A).sum(-1))
        return out

    def predict_outputs(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Each particle's function value (n, m) at its own (x, u), in target units (prior mean included)."""
        if x.ndim != 2 or x.shape != (self.n, self.model.nx) or u.shape != (self.n, self.model.nu):
            raise ShapeError(f"x {tuple(x.shape)}, u {tuple(u.shape)}: expected ({self.n}, {self.model.nx}) and "
                             f"({self.n}, {self.model.nu}), one row per function sample")
        zb = self.model.features(x, u).unsqueeze(0).expand(self.n_outputs, self.n, self.model.dim)
        f = (self.posterior.fast.cross(zb) * self._vT).sum(-1) + self._prior(zb)  # (m, n)
        return self.model.latent_to_targets(f, x, u)

    def sample(self, x: torch.Tensor, u: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Next state (n, nx) of every particle under its own function.

        ``eps`` (n, m) is the per-step noise, used only where the model includes its noise variance
        (``GPConfig.include_noise``).
        """
        out = self.predict_outputs(x, u)
        if eps.shape != out.shape:
            raise ShapeError(f"eps has shape {tuple(eps.shape)}, expected {tuple(out.shape)}")
        c = self.posterior
        if self.model.config.include_noise:
            out = out + (c.noise.sqrt() * c.sd) * eps
        return self.model.target.assemble(x, out)
