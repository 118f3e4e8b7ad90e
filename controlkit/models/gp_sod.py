"""Subset-of-data selection for a GP: the greedy rule of `SODConfig`."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import solve_triangular

from ..core.errors import ConfigError, ShapeError, as_array, check_positive

__all__ = ["greedy_subset"]


def greedy_subset(K: NDArray[np.float64], noise: float, threshold: float,
                  order: NDArray[np.int64]) -> NDArray[np.int64]:
    """Indices (sorted) of the points kept by the greedy rule, visiting them in ``order``.

    A point is kept when its latent posterior variance given the points kept so far exceeds
    ``threshold``².

    Args:
        K: Kernel matrix (N, N) of all points.
        noise: Noise variance, in the units of ``K``.
        threshold: Posterior std above which a point is kept.
        order: Visiting order (a permutation of 0..N-1); its first point is always kept.

    Raises:
        ShapeError: ``K`` is not square.
        NonFiniteError: ``K`` holds NaN or inf.
        ConfigError: ``noise`` is negative or not finite, ``threshold`` is not positive, or ``order``
            is not a permutation of 0..N-1.
    """
    K = as_array("K", K, (None, None))
    n = K.shape[0]
    if K.shape != (n, n) or n == 0:
        raise ShapeError(f"K must be a non-empty square kernel matrix, got shape {K.shape}")
    if not (math.isfinite(noise) and noise >= 0):
        raise ConfigError(f"noise must be a finite variance >= 0, got {noise!r}")
    check_positive("threshold", threshold)
    order = np.asarray(order)
    if order.shape != (n,) or not np.array_equal(np.sort(order), np.arange(n)):
        raise ConfigError(f"order must be a permutation of 0..{n - 1} (one entry per point), got {order!r}")
    kept = [order[0]]
    L = np.array([[math.sqrt(K[order[0], order[0]] + noise)]])
    for i in order[1:]:
        k = K[kept, i]
        v = solve_triangular(L, k, lower=True, check_finite=False)
        var = K[i, i] - v @ v
        if var > threshold**2:
            d = math.sqrt(max(var + noise, 1e-300))
            n = L.shape[0]
            L2 = np.zeros((n + 1, n + 1))
            L2[:n, :n] = L
            L2[n, :n] = v
            L2[n, n] = d
            L = L2
            kept.append(i)
    return np.sort(np.array(kept))
