"""hip_jax.report.analysis: IQM, mean, median and stratified bootstrap CIs against direct
computations."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from hip_jax.report import analysis


def _trimmed_mean_direct(x):
    """Closed form of rliable's IQM: sort, drop floor(n/4) at each end, average the rest."""
    x = np.sort(np.ravel(np.asarray(x, np.float64)))
    k = int(np.floor(0.25 * x.size))
    return float(np.mean(x[k : x.size - k]))


def test_iqm_matches_closed_form_trimmed_mean():
    assert analysis.iqm([7, 0, 3, 1, 6, 2, 5, 4]) == 3.5  # middle four of 0..7
    assert analysis.iqm(np.arange(10.0)) == 4.5  # drops 2 each end: mean of 2..7
    assert analysis.iqm([-1e9, 1.0, 2.0, 1e9]) == 1.5  # outliers trimmed
    rng = np.random.default_rng(0)
    for n in range(1, 14):
        x = rng.standard_normal(n) * 10
        assert analysis.iqm(x) == pytest.approx(_trimmed_mean_direct(x), rel=1e-12, abs=1e-12)
    grid = rng.standard_normal((6, 3))  # [seeds, tasks] is flattened
    assert analysis.iqm(grid) == pytest.approx(_trimmed_mean_direct(grid), rel=1e-12)
    assert analysis.mean(grid) == pytest.approx(float(np.mean(grid)), rel=1e-12)
    assert analysis.median(grid) == float(np.median(grid))


def test_constant_scores_give_degenerate_intervals():
    for stat in analysis.STATISTICS:
        est = analysis.interval_estimate(np.full(8, 2.5), stat, reps=300, seed=1)
        assert (est.point, est.low, est.high) == (2.5, 2.5, 2.5)
    # A single seed: every resample is that seed.
    assert analysis.bootstrap_ci([4.0], "mean", reps=50) == (4.0, 4.0)


def test_bootstrap_is_stratified_by_task():
    # Task A scores 0 on every seed, task B 100: resampling seeds within each task keeps the mean
    # at exactly 50, while pooled resampling of all 16 scores would spread it.
    scores = np.stack([np.zeros(8), np.full(8, 100.0)], axis=1)
    assert analysis.bootstrap_ci(scores, "mean", reps=500, seed=0) == (50.0, 50.0)
    pooled = analysis.bootstrap_ci(scores.ravel(), "mean", reps=500, seed=0)
    assert pooled[1] - pooled[0] > 20.0


def test_seed_reproducibility_and_generator_argument():
    x = np.random.default_rng(5).standard_normal(12)
    a = analysis.bootstrap_ci(x, "iqm", reps=400, seed=123)
    assert a == analysis.bootstrap_ci(x, "iqm", reps=400, seed=123)
    assert a == analysis.bootstrap_ci(x, "iqm", reps=400, seed=np.random.default_rng(123))
    assert a != analysis.bootstrap_ci(x, "iqm", reps=400, seed=124)
    low, high = a
    assert low < analysis.iqm(x) < high


def test_matches_scipy_bootstrap_percentile_interval_on_the_mean():
    x = np.random.default_rng(7).normal(3.0, 2.0, size=30)
    reps = 20000
    ours = analysis.bootstrap_ci(x, "mean", reps=reps, seed=0)
    ref = scipy.stats.bootstrap(
        (x,),
        np.mean,
        n_resamples=reps,
        method="percentile",
        confidence_level=0.95,
        random_state=np.random.default_rng(1),
    ).confidence_interval
    width = ref.high - ref.low
    assert ours[0] == pytest.approx(ref.low, abs=0.03 * width)
    assert ours[1] == pytest.approx(ref.high, abs=0.03 * width)


def test_interval_covers_true_centre_about_95_percent_of_trials():
    """Repeated experiments with 40 seeds from N(1, 2^2): the 95% CI of the mean and of the IQM
    (which for a symmetric law estimates the same centre) should cover 1 in ~95% of trials; the
    percentile bootstrap under-covers slightly for small samples, hence the tolerant bound."""
    rng = np.random.default_rng(2024)
    trials, covered = 200, {"mean": 0, "iqm": 0}
    for _ in range(trials):
        x = rng.normal(1.0, 2.0, size=40)
        for stat in covered:
            low, high = analysis.bootstrap_ci(x, stat, reps=500, seed=rng)
            covered[stat] += low <= 1.0 <= high
    for stat, hits in covered.items():
        assert 0.88 <= hits / trials <= 0.99, (stat, hits / trials)


def test_callable_statistic():
    x = np.array([1.0, 5.0, 3.0, 9.0])
    est = analysis.interval_estimate(x, np.max, reps=300, seed=0)
    assert est.point == 9.0 and est.high == 9.0 and 1.0 <= est.low <= 9.0


def test_learning_curve_uses_available_seeds_per_point():
    rng = np.random.default_rng(0)
    scores = rng.normal(size=(5, 6)) + np.arange(6)
    scores[3:, 4] = np.nan  # two seeds stopped early
    scores[1:, 5] = np.nan  # only seed 0 reached the last point
    scores = np.concatenate([scores, np.full((5, 1), np.nan)], axis=1)  # nobody reached it
    curve = analysis.learning_curve(scores, "iqm", reps=300, seed=0)
    assert curve.n_seeds.tolist() == [5, 5, 5, 5, 3, 1, 0]
    for j in range(6):
        column = scores[~np.isnan(scores[:, j]), j]
        assert curve.point[j] == pytest.approx(_trimmed_mean_direct(column), rel=1e-12)
        assert column.min() <= curve.low[j] <= curve.point[j] <= curve.high[j] <= column.max()
    assert curve.low[5] == curve.high[5] == scores[0, 5]
    assert np.isnan(curve.point[6]) and np.isnan(curve.low[6]) and np.isnan(curve.high[6])


def test_final_table_and_markdown():
    scores = {"hip": [10.0, 12.0, 11.0, 13.0], "dreamer": [5.0, 5.0, 5.0, 5.0]}
    rows = analysis.final_table(scores, reps=300, seed=0)
    assert [r["agent"] for r in rows] == ["hip", "dreamer"]
    hip, dreamer = rows
    assert hip["n_seeds"] == 4 and hip["iqm"] == 11.5 and hip["mean"] == 11.5
    assert hip["median"] == 11.5 and hip["iqm_low"] <= 11.5 <= hip["iqm_high"]
    assert (dreamer["mean_low"], dreamer["mean"], dreamer["mean_high"]) == (5.0, 5.0, 5.0)
    assert rows == analysis.final_table(scores, reps=300, seed=0)
    table = analysis.markdown_table(rows, precision=2)
    lines = table.strip().splitlines()
    assert lines[0] == "| Agent | Seeds | IQM [95% CI] | Mean [95% CI] | Median [95% CI] |"
    assert lines[3] == "| dreamer | 4 | 5.00 [5.00, 5.00] | 5.00 [5.00, 5.00] | 5.00 [5.00, 5.00] |"
    assert lines[2].startswith(f"| hip | 4 | 11.50 [{hip['iqm_low']:.2f}, {hip['iqm_high']:.2f}]")


def test_bad_input_raises_value_error():
    with pytest.raises(ValueError, match="statistic='iqr'.*'iqm', 'mean', 'median'"):
        analysis.bootstrap_ci([1.0, 2.0], "iqr")
    with pytest.raises(ValueError, match="reps=0"):
        analysis.bootstrap_ci([1.0, 2.0], reps=0)
    with pytest.raises(ValueError, match="confidence=1.5"):
        analysis.bootstrap_ci([1.0, 2.0], confidence=1.5)
    with pytest.raises(ValueError, match="shape"):
        analysis.iqm([])
    with pytest.raises(ValueError, match="non-finite"):
        analysis.iqm([1.0, np.nan])
    with pytest.raises(ValueError, match="seeds, points"):
        analysis.learning_curve([1.0, 2.0])
    with pytest.raises(ValueError, match="empty"):
        analysis.final_table({})
    with pytest.raises(ValueError, match="statistic='max'"):
        analysis.final_table({"a": [1.0]}, statistics=("max",))
