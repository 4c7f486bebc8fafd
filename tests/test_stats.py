"""Tests for the comparison statistics (nnrl.analysis.stats), by hand.

The paired differences, the paired randomisation test, Holm's procedure and the 5-seed subset
variances on cases small enough to work out on paper, and the test against scipy's own
permutation test where enumerating by hand is too long.
"""

import numpy as np
import pytest
from scipy import stats as scipy_stats

from nnrl.analysis import stats


def test_probability_of_improvement_by_hand():
  # Pairs (a, b): 1>0, 1<2, 2>0, 2=2 (half), 3>0, 3>2 -> (4 + 0.5) / 6.
  estimate = stats.probability_of_improvement([1, 2, 3], [0, 2])
  assert estimate.value == pytest.approx(0.75)
  assert 0.0 <= estimate.low <= estimate.value <= estimate.high <= 1.0


def test_mean_difference_by_hand_and_its_interval():
  estimate = stats.mean_difference([10, 12, 14], [1, 2, 3])
  assert estimate.value == pytest.approx(10.0)
  # Every resample of a lies in [10, 14] and of b in [1, 3]: the interval is inside [7, 13].
  assert 7 <= estimate.low <= 10 <= estimate.high <= 13


def test_paired_differences_by_hand():
  # Seed by seed the differences are 9, 10, 11: every paired resample's mean lies in [9, 11],
  # while resampling the two methods apart reaches 8 and 12 (a 14 with a 2, say).
  paired = stats.mean_difference([10, 12, 14], [1, 2, 3], paired=True)
  apart = stats.mean_difference([10, 12, 14], [1, 2, 3])
  assert paired.value == pytest.approx(10.0)
  assert 9 <= paired.low < 10 < paired.high <= 11
  assert apart.high - apart.low > paired.high - paired.low
  # A failed run (None) takes its seed out of the pair: (14 - 3 + 10 - 1) / 2, not 12 - 3.
  assert stats.mean_difference([10, None, 14], [1, 5, 3], paired=True).value == pytest.approx(10.0)
  assert stats.mean_difference([10, None, 14], [1, 5, 3]).value == pytest.approx(9.0)
  # The difference of variances (ddof=0): var(0, 2, 4) - var(1, 1, 1) = 8/3.
  assert stats.difference([0, 2, 4], [1, 1, 1], "variance", paired=True).value == pytest.approx(8 / 3)
  with pytest.raises(ValueError, match="one score per seed"):
    stats.mean_difference([1, 2], [1, 2, 3], paired=True)


def test_paired_intervals_cover_the_truth_most_of_the_time():
  rng = np.random.default_rng(1)
  covered = 0
  for trial in range(60):
    shared = rng.normal(0, 5, 32)  # what a seed gives both methods
    a, b = shared + rng.normal(2, 1, 32), shared + rng.normal(0, 1, 32)
    estimate = stats.mean_difference(a, b, resamples=2000, seed=trial, paired=True)
    covered += estimate.low <= 2.0 <= estimate.high
    assert estimate.high - estimate.low < 1.5  # unpaired, the shared spread would make it about 5 wide
  assert covered >= 50


def test_interval_covers_the_truth_most_of_the_time():
  rng = np.random.default_rng(0)
  covered = 0
  for trial in range(60):
    a, b = rng.normal(5, 2, 32), rng.normal(3, 2, 32)
    estimate = stats.mean_difference(a, b, resamples=2000, seed=trial)
    covered += estimate.low <= 2.0 <= estimate.high
  assert covered >= 50  # about 95% of 60; a percentile interval runs a little narrow


def test_degenerate_inputs():
  equal = stats.mean_difference([195.0] * 5, [195.0] * 5)
  assert (equal.value, equal.low, equal.high) == (0.0, 0.0, 0.0)
  assert stats.probability_of_improvement([195.0] * 5, [195.0] * 5).value == 0.5
  alone = stats.mean_difference([3.0], [1.0, 2.0])
  assert alone.value == pytest.approx(1.5) and np.isnan(alone.low)
  with pytest.raises(ValueError):
    stats.mean_difference([], [1.0])


def test_sign_flip_test_by_hand():
  # Differences 3, -1, 1 (sum 3): of the 8 sign patterns, 3+1+1, 3-1+1 and 3+1-1 reach a sum of
  # at least 3: p = 3/8.
  assert stats.paired_permutation_p([3, 0, 1], [0, 1, 0]) == pytest.approx(3 / 8)
  # Differences 1, 2, 3 (sum 6): only the observed signs reach it, p = 1/8.
  assert stats.paired_permutation_p([1, 2, 3], [0, 0, 0]) == pytest.approx(1 / 8)
  # Differences 5, -1, 2, 4 (sum 10): only +5+2+4 with +1 or -1 reaches 10: p = 2/16.
  assert stats.paired_permutation_p([5, 0, 2, 4], [0, 1, 0, 0]) == pytest.approx(2 / 16)
  # The other direction: a sum of at most -10 is the mirror image.
  assert stats.paired_permutation_p([0, 1, 0, 0], [5, 0, 2, 4], alternative="less") == pytest.approx(2 / 16)
  # All differences 2 (n = 3): only the identity reaches it, p = 1/8; in the wrong direction every pattern does.
  assert stats.paired_permutation_p([3, 4, 5], [1, 2, 3]) == pytest.approx(1 / 8)
  assert stats.paired_permutation_p([3, 4, 5], [1, 2, 3], alternative="less") == 1.0
  # No difference at all: p = 1; a failed run's seed is left out; no seed at all: NaN.
  assert stats.paired_permutation_p([5, 5, 5], [5, 5, 5]) == 1.0
  assert stats.paired_permutation_p([3, None, 0, 1], [0, 9, 1, 0]) == pytest.approx(3 / 8)
  assert np.isnan(stats.paired_permutation_p([None], [1.0]))
  with pytest.raises(ValueError, match="alternative"):
    stats.paired_permutation_p([1], [0], alternative="two-sided")


def _scipy_sign_flip(a, b, statistic, exact: bool):
  result = scipy_stats.permutation_test(
      (np.asarray(a, float), np.asarray(b, float)), lambda x, y, axis: statistic(x, axis) - statistic(y, axis),
      permutation_type="samples", alternative="greater", vectorized=True,
      n_resamples=np.inf if exact else 200_000, rng=np.random.default_rng(5))
  return result.pvalue


@pytest.mark.parametrize("statistic", ["mean", "variance"])
def test_the_paired_test_is_scipys_paired_permutation_test(statistic):
  rng = np.random.default_rng(3)
  shared = rng.normal(50, 20, 12)
  a, b = shared + rng.normal(3, 4 if statistic == "mean" else 9, 12), shared + rng.normal(0, 4, 12)
  numpy_statistic = np.mean if statistic == "mean" else np.var
  # 12 seeds: every one of the 4,096 swaps, the same set as scipy's exact test.
  assert stats.paired_permutation_p(a, b, statistic) == pytest.approx(_scipy_sign_flip(a, b, numpy_statistic, True))
  # 32 seeds: 100,000 random swaps against scipy's 200,000: equal to within their Monte-Carlo noise.
  shared = rng.normal(50, 20, 32)
  a, b = shared + rng.normal(1.2, 4, 32), shared + rng.normal(0, 4, 32)
  ours, theirs = stats.paired_permutation_p(a, b, statistic), _scipy_sign_flip(a, b, numpy_statistic, False)
  assert 0.001 < theirs < 0.5 and ours == pytest.approx(theirs, abs=4 * np.sqrt(theirs / 100_000) + 1e-4)


def test_holm_by_hand():
  # Sorted: 0.005 x 4 = 0.02, 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 = 0.04 -> made non-decreasing: 0.06.
  adjusted, rejected = stats.holm([0.01, 0.04, 0.03, 0.005])
  np.testing.assert_allclose(adjusted, [0.03, 0.06, 0.06, 0.02])
  assert rejected.tolist() == [True, False, False, True]
  # Every p-value small enough: 0.001 x 3, 0.02 x 2 = 0.04, 0.03 x 1 -> 0.04; all three rejected.
  adjusted, rejected = stats.holm([0.03, 0.001, 0.02])
  np.testing.assert_allclose(adjusted, [0.04, 0.003, 0.04])
  assert rejected.all()
  # Bonferroni would reject 0.012 (x 3 = 0.036) alone; Holm then tests 0.02 x 2 = 0.04: also rejected.
  assert stats.holm([0.012, 0.02, 0.5])[1].tolist() == [True, True, False]
  # A test without data counts in the family and is never rejected; products are capped at 1.
  adjusted, rejected = stats.holm([0.01, float("nan"), 0.9])
  np.testing.assert_allclose(adjusted, [0.03, np.nan, 1.0])
  assert rejected.tolist() == [True, False, False]


def test_subset_variances_by_hand():
  # Six seeds, five of them 0: one 5-subset has variance 0, the five others (one 10 in five) 16.
  variances = stats.subset_variances([0, 0, 0, 0, 0, 10])
  assert sorted(variances.tolist()) == [0.0] + [16.0] * 5
  assert len(stats.subset_variances(np.arange(32.0))) == 201_376  # C(32, 5): every subset
  assert len(stats.subset_variances([1.0, None, 2.0, 3.0, 4.0])) == 0  # fewer than 5 scored seeds
  drawn = stats.subset_variances(np.arange(64.0), limit=5000)  # C(64, 5) = 7.6 million: drawn at random
  assert len(drawn) == 5000 and drawn.min() > 0  # 5 distinct seeds: never a zero variance
