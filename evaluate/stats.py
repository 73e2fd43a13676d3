"""Statistics for comparing policies on the same seeds: bootstrap intervals, paired tests, win rates.

Every interval here is two-sided at ``confidence`` (default 0.95). The
bootstrap draws its resamples from an injected ``np.random.Generator`` so a
report is reproducible from its seed. Scores are whatever the caller passes
(usually final game scores [points]); the functions only assume real numbers.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from scipy import stats as scipy_stats

DEFAULT_RESAMPLES = 10_000
# resamples are drawn in blocks so that a large sample never needs a huge index matrix
_MAX_BLOCK_ELEMENTS = 4_000_000

K = TypeVar("K", bound=Hashable)


@dataclass(frozen=True)
class MeanInterval:
    """A sample mean and its percentile-bootstrap confidence interval (same unit as the sample)."""

    mean: float
    low: float
    high: float
    confidence: float
    n: int


@dataclass(frozen=True)
class SampleSummary:
    """Summary of one sample (e.g. the final scores of one policy over its episodes).

    ``mean``, ``ci_low``, ``ci_high``, ``median`` and ``std`` share the sample's unit;
    ``std`` is the sample standard deviation (ddof=1; 0 for a single value).
    """

    n: int
    mean: float
    ci_low: float
    ci_high: float
    median: float
    std: float
    confidence: float


@dataclass(frozen=True)
class PairedComparison:
    """Candidate minus baseline over aligned pairs (same seed, same position in both samples).

    ``mean_difference`` and its interval are in the samples' unit; a positive value
    means the candidate scored more. ``sign_test_p`` is the exact two-sided sign
    test over the non-zero differences; ``wilcoxon_p`` is scipy's two-sided
    Wilcoxon signed-rank test with zero differences dropped. Both are 1 when
    every difference is zero.
    """

    n: int
    mean_difference: float
    ci_low: float
    ci_high: float
    confidence: float
    n_positive: int
    n_negative: int
    n_zero: int
    sign_test_p: float
    wilcoxon_p: float


@dataclass(frozen=True)
class WinRate:
    """Share of matches won, with its Wilson score interval; a draw counts as half a win."""

    wins: int
    draws: int
    n: int
    rate: float
    low: float
    high: float
    confidence: float


def _as_sample(values: Sequence[float] | np.ndarray, name: str = "sample") -> np.ndarray:
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise ValueError(f"{name} is empty: at least one value is needed")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return x


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")


def bootstrap_resample_means(
    values: Sequence[float] | np.ndarray, rng: np.random.Generator, n_resamples: int = DEFAULT_RESAMPLES
) -> np.ndarray:
    """Means of ``n_resamples`` resamples (with replacement, same size) of ``values``; shape (n_resamples,)."""
    x = _as_sample(values)
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be at least 1, got {n_resamples}")
    n = x.size
    block = max(1, _MAX_BLOCK_ELEMENTS // n)
    means = np.empty(n_resamples)
    for start in range(0, n_resamples, block):
        stop = min(n_resamples, start + block)
        idx = rng.integers(0, n, size=(stop - start, n))
        means[start:stop] = x[idx].mean(axis=1)
    return means


def bootstrap_mean_ci(
    values: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = 0.95,
) -> MeanInterval:
    """Percentile-bootstrap interval of the mean of ``values``.

    A constant sample (including a single value) has the degenerate interval
    [value, value], computed without resampling so that rounding cannot put
    the mean outside it.
    """
    _check_confidence(confidence)
    x = _as_sample(values)
    mean = float(x.mean())
    if np.ptp(x) == 0.0:
        c = float(x[0])
        return MeanInterval(c, c, c, confidence, int(x.size))
    means = bootstrap_resample_means(x, rng, n_resamples)
    alpha = 1.0 - confidence
    low, high = np.quantile(means, [alpha / 2.0, 1.0 - alpha / 2.0])
    return MeanInterval(mean, float(low), float(high), confidence, int(x.size))


def summarize(
    values: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = 0.95,
) -> SampleSummary:
    """Mean with its bootstrap interval, median, standard deviation and size of one sample."""
    x = _as_sample(values)
    ci = bootstrap_mean_ci(x, rng, n_resamples, confidence)
    std = float(x.std(ddof=1)) if x.size > 1 else 0.0
    return SampleSummary(int(x.size), ci.mean, ci.low, ci.high, float(np.median(x)), std, confidence)


def sign_test_p(differences: Sequence[float] | np.ndarray) -> float:
    """Exact two-sided sign-test p-value of the differences (zeros dropped; 1.0 if none are left)."""
    d = _as_sample(differences, "differences")
    pos, neg = int(np.count_nonzero(d > 0)), int(np.count_nonzero(d < 0))
    if pos + neg == 0:
        return 1.0
    return float(scipy_stats.binomtest(pos, pos + neg, 0.5, alternative="two-sided").pvalue)


def wilcoxon_p(differences: Sequence[float] | np.ndarray) -> float:
    """Two-sided Wilcoxon signed-rank p-value of the differences (zeros dropped; 1.0 if none are left)."""
    d = _as_sample(differences, "differences")
    d = d[d != 0.0]
    if d.size == 0:
        return 1.0
    with warnings.catch_warnings():
        # scipy warns that small samples are imprecise for the normal approximation;
        # the exact method is used there anyway, and the p-value is what we report.
        warnings.simplefilter("ignore", category=UserWarning)
        result = scipy_stats.wilcoxon(d, alternative="two-sided")
    p = float(result.pvalue)
    return 1.0 if math.isnan(p) else min(1.0, p)


def paired_comparison(
    baseline: Sequence[float] | np.ndarray,
    candidate: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = 0.95,
) -> PairedComparison:
    """Compare two aligned samples: element i of both comes from the same seed.

    Returns the mean of ``candidate - baseline`` with its bootstrap interval and
    the sign-test and Wilcoxon p-values. Raises ValueError if the lengths differ.
    """
    a = _as_sample(baseline, "baseline")
    b = _as_sample(candidate, "candidate")
    if a.shape != b.shape:
        raise ValueError(f"paired samples must have the same length: baseline {a.size}, candidate {b.size}")
    d = b - a
    ci = bootstrap_mean_ci(d, rng, n_resamples, confidence)
    return PairedComparison(
        n=int(d.size),
        mean_difference=ci.mean,
        ci_low=ci.low,
        ci_high=ci.high,
        confidence=confidence,
        n_positive=int(np.count_nonzero(d > 0)),
        n_negative=int(np.count_nonzero(d < 0)),
        n_zero=int(np.count_nonzero(d == 0)),
        sign_test_p=sign_test_p(d),
        wilcoxon_p=wilcoxon_p(d),
    )


def align_pairs(baseline: Mapping[K, float], candidate: Mapping[K, float]) -> tuple[list[K], np.ndarray, np.ndarray]:
    """The keys (e.g. seeds) present in both mappings, sorted, with the two aligned value arrays."""
    keys = sorted(set(baseline) & set(candidate))  # type: ignore[type-var]
    a = np.array([baseline[k] for k in keys], dtype=float)
    b = np.array([candidate[k] for k in keys], dtype=float)
    return keys, a, b


def wilson_interval(successes: float, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion ``successes / n``; (0, 1) when ``n`` is 0."""
    _check_confidence(confidence)
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return 0.0, 1.0
    z = float(scipy_stats.norm.ppf(0.5 + confidence / 2.0))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    # at 0 and n successes the bounds are exactly 0 and 1; rounding would leave them a hair inside
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def win_rate(wins: int, n: int, draws: int = 0, confidence: float = 0.95) -> WinRate:
    """Win rate over ``n`` matches (draws count half) with its Wilson interval; rate is NaN when n is 0."""
    if wins < 0 or draws < 0 or wins + draws > n:
        raise ValueError(f"need wins, draws >= 0 and wins + draws <= n, got wins={wins}, draws={draws}, n={n}")
    successes = wins + 0.5 * draws
    low, high = wilson_interval(successes, n, confidence)
    rate = successes / n if n else math.nan
    return WinRate(wins, draws, n, rate, low, high, confidence)
