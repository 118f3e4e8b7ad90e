"""Exploration policies for the first trial (numpy controllers with ``reset`` / ``__call__``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.errors import as_array, check_int

__all__ = ["PDReference", "SumOfSinusoids", "UniformRandom"]


class UniformRandom:
    """u ~ U(u_min, u_max), a fresh draw every step (MC-PILCO's exploration); ``u_min`` defaults to -u_max."""

    def __init__(self, u_max: ArrayLike, *, u_min: ArrayLike | None = None, seed: int = 0) -> None:
        self.u_max = np.atleast_1d(np.asarray(u_max, dtype=np.float64))
        self.u_min = -self.u_max if u_min is None else np.atleast_1d(np.asarray(u_min, dtype=np.float64))
        self.seed = seed
        self.reset()

    def reset(self, *, seed: int | None = None) -> None:
        """Restart the random stream: from ``seed`` if given, else from the constructor's seed."""
        self.rng = np.random.default_rng(self.seed if seed is None else seed)

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """One uniform draw (nu,)."""
        return self.rng.uniform(self.u_min, self.u_max)


class SumOfSinusoids:
    """u = clip(Σ_j a_j sin(2π f_j t + φ_j)), random phases; smooth, broadband excitation."""

    def __init__(self, u_max: ArrayLike, *, n_sines: int = 5, f_max: float = 2.0, seed: int = 0) -> None:
        self.u_max = np.atleast_1d(np.asarray(u_max, dtype=np.float64))
        check_int("n_sines", n_sines, low=1)
        rng = np.random.default_rng(seed)
        self.f = rng.uniform(0.1, f_max, (n_sines, self.u_max.size))
        self.phase = rng.uniform(0, 2 * np.pi, (n_sines, self.u_max.size))
        self.a = self.u_max / n_sines * 2

    def reset(self, *, seed: int | None = None) -> None:
        """Stateless."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Input (nu,)."""
        u = (self.a * np.sin(2 * np.pi * self.f * t + self.phase)).sum(0)
        return np.clip(u, -self.u_max, self.u_max)


class PDReference:
    """u = Kp (q_ref(t) - q) + Kd (q̇_ref(t) - q̇), clipped: a poorly tuned PD on a reference.

    Args:
        reference: (T+1, nx) states [q, q̇] sampled every ``dt``.
        dt: Sampling time [s].
        kp: Proportional gains (nq,).
        kd: Derivative gains (nq,).
        u_max: Bounds (nq,).
    """

    def __init__(self, reference: ArrayLike, dt: float, kp: ArrayLike, kd: ArrayLike, u_max: ArrayLike) -> None:
        self.reference = as_array("reference", reference, (None, None))
        self.nq = self.reference.shape[1] // 2
        self.dt, self.kp, self.kd = float(dt), np.asarray(kp, float), np.asarray(kd, float)
        self.u_max = np.asarray(u_max, float)

    def reset(self, *, seed: int | None = None) -> None:
        """Stateless."""

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """PD input (nq,)."""
        k = min(round(t / self.dt), self.reference.shape[0] - 1)
        r = self.reference[k]
        e, de = r[: self.nq] - x_hat[: self.nq], r[self.nq :] - x_hat[self.nq :]
        return np.clip(self.kp * e + self.kd * de, -self.u_max, self.u_max)
