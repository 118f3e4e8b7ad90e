"""Parametric torch policies for particle-based policy search (what MC-PILCO optimises).

All policies map states (P, nx) to inputs (P, nu) and are ``torch.nn.Module`` s. Initial
parameters come from an explicit ``torch.Generator``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..core.errors import ConfigError, check_int, check_positive, check_state_pairs, unknown_name
from ..core.signals import SignalSpec
from ..data.features import AngleFeatures

__all__ = ["LinearPolicy", "RBFPolicy", "RBFPolicyConfig", "TanhSquash"]


class TanhSquash(torch.nn.Module):
    """u_max · tanh(v / u_max): identity near 0, saturating at ±u_max."""

    def __init__(self, u_max: torch.Tensor | float) -> None:
        super().__init__()
        self.register_buffer("u_max", torch.as_tensor(u_max, dtype=torch.float64).reshape(-1))

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        """Squashed input (P, nu)."""
        return self.u_max * torch.tanh(v / self.u_max)


@dataclass(frozen=True, kw_only=True)
class RBFPolicyConfig:
    """Squashed RBF network ("sum of Gaussians") settings.

    Attributes:
        n_basis: Number of Gaussian bases.
        lengthscale_init: Initial lengthscale of every feature.
        center_range: Non-angle centres start uniform in ±center_range (angles: uniform angle).
        weight_scale: Initial weights uniform in ±weight_scale·u_max/2.
        tracking: Also feed the tracking error to a reference (trajectory-tracking variant).
        error_center_range: The tracking-error centres start uniform in ±error_center_range.
        state_scales: ``((name, scale), ...)``: these non-angle states enter the bases divided by
            ``scale``, so that the initial centres (±center_range) and lengthscales cover a state
            whose range is far from ±π, e.g. a Qube pendulum speed of ±25 rad/s. Empty: none
            scaled (the paper's policy).
    """

    n_basis: int = 200
    lengthscale_init: float = 1.0
    center_range: float = math.pi
    weight_scale: float = 1.0
    tracking: bool = False
    error_center_range: float = 0.5
    state_scales: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        check_int("n_basis", self.n_basis, low=1)
        check_positive("lengthscale_init", self.lengthscale_init)
        check_positive("center_range", self.center_range)
        check_positive("error_center_range", self.error_center_range)
        pairs = check_state_pairs("state_scales", self.state_scales, "scale")
        object.__setattr__(self, "state_scales", pairs)


class RBFPolicy(torch.nn.Module):
    r"""u = u_max tanh( Σ_i w_i exp(-½ |(φ(x) - c_i) / ℓ|²) / u_max ),  φ = angle features.

    Basis dropout (``p_dropout`` > 0, only in ``train()`` mode) zeroes each basis with probability
    p per particle and rescales the rest by 1/(1 - p); ``eval()`` mode (deployment) never drops.

    Args:
        states: The plant's state signals (angles get cos/sin features).
        u_max: Input bounds (nu,).
        config: `RBFPolicyConfig`.
        generator: Randomness of the initial centres and weights.
        reference: For the tracking variant: a (T+1, nx) reference; features get x - x_ref(t).
    """

    def __init__(self, states: SignalSpec, u_max: np.ndarray | float, config: RBFPolicyConfig | None = None, *,
                 generator: torch.Generator, reference: np.ndarray | None = None) -> None:
        super().__init__()
        self.config = config or RBFPolicyConfig()
        u_max = torch.as_tensor(np.atleast_1d(np.asarray(u_max, dtype=np.float64)))
        self.nu = u_max.numel()
        self.features = AngleFeatures(states, 0)
        d = self.features.state_dim
        self.tracking = self.config.tracking
        if self.tracking:
            if reference is None:
                raise ConfigError("the tracking RBF policy needs a reference (T+1, nx)")
            self.register_buffer("reference", torch.as_tensor(np.asarray(reference, dtype=np.float64)))
            d += len(states)
        self.dim = d
        self._scaled = bool(self.config.state_scales)
        if self._scaled:
            inv = torch.ones(self.features.state_dim, dtype=torch.float64)  # the tracking error is not scaled
            plain = [states.names[i] for i in self.features.plain_idx]
            for name, scale in self.config.state_scales:
                if name not in states.names:
                    raise unknown_name("state", name, states.names)
                if name not in plain:
                    raise ConfigError(f"state_scales: {name!r} is an angle (cos/sin features) and cannot be scaled")
                inv[plain.index(name)] = 1.0 / scale
            self.register_buffer("state_inv_scale", inv)
        self.squash = TanhSquash(u_max)
        self.p_dropout = 0.0
        self._init(generator)

    def _init(self, generator: torch.Generator) -> None:
        cfg, n = self.config, self.config.n_basis
        f = self.features
        parts = [(torch.rand(n, len(f.plain_idx), generator=generator, dtype=torch.float64) * 2 - 1) * cfg.center_range]
        for _ in f.angle_idx:
            ang = (torch.rand(n, 1, generator=generator, dtype=torch.float64) * 2 - 1) * math.pi
            parts += [torch.cos(ang), torch.sin(ang)]
        if self.tracking:
            extra = self.dim - f.state_dim
            parts.append((torch.rand(n, extra, generator=generator, dtype=torch.float64) * 2 - 1)
                         * cfg.error_center_range)
        self.centers = torch.nn.Parameter(torch.cat(parts, 1))
        self.log_lengthscales = torch.nn.Parameter(torch.full((self.dim,), math.log(cfg.lengthscale_init),
                                                              dtype=torch.float64))
        w = (torch.rand(self.nu, n, generator=generator, dtype=torch.float64) - 0.5) * cfg.weight_scale
        self.weights = torch.nn.Parameter(w * self.squash.u_max.unsqueeze(-1))

    def reinitialize(self, generator: torch.Generator) -> None:
        """Fresh random parameters (used when optimisation diverges)."""
        with torch.no_grad():
            old = self.centers.device
            self._init(generator)
            self.to(old)

    def phi(self, x: torch.Tensor, k: int = 0) -> torch.Tensor:
        """Policy features (P, d)."""
        z = self.features.state_features(x)
        if self._scaled:
            z = z * self.state_inv_scale
        if self.tracking:
            ref = self.reference[min(k, self.reference.shape[0] - 1)]
            z = torch.cat([z, x - ref], -1)
        return z

    def forward(self, x: torch.Tensor, k: int = 0, *, dropout_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Inputs (P, nu) for states (P, nx) at step k."""
        return self.prepared()(x, k, dropout_mask=dropout_mask)

    def prepared(self) -> Callable[..., torch.Tensor]:
        """The policy as a function with its parameter-only factors computed once.

        A particle rollout calls the policy T times with the same parameters: the scaled centres,
        their squared norms and the weights divided by u_max are then computed once per rollout
        (gradients still reach the parameters through them). Same signature as `forward`.
        """
        inv_ell = torch.exp(-self.log_lengthscales)
        cs = self.centers * inv_ell
        csT = cs.T
        half_cn = -0.5 * (cs * cs).sum(-1)  # (n,)
        w_scaled = (self.weights / self.squash.u_max.unsqueeze(-1)).T  # (n, nu)
        u_max = self.squash.u_max

        def policy(x: torch.Tensor, k: int = 0, *, dropout_mask: torch.Tensor | None = None) -> torch.Tensor:
            zs = self.phi(x, k) * inv_ell
            # exp(-|zs - cs|²/2) expanded: one (P, n) matmul instead of a (P, n, d) difference
            # tensor; the exponent is clamped at 0 (rounding of the expansion)
            expo = torch.addmm(half_cn, zs, csT) - 0.5 * (zs * zs).sum(-1, keepdim=True)
            act = torch.exp(expo.clamp_max(0.0))  # (P, n)
            if dropout_mask is not None:
                act = act * dropout_mask
            elif self.training and self.p_dropout > 0:
                keep = torch.rand_like(act) >= self.p_dropout
                act = act * keep / (1 - self.p_dropout)
            return u_max * torch.tanh(act @ w_scaled)

        return policy


class LinearPolicy(torch.nn.Module):
    """u = sat(K φ(x) + b) on the angle features (optionally unsquashed).

    Args:
        states: The plant's state signals.
        u_max: Input bounds (nu,), or None for no squashing.
        generator: Randomness of the initial gain (small).
    """

    def __init__(self, states: SignalSpec, u_max: np.ndarray | float | None, *, generator: torch.Generator,
                 nu: int = 1) -> None:
        super().__init__()
        self.features = AngleFeatures(states, 0)
        self.nu = nu if u_max is None else int(np.size(u_max))
        d = self.features.state_dim
        self.K = torch.nn.Parameter(0.01 * torch.randn(self.nu, d, generator=generator, dtype=torch.float64))
        self.b = torch.nn.Parameter(torch.zeros(self.nu, dtype=torch.float64))
        self.squash = TanhSquash(u_max) if u_max is not None else torch.nn.Identity()
        self.p_dropout = 0.0

    def forward(self, x: torch.Tensor, k: int = 0, *, dropout_mask: torch.Tensor | None = None) -> torch.Tensor:
        """Inputs (P, nu)."""
        return self.squash(self.features.state_features(x) @ self.K.T + self.b)

    def reinitialize(self, generator: torch.Generator) -> None:
        """Fresh small gain."""
        with torch.no_grad():
            self.K.copy_(0.01 * torch.randn(self.K.shape, generator=generator, dtype=torch.float64))
            self.b.zero_()
