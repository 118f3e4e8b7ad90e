"""Subset-of-data selection for a GP: the greedy rule of `SODConfig`."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_triangular

from ..core.errors import ConfigError, ShapeError, as_array, check_positive

__all__ = ["check_subsets", "greedy_subset"]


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


def check_subsets(subsets: Sequence[ArrayLike], names: Sequence[str], n: int) -> list[NDArray[np.int64]]:
    """Given subsets as sorted index arrays, one per output: each non-empty, distinct and in 0..n-1.

    Raises:
        ConfigError: not one array per output named in ``names``, an empty or non-integer array,
            an index out of range, or a repeated index (named with the output).
    """
    if isinstance(subsets, (str, bytes)) or len(subsets) != len(names):
        raise ConfigError(f"subsets must hold one index array per output ({len(names)}: {list(names)}), "
                          f"got {subsets!r}")
    out = []
    for name, ij in zip(names, subsets):
        a = np.asarray(ij)
        if a.ndim != 1 or a.size == 0 or not np.issubdtype(a.dtype, np.integer):
            raise ConfigError(f"the subset of output {name!r} must be a non-empty 1-D array of point indices, "
                              f"got {ij!r}")
        a = np.sort(a.astype(np.int64))
        if a[0] < 0 or a[-1] >= n:
            raise ConfigError(f"the subset of output {name!r} must hold indices in 0..{n - 1}, "
                              f"got {a[0]}..{a[-1]}")
        if np.any(np.diff(a) == 0):
            raise ConfigError(f"the subset of output {name!r} repeats index {int(a[1:][np.diff(a) == 0][0])}")
        out.append(a)
    return out
