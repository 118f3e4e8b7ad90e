"""Settings of `GPDynamicsModel`: the GP's training, prediction and subset-of-data selection."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from ..core.errors import ConfigError, check_int, check_positive
from .kernels import KernelConfig

__all__ = ["GPConfig", "SODConfig"]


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
