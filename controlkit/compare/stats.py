"""Aggregate statistics of a comparison: point estimates with bootstrap intervals, profiles, improvement.

The estimators of Agarwal, Schwarzer, Castro, Courville and Bellemare, "Deep reinforcement learning
at the edge of the statistical precipice", NeurIPS 2021 (the rliable library), written here on
NumPy and SciPy and tested against rliable itself:

* `iqm`: the interquartile mean (the mean of the middle 50 % of the values, 25 % trimmed at
  each end), robust to a few outlying seeds and more efficient than the median.
* `interval`: a 95 % percentile-bootstrap interval of a statistic of one sample
  (`scipy.stats.bootstrap`, fixed seed).
* `stratified_interval`: the same over a (runs × tasks) score matrix, the runs resampled within
  each task (rliable's stratified bootstrap), for aggregates over several scenarios.
* `performance_profile`: the fraction of runs whose score exceeds τ, averaged over tasks
  (rliable's run-score distribution), for a grid of τ.
* `grouped_profile`: the same for tasks of unequal run counts, with a stratified-bootstrap band.
* `probability_of_improvement`: P(X > Y) of two controllers, the Mann-Whitney U statistic over
  the pairs of runs of each task (ties count ½), averaged over tasks.

Every function takes NaN-free arrays (drop missing runs first) and refuses empty ones.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats as _st

from ..core.errors import ConfigError, ShapeError

__all__ = ["STATISTICS", "grouped_interval", "grouped_profile", "interval", "iqm", "performance_profile",
           "probability_of_improvement", "stratified_interval"]


def iqm(x: ArrayLike, axis: int | None = None) -> NDArray[np.float64] | float:
    """Interquartile mean: the 25 %-trimmed mean (scipy.stats.trim_mean), over ``axis`` (None: all values)."""
    return _st.trim_mean(np.asarray(x, dtype=np.float64), 0.25, axis=axis)


def _mean(x, axis=None):
    return np.mean(x, axis=axis)


#: The point statistics the summaries report, by name.
STATISTICS: dict[str, Callable[..., NDArray[np.float64] | float]] = {"mean": _mean, "iqm": iqm}


def _sample(x: ArrayLike, what: str = "x") -> NDArray[np.float64]:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ShapeError(f"{what} must be one-dimensional, got shape {a.shape}")
    if a.size == 0:
        raise ConfigError(f"{what} is empty: no values to aggregate")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{what} holds NaN or infinite values; drop the missing runs first")
    return a


def _check_conf(confidence: float, n_resamples: int) -> None:
    if not (isinstance(confidence, (int, float)) and 0 < confidence < 1):
        raise ConfigError(f"confidence must be in (0, 1), got {confidence!r}")
    if not (isinstance(n_resamples, int) and n_resamples >= 100):
        raise ConfigError(f"n_resamples must be an integer >= 100, got {n_resamples!r}")


def interval(x: ArrayLike, statistic: str = "mean", *, confidence: float = 0.95, n_resamples: int = 2000,
             seed: int = 0) -> tuple[float, float]:
    """Percentile-bootstrap interval of ``statistic`` (a name in `STATISTICS`) of the sample ``x``.

    A sample of one value, or of equal values, has the degenerate interval (x, x).
    """
    a = _sample(x)
    _check_conf(confidence, n_resamples)
    if statistic not in STATISTICS:
        raise ConfigError(f"unknown statistic {statistic!r}; expected one of {sorted(STATISTICS)}")
    if a.size == 1 or np.all(a == a[0]):
        return float(a[0]), float(a[0])
    res = _st.bootstrap((a,), STATISTICS[statistic], confidence_level=confidence, n_resamples=n_resamples,
                        method="percentile", rng=np.random.default_rng(seed), vectorized=True)
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _matrix(scores: ArrayLike, what: str = "scores") -> NDArray[np.float64]:
    a = np.asarray(scores, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ShapeError(f"{what} must be a non-empty (runs, tasks) matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{what} holds NaN or infinite values; drop the missing runs first")
    return a


def stratified_interval(scores: ArrayLike, statistic: str = "iqm", *, confidence: float = 0.95,
                        n_resamples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)`` of ``statistic`` over all values of a (runs × tasks) matrix.

    The interval is the percentile interval of the statistic over ``n_resamples`` stratified
    bootstrap resamples: each task's runs drawn with replacement, independently of the other tasks.
    """
    a = _matrix(scores)
    _check_conf(confidence, n_resamples)
    if statistic not in STATISTICS:
        raise ConfigError(f"unknown statistic {statistic!r}; expected one of {sorted(STATISTICS)}")
    f = STATISTICS[statistic]
    n, m = a.shape
    g = np.random.default_rng(seed)
    idx = g.integers(0, n, size=(n_resamples, n, m))  # (B, runs, tasks): rows drawn per task
    boot = a[idx, np.arange(m)[None, None, :]].reshape(n_resamples, n * m)
    vals = np.asarray(f(boot, axis=1))
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(vals, [alpha, 1 - alpha])
    return float(f(a.ravel())), float(lo), float(hi)


def grouped_interval(groups: list[ArrayLike], statistic: str = "mean", *, confidence: float = 0.95,
                     n_resamples: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """``(point, low, high)`` of the mean over tasks of ``statistic`` per task, tasks of unequal run counts.

    ``groups[j]`` are task j's runs. Each resample draws every task's runs with replacement,
    independently of the other tasks (the stratified bootstrap), task j's indices from
    ``rng.integers(0, n_j, (n_resamples, n_j))`` in task order; the interval is the percentile one.
    """
    gs = [_sample(x, f"groups[{j}]") for j, x in enumerate(groups)]
    if not gs:
        raise ShapeError("groups is empty: give at least one task's runs")
    _check_conf(confidence, n_resamples)
    if statistic not in STATISTICS:
        raise ConfigError(f"unknown statistic {statistic!r}; expected one of {sorted(STATISTICS)}")
    f = STATISTICS[statistic]
    g = np.random.default_rng(seed)
    per = np.stack([np.asarray(f(x[g.integers(0, x.size, size=(n_resamples, x.size))], axis=1)) for x in gs])
    vals = per.mean(axis=0)
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(vals, [alpha, 1 - alpha])
    return float(np.mean([f(x) for x in gs])), float(lo), float(hi)


def performance_profile(scores: ArrayLike, taus: ArrayLike) -> NDArray[np.float64]:
    """Fraction of runs with score > τ, per task, averaged over tasks, for each τ in ``taus``."""
    a = _matrix(scores)
    t = np.asarray(taus, dtype=np.float64).ravel()
    return (a[None, :, :] > t[:, None, None]).mean(axis=1).mean(axis=1)


def grouped_profile(groups: list[ArrayLike], taus: ArrayLike, *, confidence: float = 0.95, n_resamples: int = 2000,
                    seed: int = 0) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(profile, low, high)`` at each τ: the fraction of runs with score > τ per task, averaged over tasks.

    ``groups[j]`` are task j's runs (the counts may differ). The band is the percentile interval over
    stratified bootstrap resamples (each task's runs drawn with replacement, independently), pointwise
    in τ. With equal run counts the profile equals `performance_profile` of the (runs × tasks) matrix.
    """
    gs = [_sample(x, f"groups[{j}]") for j, x in enumerate(groups)]
    if not gs:
        raise ShapeError("groups is empty: give at least one task's runs")
    _check_conf(confidence, n_resamples)
    t = _sample(np.ravel(taus), "taus")
    g = np.random.default_rng(seed)
    point = np.mean([(x[None, :] > t[:, None]).mean(axis=1) for x in gs], axis=0)
    boot = np.zeros((n_resamples, t.size))
    for x in gs:
        xb = x[g.integers(0, x.size, size=(n_resamples, x.size))]  # (B, n_j)
        boot += (xb[:, None, :] > t[None, :, None]).mean(axis=2)
    boot /= len(gs)
    alpha = (1 - confidence) / 2
    lo, hi = np.quantile(boot, [alpha, 1 - alpha], axis=0)
    return point, lo, hi


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """P(X > Y): per task, the fraction of (run of x, run of y) pairs in which x scores higher (ties ½), averaged.

    ``x`` and ``y`` are (runs, tasks) matrices with the same tasks (their run counts may differ);
    higher scores are better (negate costs first).
    """
    a, b = _matrix(x, "x"), _matrix(y, "y")
    if a.shape[1] != b.shape[1]:
        raise ShapeError(f"x and y must have the same tasks, got {a.shape[1]} and {b.shape[1]}")
    d = a[:, None, :] - b[None, :, :]
    per_task = ((d > 0).mean(axis=(0, 1)) + 0.5 * (d == 0).mean(axis=(0, 1)))
    return float(per_task.mean())  # finite: the inputs were checked
