"""GP dynamics: features × target × kernel, one exact GP per output, batched over outputs.

``GPDynamicsModel`` composes the three independent choices of MC-PILCO's model classes: input
features (angles → sin, cos), the target structure (speed-integration, Δx, x⁺) and the kernel
(SE, P(d), SE+P(d)); optionally a CasADi plant as physics-informed prior mean, and subset-of-data
(SOD) selection.

Training maximises the exact marginal likelihood of every output's GP (one gpytorch batch element
per output; different SOD subsets are handled with exact masking). After ``fit`` the training-side
factors (Cholesky, α = K⁻¹y, K⁻¹) are computed once; `predict` and `sample` only evaluate cross
kernels and matrix products, differentiably in the inputs.

References:
    Amadio, Dalla Libera, Antonello, Nikovski, Carli, Romeres, "Model-based policy search using
    Monte Carlo gradient estimation with real systems application", IEEE T-RO 38(6), 2022.
    Rasmussen and Williams, "Gaussian Processes for Machine Learning", MIT Press 2006, ch. 2, 5.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import gpytorch
import numpy as np
import torch
from gpytorch.constraints import GreaterThan
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular

from ..core.errors import ConfigError, NonFiniteError, ShapeError, SolverError, as_array, check_int, check_positive
from ..core.io import atomic_write, atomic_write_text, save_npz
from ..core.plant import DiscretizationSpec, SymbolicPlant
from ..core.signals import Signal, SignalSpec
from ..data.features import AngleFeatures, Target, make_target
from .casadi_torch import CasadiTorch
from .kernels import KernelConfig, PolynomialKernel, make_kernel

__all__ = ["GPConfig", "GPDynamicsModel", "GPFunctionSamples", "PhysicsPrior", "SODConfig"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class SODConfig:
    """Greedy subset of data: keep a point if its posterior std given the kept set exceeds a threshold.

    Attributes:
        threshold: Absolute std (target units) or a factor of the GP's trained noise std.
        mode: ``"absolute"`` or ``"relative"``.
        permute: Visit the points in a random order (needs a generator in ``fit``).
    """

    threshold: float = 0.5
    mode: Literal["absolute", "relative"] = "relative"
    permute: bool = False

    def __post_init__(self) -> None:
        check_positive("threshold", self.threshold)
        if self.mode not in ("absolute", "relative"):
            raise ConfigError(f"SOD mode must be 'absolute' or 'relative', got {self.mode!r}")


@dataclass(frozen=True, kw_only=True)
class GPConfig:
    """Settings of `GPDynamicsModel`.

    Attributes:
        kernel: Kernel and which of its hyperparameters are trained.
        optimizer: ``"lbfgs"`` (strong-Wolfe line search) or ``"adam"``.
        max_iters: L-BFGS iterations or Adam epochs.
        lr: Learning rate (Adam) or initial step (L-BFGS).
        noise_init: Initial noise std, in standardised target units.
        noise_min: Lower bound of the noise std, in standardised units (numerical floor).
        noise_floor: Lower bound of the noise std in target units (e.g. what a known measurement
            noise puts on the targets); keeps a flexible kernel from interpolating the noise.
        train_noise: Train the noise.
        standardize: Standardise each output's targets (mean 0, std 1) before fitting.
        sod: Subset-of-data selection, or None for all points.
        jitter: First diagonal jitter (relative to the mean diagonal) tried when Cholesky fails.
        max_jitter_tries: How many times the jitter is multiplied by 10 before giving up.
        include_noise: Add the noise variance to the predictive variance (default: latent f only).
        variance: ``"cholesky"``: kss - |L⁻¹k|² (a triangular solve; rounding error grows with
            √cond(K)); ``"inverse"``: kss - kᵀK⁻¹k with K⁻¹ cached (one matmul, faster, rounding error
            grows with cond(K)).
        min_points: Fewest training points accepted.
        warm_start: Start a new ``fit`` from the previous hyperparameters.
        fresh_restart: When warm-starting, also fit from the initial hyperparameters and keep, per
            output, whichever reaches the higher marginal likelihood (a warm start can stay in the
            basin of an optimum that more data has made poor).
        symmetry: ``"none"``, or ``"odd"``: the learned outputs are odd under the mirror map,
            f(-x, -u) = -f(x, u) (`AngleFeatures.reflection`: non-angle states, sin θ and inputs change
            sign). True of a plant that is left-right symmetric with its angles measured from a vertical
            (the cart-pole, the Furuta pendulum) and a velocity or Δx target. Each GP's kernel is then
            the odd part of the chosen one, k_o(z, z') = ½[k(z, z') - k(z, Rz')] (a kernel because
            k(Rz, Rz') = k(z, z') for the SE with ARD and for P(d)), and the targets are scaled but not
            centred: the posterior mean is exactly odd, and zero, with zero latent variance, at every
            mirror-invariant input (the pendulum upright or hanging at rest, the cart at 0 if p is an
            input, zero input). The same number of training points; the cross-kernel costs twice.
    """

    kernel: KernelConfig = field(default_factory=KernelConfig)
    optimizer: Literal["lbfgs", "adam"] = "lbfgs"
    max_iters: int = 200
    lr: float = 1.0
    noise_init: float = 0.1
    noise_min: float = 1e-5
    noise_floor: float | None = None
    train_noise: bool = True
    standardize: bool = True
    sod: SODConfig | None = None
    jitter: float = 1e-8
    max_jitter_tries: int = 6
    include_noise: bool = False
    variance: Literal["cholesky", "inverse"] = "cholesky"
    min_points: int = 3
    warm_start: bool = True
    fresh_restart: bool = True
    symmetry: Literal["none", "odd"] = "none"

    def __post_init__(self) -> None:
        if not isinstance(self.kernel, KernelConfig):
            raise ConfigError(f"kernel must be a KernelConfig, got {type(self.kernel).__name__} {self.kernel!r}")
        if self.sod is not None and not isinstance(self.sod, SODConfig):
            raise ConfigError(f"sod must be a SODConfig or None, got {type(self.sod).__name__} {self.sod!r}")
        for name in ("train_noise", "standardize", "include_noise", "warm_start", "fresh_restart"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be True or False, got {getattr(self, name)!r}")
        for name in ("lr", "noise_init", "noise_min", "jitter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ConfigError(f"{name} must be a number, got {type(v).__name__} {v!r}")
        if self.optimizer not in ("lbfgs", "adam"):
            raise ConfigError(f"optimizer must be 'lbfgs' or 'adam', got {self.optimizer!r}")
        check_int("max_iters", self.max_iters, low=0)
        check_positive("jitter", self.jitter)
        check_positive("lr", self.lr)
        check_positive("noise_init", self.noise_init)
        check_positive("noise_min", self.noise_min)
        if self.noise_floor is not None:
            check_positive("noise_floor", self.noise_floor)
        check_int("min_points", self.min_points, low=1)
        check_int("max_jitter_tries", self.max_jitter_tries, low=0)
        if self.variance not in ("cholesky", "inverse"):
            raise ConfigError(f"variance must be 'cholesky' or 'inverse', got {self.variance!r}")
        if self.symmetry not in ("none", "odd"):
            raise ConfigError(f"symmetry must be 'none' or 'odd', got {self.symmetry!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GPConfig:
        """Inverse of `to_dict`."""
        d = dict(d)
        d["kernel"] = KernelConfig(**d["kernel"])
        d["sod"] = SODConfig(**d["sod"]) if d.get("sod") else None
        return cls(**d)


class PhysicsPrior:
    """A nominal CasADi plant as the GP's prior mean: the GP learns the residual.

    Args:
        plant: The plant with nominal (possibly wrong) parameters.
        spec: Its discretisation at the model's sampling time.
        compile: Evaluate the discrete map as compiled C (`CasadiTorch` ``compile=True``; the same
            function, several times faster than CasADi's virtual machine inside particle rollouts).
    """

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec, *, compile: bool = False) -> None:
        self.plant, self.spec = plant, spec
        self.step = CasadiTorch(plant.discretize(spec), compile=compile)

    def __call__(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Nominal next state (P, nx), differentiable through CasADi's reverse mode."""
        return self.step(x, u)

    def describe(self) -> dict[str, Any]:
        """What the prior is (for the saved config)."""
        return {"plant": type(self.plant).__name__, "params": self.plant.params.to_dict(),
                "dt": self.spec.dt, "scheme": self.spec.scheme, "substeps": self.spec.substeps,
                "compiled": self.step.compiled}


def _dense(kernel: gpytorch.kernels.Kernel, x1: torch.Tensor, x2: torch.Tensor, diag: bool = False) -> torch.Tensor:
    """Dense kernel values through the modules' ``forward`` (no lazy tensors in the hot path)."""
    if isinstance(kernel, gpytorch.kernels.AdditiveKernel):
        out = None
        for k in kernel.kernels:
            v = _dense(k, x1, x2, diag)
            out = v if out is None else out + v
        return out
    return kernel.forward(x1, x2, diag=diag)


#: Floor of the SE cross-kernel's exponent in `_FastCross` (exp(-700) ~ 1e-304).
_EXP_FLOOR = -700.0
#: Largest squared scaled training input |Z/ℓ|² for which `_FastCross` expands |a - b|² (rounding
#: error of the exponent ~1e-16 times this: 1e-10).
_EXPANSION_LIMIT = 1e6


def _se_expanded(zs: torch.Tensor, ZsT: torch.Tensor, half_Zn: torch.Tensor, log_s2: torch.Tensor) -> torch.Tensor:
    """s² exp(-|a - b|²/2) as exp(a·b - |a|²/2 - |b|²/2 + log s²) for scaled queries ``zs`` (m, P, d)."""
    row = log_s2 - 0.5 * (zs * zs).sum(-1, keepdim=True)  # (m, P, 1)
    # floored at -700 (exp = 1e-304, zero against any other term): below about -745 exp
    # underflows to zero on a scalar slow path, 25-40x slower per element than the vector
    # path (a collapsed lengthscale puts whole cross-kernels there; BENCHMARKS.md)
    return torch.exp((torch.baddbmm(half_Zn, zs, ZsT) + row).clamp_min_(_EXP_FLOOR))


class _FastCross:
    """Cross-kernel K(z, Z_train) for SE / P(d) / SE+P(d) with the fitted hyperparameters frozen.

    Numerically the same kernel as the gpytorch modules (tested equal), written for the particle
    hot path: training-side factors (scaled inputs, weighted inputs) are precomputed once, and the
    SE distance uses one matmul without gpytorch's centring and ``where`` bookkeeping. With ``flip``
    (the mirror's feature signs) it is the odd part ½[k(z, Z) - k(Rz, Z)] (`GPConfig.symmetry`).
    """

    def __init__(self, kernel: gpytorch.kernels.Kernel, Z: torch.Tensor, dtype: torch.dtype = torch.float64,
                 flip: torch.Tensor | None = None) -> None:
        parts = kernel.kernels if isinstance(kernel, gpytorch.kernels.AdditiveKernel) else [kernel]
        self.se = None
        self.poly = None
        self.direct: list[int] = []
        with torch.no_grad():
            for k in parts:
                if isinstance(k, gpytorch.kernels.ScaleKernel):
                    ell = k.base_kernel.lengthscale.detach()  # (m, 1, d)
                    # centred at the training mean: the SE kernel is shift-invariant, and the
                    # expanded distance below then cancels far less (it matters in float32)
                    center = Z.mean(-2, keepdim=True)
                    Zs = (Z - center) / ell
                    log_s2 = torch.log(k.outputscale.detach()).view(-1, 1, 1)
                    # exp(-|a - b|²/2) s² = exp(a·b - |a|²/2 - |b|²/2 + log s²): one baddbmm, one add, one exp
                    self.se = (ell, Zs.transpose(-2, -1).contiguous(), -0.5 * (Zs * Zs).sum(-1).unsqueeze(-2),
                               log_s2, k.outputscale.detach(), center)
                    # ...unless an output's lengthscales have collapsed (the fit switched its SE part off:
                    # scaled inputs of 1e5 and more); the expansion then cancels to garbage or inf - inf,
                    # so those outputs take the difference form |a - b|² (static index lists: no branch
                    # in a compiled step; none flagged, the expanded path is the only one)
                    far = (Zs * Zs).sum(-1).amax(-1) > _EXPANSION_LIMIT
                    self.direct = torch.nonzero(far).flatten().tolist()
                    self.expanded = torch.nonzero(~far).flatten().tolist()
                    self.Zs_direct = Zs[self.direct]
                    self.order = torch.argsort(torch.tensor(self.expanded + self.direct))
                elif isinstance(k, PolynomialKernel):
                    W = k.weights.detach()  # (m, deg, 1 + d)
                    self.poly = [(W[:, r, 0].view(-1, 1, 1),
                                  (Z * W[:, r, 1:].unsqueeze(1)).transpose(-2, -1).contiguous(),
                                  W[:, r, 1:].unsqueeze(1)) for r in range(k.degree)]
                else:  # pragma: no cover - make_kernel builds only these
                    raise TypeError(f"unsupported kernel {type(k).__name__}")
        if dtype != torch.float64:
            cast = lambda t: t.to(dtype)  # noqa: E731
            if self.se is not None:
                self.se = tuple(cast(t) for t in self.se)
                self.Zs_direct = cast(self.Zs_direct)
            if self.poly is not None:
                self.poly = [tuple(cast(t) for t in p) for p in self.poly]
        self.flip = None if flip is None else flip.to(dtype)

    def cross(self, z: torch.Tensor) -> torch.Tensor:
        """K(z, Z) (m, P, n) for z (m, P, d)."""
        if self.flip is None:
            return self._cross(z)
        return 0.5 * (self._cross(z) - self._cross(z * self.flip))

    def _cross(self, z: torch.Tensor) -> torch.Tensor:
        out = None
        if self.se is not None:
            ell, ZsT, half_Zn, log_s2, _, center = self.se
            zs = (z - center) / ell
            out = self._se_split(zs) if self.direct else _se_expanded(zs, ZsT, half_Zn, log_s2)
        if self.poly is not None:
            prod = None
            for w0, ZwT, _ in self.poly:
                lin = torch.baddbmm(w0, z, ZwT)
                prod = lin if prod is None else prod * lin
            out = prod if out is None else out + prod
        return out

    def _se_split(self, zs: torch.Tensor) -> torch.Tensor:
        """The SE part of `_cross`, the `direct` outputs' in the difference form."""
        _, ZsT, half_Zn, log_s2, _, _ = self.se
        e, d = self.expanded, self.direct
        parts = []
        if e:
            parts.append(_se_expanded(zs[e], ZsT[e], half_Zn[e], log_s2[e]))
        d2 = ((zs[d].unsqueeze(-2) - self.Zs_direct.unsqueeze(-3)) ** 2).sum(-1)  # (|d|, P, n)
        parts.append(torch.exp((log_s2[d] - 0.5 * d2).clamp_min(_EXP_FLOOR)))
        return torch.cat(parts)[self.order]

    def diag(self, z: torch.Tensor) -> torch.Tensor:
        """k(z, z) (m, P)."""
        if self.flip is None:
            return self._diag(z)
        return 0.5 * (self._diag(z) - self._pair(z, z * self.flip))

    def _pair(self, z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
        """k(z1_i, z2_i) (m, P) of paired rows."""
        out = 0.0
        if self.se is not None:
            ell, _, _, log_s2, _, _ = self.se
            out = torch.exp(log_s2.view(-1, 1) - 0.5 * (((z1 - z2) / ell) ** 2).sum(-1))
        return out + self._poly_pair(z1, z2) if self.poly is not None else out

    def _diag(self, z: torch.Tensor) -> torch.Tensor:
        out = 0.0
        if self.se is not None:
            out = self.se[4].view(-1, 1).expand(z.shape[0], z.shape[1])
        return out + self._poly_pair(z, z) if self.poly is not None else out

    def _poly_pair(self, z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
        """The polynomial part of k(z1_i, z2_i) (m, P)."""
        prod = None
        for w0, _, wx in self.poly:
            lin = w0.view(-1, 1) + (z1 * z2 * wx).sum(-1)
            prod = lin if prod is None else prod * lin
        return prod


class _QuadForm(torch.autograd.Function):
    """q_i = k_iᵀ S k_i for the rows k_i of K* with S symmetric and constant.

    Autograd would spend a second (P, N, N) matmul on the backward; with S symmetric the gradient
    is 2 (K* S) ⊙ g, reusing the forward product.
    """

    @staticmethod
    def forward(ctx, Ks: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        M = Ks @ S
        ctx.save_for_backward(M)
        return (M * Ks).sum(-1)

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        (M,) = ctx.saved_tensors
        return M * (2 * g).unsqueeze(-1), None


def _pivoted_cholesky_pivots(K: NDArray[np.float64], m: int) -> list[int]:
    """Indices of the m pivots of a greedy pivoted Cholesky of K (largest residual variance first)."""
    n = K.shape[0]
    d = np.diag(K).astype(np.float64).copy()
    L = np.zeros((m, n))
    piv: list[int] = []
    for i in range(m):
        j = int(np.argmax(d))
        if d[j] <= 1e-14 * max(1.0, float(np.max(np.diag(K)))):
            break
        piv.append(j)
        row = (K[j] - L[:i, j] @ L[:i]) / np.sqrt(d[j])
        L[i] = row
        d = d - row**2
        d[piv] = -np.inf
    return piv


def _signals_to_json(spec: SignalSpec) -> list[dict[str, Any]]:
    return [{"name": s.name, "unit": s.unit, "low": s.low if np.isfinite(s.low) else None,
             "high": s.high if np.isfinite(s.high) else None, "is_angle": s.is_angle,
             "derivative_of": s.derivative_of} for s in spec]


def _signals_from_json(items: list[dict[str, Any]]) -> SignalSpec:
    return SignalSpec([Signal(name=d["name"], unit=d["unit"], low=-np.inf if d["low"] is None else d["low"],
                              high=np.inf if d["high"] is None else d["high"], is_angle=d["is_angle"],
                              derivative_of=d["derivative_of"]) for d in items])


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
        self._cache: dict[str, torch.Tensor] | None = None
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
            generator: torch.Generator | None = None) -> GPDynamicsModel:
        """Train every output's GP on transitions X (N, nx), U (N, nu) -> X_next (N, nx).

        Args:
            X: States.
            U: Inputs.
            X_next: Next states.
            generator: Randomness for SOD permutation.

        Returns:
            self, with ``fit_log`` (losses, kept points per GP, time) and prediction caches.

        Raises:
            ShapeError / NonFiniteError / ValueError: bad data.
            SolverError: a Cholesky factorisation failed even with jitter.
        """
        t0 = time.perf_counter()
        X, U, X_next = self._check_data(X, U, X_next)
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
        if self.config.sod is not None:
            idx = self._select_sod(Z, Ys, sd, generator)
        else:
            idx = [np.arange(N)] * self.m
        Zb, Yb, mask = self._pad(Z, Ys, idx)
        losses = self._optimize(Zb, Yb, mask)
        start = ["warm" if warm else "init"] * self.m
        if warm and self.config.fresh_restart:
            losses, start = self._fresh_restart(Z, Zb, Yb, mask, losses)
        self._set_trainable(False)
        self._build_cache(Zb, Yb, mask, mu, sd)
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
        K = _dense(self.kernel, x1, x2)
        if self._flip is not None:
            K = 0.5 * (K - _dense(self.kernel, x1, x2 * self._flip))
        return K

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
        c = self._cache
        with torch.no_grad():
            return self._mll(c["Z"], c["Y"], c["mask"]).numpy()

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

    def _build_cache(self, Zb, Yb, mask, mu, sd) -> None:
        with torch.no_grad():
            L = self._chol(Zb, mask)
            alpha = torch.cholesky_solve(Yb.unsqueeze(-1), L).squeeze(-1) * mask
            Kinv = torch.cholesky_inverse(L) * (mask.unsqueeze(-1) & mask.unsqueeze(-2))
        self._cache = {"Z": Zb, "Y": Yb, "mask": mask, "L": L, "alpha": alpha, "Kinv": Kinv, "mu": mu, "sd": sd,
                       "noise": self.noise_var.detach().clone(), "full": bool(mask.all())}
        self._fast = _FastCross(self.kernel, Zb, flip=self._flip)
        self._approx: dict[str, Any] | None = None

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
        import copy

        c = self._check_fitted()
        new = copy.copy(self)
        if kind == "exact":
            new._approx = None
            return new
        if kind == "float32":
            f32 = {k: (v.to(torch.float32) if torch.is_tensor(v) and v.is_floating_point() else v)
                   for k, v in c.items()}
            new._approx = {"kind": "float32", "cache": f32,
                           "fast": _FastCross(self.kernel, c["Z"], torch.float32, flip=self._flip)}
            return new
        if kind != "sparse":
            raise ConfigError(f"approximation kind must be 'exact', 'float32' or 'sparse', got {kind!r}")
        check_int("n_inducing", n_inducing, low=1)
        with torch.no_grad():
            Z, Y, mask = c["Z"], c["Y"], c["mask"]
            K = self._k(Z, Z)
            noise = c["noise"]
            M = min(n_inducing, int(mask.sum(-1).min()))
            Zm = torch.empty(self.m, M, self.dim, dtype=Z.dtype)
            for j in range(self.m):
                valid = torch.nonzero(mask[j]).squeeze(-1)
                Kj = K[j][valid][:, valid].numpy()
                Zm[j] = Z[j, valid[torch.as_tensor(_pivoted_cholesky_pivots(Kj, M))]]
            Kmm = self._k(Zm, Zm)
            Kmn = self._k(Zm, Z) * mask.unsqueeze(-2)
            jit = 1e-8 * Kmm.diagonal(dim1=-2, dim2=-1).mean(-1).view(-1, 1, 1) * torch.eye(M, dtype=Z.dtype)
            Lm = torch.linalg.cholesky(Kmm + jit)
            A = Kmm + (Kmn @ Kmn.transpose(-2, -1)) / noise.view(-1, 1, 1)
            eye = torch.eye(M, dtype=Z.dtype)
            scale = A.diagonal(dim1=-2, dim2=-1).mean(-1).view(-1, 1, 1)
            for rel in (1e-12, 1e-10, 1e-8, 1e-6):
                La, info = torch.linalg.cholesky_ex(A + rel * scale * eye)
                if not torch.any(info):
                    break
            else:
                raise SolverError("sparse predictive: K_mm + K_mn K_nm / σ² is not positive definite "
                                  "even with jitter 1e-6 (relative); use fewer inducing inputs")
            w = torch.cholesky_solve((Kmn @ Y.unsqueeze(-1)) / noise.view(-1, 1, 1), La).squeeze(-1)
            S = torch.cholesky_inverse(Lm) - torch.cholesky_inverse(La)
        new._approx = {"kind": "sparse", "w": w, "S": (S + S.transpose(-2, -1)) / 2,
                       "fast": _FastCross(self.kernel, Zm, flip=self._flip), "n_inducing": M}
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
        kept_all = []
        for j in range(self.m):
            thr = cfg.threshold * math.sqrt(noise[j]) if cfg.mode == "relative" else cfg.threshold / float(sd[j])
            Kj, s = K[j], noise[j]
            kept = [order[0]]
            L = np.array([[math.sqrt(Kj[order[0], order[0]] + s)]])
            for i in order[1:]:
                k = Kj[kept, i]
                v = solve_triangular(L, k, lower=True, check_finite=False)
                var = Kj[i, i] - v @ v
                if var > thr**2:
                    d = math.sqrt(max(var + s, 1e-300))
                    n = L.shape[0]
                    L2 = np.zeros((n + 1, n + 1))
                    L2[:n, :n] = L
                    L2[n, :n] = v
                    L2[n, n] = d
                    L = L2
                    kept.append(i)
            kept_all.append(np.sort(np.array(kept)))
        return kept_all

    # ------------------------------------------------------------------ prediction
    def _check_fitted(self) -> dict[str, torch.Tensor]:
        if self._cache is None:
            raise RuntimeError("the model is not fitted; call fit(X, U, X_next) first")
        return self._cache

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
            return self._predict_approx(x, u, zb)
        Ks = self._fast.cross(zb)  # (m, P, n)
        mean = (Ks @ c["alpha"].unsqueeze(-1)).squeeze(-1)
        kss = self._fast.diag(zb)
        if self.config.variance == "inverse":
            quad = _QuadForm.apply(Ks, c["Kinv"])
        else:
            v = torch.linalg.solve_triangular(c["L"], Ks.transpose(-2, -1), upper=False)  # (m, n, P)
            if not c["full"]:  # padded (SOD) rows of v carry the padding, not data
                v = v * c["mask"].unsqueeze(-1)
            quad = (v * v).sum(-2)
        var = (kss - quad).clamp_min(0.0)
        return self._to_target_units(mean, var, x, u)

    def _to_target_units(self, mean, var, x, u) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardised (m, P) latent moments -> (P, m) target moments: noise, scaling, prior mean."""
        c = self._cache
        if self.config.include_noise:
            var = var + c["noise"].unsqueeze(-1)
        return self._mean_to_target_units(mean, x, u), var.T * c["sd"] ** 2

    def _mean_to_target_units(self, mean, x, u) -> torch.Tensor:
        """Standardised (m, P) latent values -> (P, m) targets: scaling and prior mean."""
        c = self._cache
        mean = mean.T * c["sd"] + c["mu"]
        if self.prior is not None:
            mean = mean + self._prior_targets(x, u)
        return mean

    def _predict_approx(self, x, u, zb) -> tuple[torch.Tensor, torch.Tensor]:
        a = self._approx
        c = self._cache
        if a["kind"] == "float32":
            c32 = a["cache"]
            z32 = zb.to(torch.float32)
            Ks = a["fast"].cross(z32)
            mean = (Ks @ c32["alpha"].unsqueeze(-1)).squeeze(-1)
            v = torch.linalg.solve_triangular(c32["L"], Ks.transpose(-2, -1), upper=False)
            if not c["full"]:
                v = v * c32["mask"].unsqueeze(-1)
            var = (a["fast"].diag(z32) - (v * v).sum(-2)).clamp_min(0.0)  # clamped: float32 cancellation
            mean, var = mean.to(x.dtype), var.to(x.dtype)
        else:
            Km = a["fast"].cross(zb)  # (m, P, M)
            mean = (Km @ a["w"].unsqueeze(-1)).squeeze(-1)
            var = (self._fast.diag(zb) - _QuadForm.apply(Km, a["S"])).clamp_min(0.0)
        return self._to_target_units(mean, var, x, u)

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
               "states": _signals_to_json(self.states), "nu": self.nu, "target": self.target.to_config(),
               "drop_inputs": list(self.features.drop),
               "prior": self.prior.describe() if self.prior is not None else None, "fit_log": {
                   k: v for k, v in self.fit_log.items() if k != "losses"}}
        state = {f"kernel.{k}": v for k, v in self.kernel.state_dict().items()}
        state["raw_noise"] = self.raw_noise.detach()
        c = self._cache
        for k in ("mu", "sd"):
            state[k] = c[k]
        save_npz(d / "data.npz", **self._data, **{f"idx{j}": i for j, i in enumerate(self._sod_idx)})
        atomic_write(d / "state.pt", lambda p: torch.save(state, p))
        atomic_write_text(d / "config.json", json.dumps(cfg, indent=2))
        return d

    @classmethod
    def load(cls, directory: str | os.PathLike[str], *, prior: PhysicsPrior | None = None) -> GPDynamicsModel:
        """Rebuild a saved model (no retraining); pass the same ``prior`` if one was used."""
        d = Path(directory)
        cfg = json.loads((d / "config.json").read_text())
        if cfg.get("format") != "controlkit.GPDynamicsModel/1":
            raise ValueError(f"{d} does not hold a saved GPDynamicsModel")
        if (cfg["prior"] is None) != (prior is None):
            raise ValueError("the saved model " + ("used" if cfg["prior"] else "did not use")
                             + " a physics prior; pass prior= accordingly")
        states = _signals_from_json(cfg["states"])
        model = cls(states, cfg["nu"], make_target(cfg["target"], states), GPConfig.from_dict(cfg["config"]),
                    prior=prior, drop_inputs=tuple(cfg.get("drop_inputs", ())))
        with np.load(d / "data.npz") as data:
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
        model._build_cache(Zb, Yb, mask, state["mu"], state["sd"])
        model._data, model._sod_idx = {"X": X, "U": U, "X_next": Xn}, idx
        model.fit_log = cfg["fit_log"]
        return model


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

    def __init__(self, model: GPDynamicsModel, n: int, generator: torch.Generator | None = None,
                 n_features: int = 256) -> None:
        c = model._check_fitted()
        if model._approx is not None:
            raise ConfigError("function samples need the exact predictor; draw them before approximate()")
        self.n = check_int("n", n, low=1)
        n_features = check_int("n_features", n_features, low=1)
        self.model = model
        self.states, self.n_outputs = model.states, model.m
        fast, m, dim = model._fast, model.m, model.dim
        Z, Y, mask = c["Z"], c["Y"], c["mask"]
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
            eps = randn(m, N, n) * c["noise"].sqrt().view(m, 1, 1)
            resid = (Y.unsqueeze(-1) - prior_Z - eps) * mask.unsqueeze(-1)
            v = torch.cholesky_solve(resid, c["L"]) * mask.unsqueeze(-1)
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
        flip = self.model._flip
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
        f = (self.model._fast.cross(zb) * self._vT).sum(-1) + self._prior(zb)  # (m, n)
        return self.model._mean_to_target_units(f, x, u)

    def sample(self, x: torch.Tensor, u: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Next state (n, nx) of every particle under its own function.

        ``eps`` (n, m) is the per-step noise, used only where the model includes its noise variance
        (``GPConfig.include_noise``).
        """
        out = self.predict_outputs(x, u)
        if eps.shape != out.shape:
            raise ShapeError(f"eps has shape {tuple(eps.shape)}, expected {tuple(out.shape)}")
        c = self.model._cache
        if self.model.config.include_noise:
            out = out + (c["noise"].sqrt() * c["sd"]) * eps
        return self.model.target.assemble(x, out)
