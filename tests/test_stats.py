"""The comparison's aggregate statistics against independent answers: coverage, hand counts, SciPy's U test."""

import numpy as np
import pytest
from scipy import stats as st

from controlkit.compare.stats import (
    grouped_profile,
    interval,
    iqm,
    performance_profile,
    probability_of_improvement,
    stratified_interval,
)


def test_the_mean_interval_covers_the_true_mean_95_percent_of_the_time():
    """2000 samples of 100 normal values: the 95 % interval holds the true mean in 95 ± 2 % of them.

    (A (min, max) interval would cover every time; a point, never. The percentile bootstrap undercovers
    small samples: about 92 % at n = 10 and 30, which docs/evaluation.md states.)
    """
    g = np.random.default_rng(0)
    hits = 0
    for _ in range(2000):
        lo, hi = interval(g.normal(1.0, 2.0, size=100), n_resamples=1000, seed=int(g.integers(2**31)))
        hits += lo <= 1.0 <= hi
    assert 0.93 <= hits / 2000 <= 0.97


def test_iqm_is_the_mean_of_the_middle_half():
    x = np.array([100.0, 1, 2, 3, 4, 5, 6, -50])  # sorted: -50 1 2 3 4 5 6 100; middle half 2 3 4 5
    assert iqm(x) == pytest.approx(3.5)
    assert iqm(np.arange(12.0)) == pytest.approx(np.mean(np.arange(3.0, 9.0)))
    y = np.concatenate([np.arange(1.0, 21.0), [1000.0, -900.0]])  # two outliers among 22 values
    qlo, qhi = interval(y, "iqm")
    mlo, mhi = interval(y, "mean")
    assert qlo <= iqm(y) <= qhi and qhi - qlo < 0.1 * (mhi - mlo)  # robust: the outliers barely move it
    assert interval([2.0, 2.0, 2.0]) == (2.0, 2.0) and interval([4.0]) == (4.0, 4.0)


def test_bad_samples_are_refused():
    for bad, msg in (([], "empty"), ([1.0, np.nan], "NaN"), (np.ones((2, 2)), "one-dimensional")):
        with pytest.raises(Exception, match=msg):
            interval(bad)
    with pytest.raises(Exception, match="unknown statistic"):
        interval([1.0, 2.0], "mode")
    with pytest.raises(Exception, match="confidence"):
        interval([1.0, 2.0], confidence=95)


def test_stratified_bootstrap_resamples_runs_within_each_task():
    """Tasks of constant, different scores: a resample that mixed tasks would change the IQM; within-task
    resampling never does, so the interval is the point. With noise, it covers the true IQM."""
    const = np.tile([0.0, 1.0, 5.0, 9.0], (6, 1))  # 6 runs × 4 tasks
    point, lo, hi = stratified_interval(const, "iqm")
    assert point == lo == hi == pytest.approx(iqm(const.ravel()))
    g = np.random.default_rng(1)
    hits = 0
    for _ in range(300):
        x = g.normal([0.0, 1.0, 2.0], 1.0, size=(40, 3))
        p, lo, hi = stratified_interval(x, "mean", n_resamples=500, seed=int(g.integers(2**31)))
        assert p == pytest.approx(x.mean())
        hits += lo <= 1.0 <= hi
    assert 0.90 <= hits / 300 <= 0.99


def test_performance_profile_counts_runs_above_tau_per_task():
    s = np.array([[0.1, 0.5], [0.4, 0.9], [0.7, 0.2]])  # 3 runs × 2 tasks
    prof = performance_profile(s, [0.0, 0.3, 0.6, 1.0])
    by_hand = [np.mean([np.mean(s[:, j] > t) for j in range(2)]) for t in (0.0, 0.3, 0.6, 1.0)]
    np.testing.assert_allclose(prof, by_hand)
    np.testing.assert_allclose(prof, [1.0, (2 / 3 + 2 / 3) / 2, (1 / 3 + 1 / 3) / 2, 0.0])


def test_grouped_profile_counts_per_task_and_its_band_covers_the_true_profile():
    s = np.array([[0.1, 0.5], [0.4, 0.9], [0.7, 0.2]])
    taus = [0.0, 0.3, 0.6, 1.0]
    prof, lo, hi = grouped_profile([s[:, 0], s[:, 1]], taus, n_resamples=200)
    np.testing.assert_allclose(prof, performance_profile(s, taus))  # equal counts: the matrix profile
    assert np.all(lo <= prof + 1e-12) and np.all(prof <= hi + 1e-12)
    # unequal counts weigh tasks, not runs: one run above 0.5 of 1 and 0 of 4 -> (1 + 0) / 2
    prof, _, _ = grouped_profile([np.array([0.9]), np.array([0.1, 0.2, 0.3, 0.4])], [0.5], n_resamples=100)
    assert prof[0] == pytest.approx(0.5)
    with pytest.raises(Exception, match="taus holds NaN"):
        grouped_profile([s[:, 0]], [0.1, np.nan])
    # the band: 300 draws of two normal tasks (20 and 40 runs); the true profile at τ = 0.5 is
    # mean(P(N(0,1) > 0.5), P(N(1,1) > 0.5)); the 95 % band holds it in about 95 % of draws
    g = np.random.default_rng(4)
    truth = (st.norm.sf(0.5) + st.norm.sf(-0.5)) / 2
    hits = 0
    for _ in range(300):
        _, lo, hi = grouped_profile([g.normal(0, 1, 20), g.normal(1, 1, 40)], [0.5], n_resamples=400,
                                    seed=int(g.integers(2**31)))
        hits += lo[0] <= truth <= hi[0]
    assert 0.90 <= hits / 300 <= 0.975  # measured 0.937; (min, max) of the resamples: 0.99


def test_probability_of_improvement_is_the_normalised_mann_whitney_u():
    g = np.random.default_rng(2)
    x, y = g.normal(0.5, 1.0, size=(12, 3)), g.normal(0.0, 1.0, size=(9, 3))
    x[0, 0] = y[0, 0]  # a tie counts one half
    u = [st.mannwhitneyu(x[:, j], y[:, j]).statistic / (12 * 9) for j in range(3)]
    assert probability_of_improvement(x, y) == pytest.approx(np.mean(u))
    assert probability_of_improvement(y, x) == pytest.approx(1 - np.mean(u))
    assert probability_of_improvement(np.ones((3, 1)), np.ones((4, 1))) == 0.5
    with pytest.raises(Exception, match="same tasks"):
        probability_of_improvement(x, y[:, :2])


def test_the_stratified_interval_equals_its_definition_recomputed():
    """The percentile interval of the statistic over resamples that draw each task's runs with replacement:
    recomputed here with the same generator draws."""
    g = np.random.default_rng(5)
    x = g.normal(size=(7, 3)) + np.arange(3)
    point, lo, hi = stratified_interval(x, "mean", n_resamples=400, seed=11)
    idx = np.random.default_rng(11).integers(0, 7, size=(400, 7, 3))
    means = x[idx, np.arange(3)[None, None, :]].reshape(400, -1).mean(axis=1)
    assert point == pytest.approx(x.mean())
    assert (lo, hi) == pytest.approx(tuple(np.quantile(means, [0.025, 0.975])))
    two = np.array([[0.0, 0.0], [1.0, 1.0]])  # every resample's rows come from both runs
    p2, lo2, hi2 = stratified_interval(two, "mean", n_resamples=400)
    assert lo2 <= p2 <= hi2 and lo2 < 0.5 < hi2
    assert stratified_interval(np.ones((1, 3)), "mean") == (1.0, 1.0, 1.0)  # one run per task is a matrix too


def test_intervals_are_reproducible_by_seed_and_their_defaults_are_the_documented_ones():
    x = np.random.default_rng(3).normal(size=30)
    assert interval(x) == interval(x, "mean", confidence=0.95, n_resamples=2000, seed=0) == interval(x)
    assert interval(x, seed=1) != interval(x, seed=2)
    m = np.random.default_rng(4).normal(size=(9, 2))
    assert stratified_interval(m) == stratified_interval(m, "iqm", confidence=0.95, n_resamples=2000, seed=0)
    assert stratified_interval(m, seed=1) != stratified_interval(m, seed=2)


def test_argument_checks_at_their_boundaries():
    x = [1.0, 2.0, 3.0]
    for bad in ({"confidence": 0.0}, {"confidence": 1.0}, {"confidence": 1.5}, {"n_resamples": 99},
                {"n_resamples": 100.0}):
        with pytest.raises(Exception, match="confidence|n_resamples"):
            interval(x, **bad)
        with pytest.raises(Exception, match="confidence|n_resamples"):
            stratified_interval(np.ones((2, 2)) + np.eye(2), **bad)
    assert interval(x, n_resamples=100)[0] <= 2.0
    for bad, msg in ((np.zeros((0, 3)), "scores must be a non-empty"), (np.zeros((3, 0)), "scores must be a non-empty"),
                     (np.zeros((2, 2, 2)), "scores must be"), ([[1.0, np.inf]], "scores holds NaN")):
        with pytest.raises(Exception, match=msg):
            stratified_interval(bad)
    with pytest.raises(Exception, match="unknown statistic 'mode'; expected one of \\['iqm', 'mean'\\]"):
        stratified_interval(np.ones((2, 2)), "mode")
    with pytest.raises(Exception, match="^x holds NaN"):
        probability_of_improvement([[np.nan, 1.0]], [[1.0, 1.0]])
    with pytest.raises(Exception, match="^y holds NaN"):
        probability_of_improvement([[1.0, 1.0]], [[np.nan, 1.0]])
    with pytest.raises(Exception, match="^x must be one-dimensional"):
        interval(np.ones((2, 2)))


def test_a_score_equal_to_tau_does_not_count_as_above_it():
    s = np.array([[0.1, 0.5], [0.4, 0.9], [0.7, 0.2]])
    np.testing.assert_allclose(performance_profile(s, [0.4, 0.5]), [(1 / 3 + 2 / 3) / 2, (1 / 3 + 1 / 3) / 2])


def test_the_interval_is_scipys_percentile_bootstrap_and_a_vector_is_a_one_task_matrix():
    x = np.random.default_rng(6).exponential(size=25)
    ref = st.bootstrap((x,), np.mean, confidence_level=0.9, n_resamples=500, method="percentile",
                       rng=np.random.default_rng(2), vectorized=True).confidence_interval
    assert interval(x, confidence=0.9, n_resamples=500, seed=2) == pytest.approx((ref.low, ref.high))
    bca = st.bootstrap((x,), np.mean, confidence_level=0.9, n_resamples=500, rng=np.random.default_rng(2)
                       ).confidence_interval  # scipy's default method, BCa, gives another interval here
    assert interval(x, confidence=0.9, n_resamples=500, seed=2) != pytest.approx((bca.low, bca.high))
    assert stratified_interval(x, "mean", seed=3) == stratified_interval(x[:, None], "mean", seed=3)


def test_grouped_interval_is_the_stratified_bootstrap_of_the_mean_over_tasks():
    from controlkit.compare.stats import grouped_interval

    rng = np.random.default_rng(3)
    groups = [rng.normal(0, 1, 10), rng.normal(5, 2, 4), rng.integers(0, 2, 7).astype(float)]
    point, lo, hi = grouped_interval(groups, "mean", n_resamples=500, seed=11)
    assert point == pytest.approx(np.mean([g.mean() for g in groups]))  # the mean of the task means
    g = np.random.default_rng(11)  # an independent loop over the same draws
    draws = [g.integers(0, x.size, size=(500, x.size)) for x in groups]
    boot = np.mean([[x[d].mean() for d in dx] for x, dx in zip(groups, draws)], axis=0)
    assert (lo, hi) == pytest.approx(tuple(np.quantile(boot, [0.025, 0.975])), rel=1e-12)
    assert lo < point < hi
    const = grouped_interval([np.ones(3), np.zeros(5)], "mean", n_resamples=200)
    assert const == (0.5, 0.5, 0.5)  # no spread in any task: no width
    from controlkit.core.errors import ShapeError

    with pytest.raises(ShapeError, match="groups is empty"):
        grouped_interval([])
