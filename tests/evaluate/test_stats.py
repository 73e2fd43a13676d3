"""evaluate.stats on small samples with known answers, and bootstrap coverage on simulated data."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as scipy_stats

from evaluate.stats import (
    align_pairs,
    bootstrap_mean_ci,
    bootstrap_resample_means,
    paired_comparison,
    sign_test_p,
    summarize,
    wilcoxon_p,
    wilson_interval,
    win_rate,
)


def test_two_point_sample_interval_is_known():
    # resample means of [0, 10] are 0, 5, 10 with probabilities 1/4, 1/2, 1/4
    ci = bootstrap_mean_ci([0.0, 10.0], np.random.default_rng(1), n_resamples=4000)
    assert ci.mean == 5.0 and ci.n == 2
    assert (ci.low, ci.high) == (0.0, 10.0)
    means = bootstrap_resample_means([0.0, 10.0], np.random.default_rng(1), 4000)
    shares = [np.mean(means == v) for v in (0.0, 5.0, 10.0)]
    assert shares == pytest.approx([0.25, 0.5, 0.25], abs=0.03)


def test_percentile_interval_matches_its_definition():
    x = np.array([3.0, 7.0, 1.0, 9.0, 4.0, 4.0, 12.0])
    ci = bootstrap_mean_ci(x, np.random.default_rng(5), n_resamples=500)
    idx = np.random.default_rng(5).integers(0, x.size, size=(500, x.size))
    low, high = np.quantile(x[idx].mean(axis=1), [0.025, 0.975])
    assert (ci.low, ci.high) == (pytest.approx(low), pytest.approx(high))
    assert ci.low < x.mean() < ci.high


def test_large_sample_is_resampled_in_blocks():
    x = np.random.default_rng(0).normal(size=50_000)
    means = bootstrap_resample_means(x, np.random.default_rng(1), n_resamples=200)
    assert means.shape == (200,)
    assert np.std(means) == pytest.approx(x.std() / math.sqrt(x.size), rel=0.25)


def test_same_generator_seed_same_interval():
    x = [1.0, 5.0, 2.0, 8.0]
    a = bootstrap_mean_ci(x, np.random.default_rng(3), 300)
    b = bootstrap_mean_ci(x, np.random.default_rng(3), 300)
    assert a == b


def test_bootstrap_interval_covers_the_true_mean_about_95_percent():
    rng = np.random.default_rng(2026)
    true_mean, repeats, hits = 40.0, 300, 0
    for _ in range(repeats):
        sample = rng.normal(true_mean, 12.0, size=40)
        ci = bootstrap_mean_ci(sample, rng, n_resamples=1000)
        hits += ci.low <= true_mean <= ci.high
    assert 0.90 <= hits / repeats <= 0.99


def test_constant_sample_has_a_degenerate_interval():
    ci = bootstrap_mean_ci([0.1] * 7, np.random.default_rng(0))
    assert (ci.mean, ci.low, ci.high) == (0.1, 0.1, 0.1)


def test_bad_samples_are_rejected():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="empty"):
        bootstrap_mean_ci([], rng)
    with pytest.raises(ValueError, match="NaN"):
        summarize([1.0, math.nan], rng)
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_mean_ci([1.0, 2.0], rng, confidence=95)


def test_summary():
    s = summarize([2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0], np.random.default_rng(0), n_resamples=2000)
    assert (s.n, s.mean, s.median) == (8, 5.0, 4.5)
    assert s.std == pytest.approx(2.13808993529939)  # sample standard deviation, ddof=1
    assert s.ci_low < 5.0 < s.ci_high
    single = summarize([3.0], np.random.default_rng(0))
    assert (single.mean, single.ci_low, single.ci_high, single.std) == (3.0, 3.0, 3.0, 0.0)


def test_identical_policies_differ_by_exactly_zero():
    scores = np.random.default_rng(4).normal(50, 10, size=20)
    c = paired_comparison(scores, scores.copy(), np.random.default_rng(0))
    assert (c.mean_difference, c.ci_low, c.ci_high) == (0.0, 0.0, 0.0)
    assert c.sign_test_p == 1.0 and c.wilcoxon_p == 1.0
    assert (c.n, c.n_positive, c.n_negative, c.n_zero) == (20, 0, 0, 20)


def test_sign_and_wilcoxon_match_hand_values():
    baseline = np.array([10.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    candidate = baseline + np.array([1.0, 2.0, -0.5, 3.0, 4.0, 0.0])
    c = paired_comparison(baseline, candidate, np.random.default_rng(0), n_resamples=2000)
    assert c.mean_difference == pytest.approx(9.5 / 6)
    assert (c.n_positive, c.n_negative, c.n_zero) == (4, 1, 1)
    # sign test: 4 of 5 non-zero positive: 2 * (C(5,0) + C(5,1)) / 2^5
    assert c.sign_test_p == pytest.approx(2 * 6 / 32)
    # Wilcoxon, zero dropped: |d| ranks 1..5, W- = 1 (the -0.5); P(W <= 1) = 2/32, two-sided 4/32
    assert c.wilcoxon_p == pytest.approx(4 / 32)


def test_wilcoxon_matches_scipy_on_a_larger_sample():
    d = np.random.default_rng(9).normal(0.8, 2.0, size=30)
    assert wilcoxon_p(d) == pytest.approx(scipy_stats.wilcoxon(d).pvalue)
    assert sign_test_p(d) == pytest.approx(scipy_stats.binomtest(int((d > 0).sum()), 30).pvalue)


def test_single_nonzero_difference_is_not_significant():
    assert sign_test_p([0.0, 0.0, 3.0]) == 1.0
    assert wilcoxon_p([0.0, 0.0, 3.0]) == 1.0


def test_all_wins_is_significant():
    d = np.arange(1.0, 11.0)
    assert sign_test_p(d) == pytest.approx(2 / 2**10)
    assert wilcoxon_p(d) == pytest.approx(2 / 2**10)


def test_paired_lengths_must_match():
    with pytest.raises(ValueError, match="same length"):
        paired_comparison([1.0, 2.0], [1.0], np.random.default_rng(0))


def test_align_pairs_keeps_common_seeds_in_order():
    keys, a, b = align_pairs({3: 1.0, 1: 2.0, 2: 5.0}, {2: 7.0, 3: 0.0, 9: 4.0})
    assert keys == [2, 3]
    assert a.tolist() == [5.0, 1.0] and b.tolist() == [7.0, 0.0]


@pytest.mark.parametrize("k,n,low,high", [
    (8, 10, 0.4901625, 0.9433178),
    (5, 10, 0.2365931, 0.7634069),
    (0, 10, 0.0, 0.2775328),
    (10, 10, 0.7224672, 1.0),
])
def test_wilson_interval_known_values(k, n, low, high):
    assert wilson_interval(k, n) == (pytest.approx(low, abs=1e-6), pytest.approx(high, abs=1e-6))


def test_win_rate_counts_draws_half():
    w = win_rate(wins=6, n=10, draws=4)
    assert w.rate == 0.8
    assert (w.low, w.high) == (pytest.approx(0.4901625, abs=1e-6), pytest.approx(0.9433178, abs=1e-6))
    assert math.isnan(win_rate(0, 0).rate)
    with pytest.raises(ValueError, match="wins"):
        win_rate(wins=8, n=10, draws=3)


def _sign_test_by_hand(pos: int, neg: int) -> float:
    n, k = pos + neg, min(pos, neg)
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n) if n else 1.0


small_scores = st.lists(st.integers(-30, 30).map(float), min_size=1, max_size=25)


@settings(max_examples=60, deadline=None)
@given(small_scores, small_scores)
def test_sign_test_matches_the_binomial_sum(a, b):
    n = min(len(a), len(b))
    d = np.array(b[:n]) - np.array(a[:n])
    assert sign_test_p(d) == pytest.approx(_sign_test_by_hand(int((d > 0).sum()), int((d < 0).sum())))


@settings(max_examples=40, deadline=None)
@given(small_scores)
def test_identical_samples_always_compare_equal(scores):
    c = paired_comparison(scores, list(scores), np.random.default_rng(0), n_resamples=50)
    assert (c.mean_difference, c.ci_low, c.ci_high, c.sign_test_p, c.wilcoxon_p) == (0.0, 0.0, 0.0, 1.0, 1.0)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 200), st.integers(1, 200))
def test_wilson_interval_contains_the_rate(k, n):
    k = min(k, n)
    low, high = wilson_interval(k, n)
    assert 0.0 <= low <= k / n <= high <= 1.0
