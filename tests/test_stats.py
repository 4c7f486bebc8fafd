"""Tests for the comparison statistics (nnrl.analysis.stats), by hand."""

import numpy as np
import pytest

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


def test_mann_whitney_p_by_direction():
  assert stats.mann_whitney_p([10, 11, 12, 13, 14], [1, 2, 3, 4, 5]) < 0.01
  assert stats.mann_whitney_p([1, 2, 3, 4, 5], [10, 11, 12, 13, 14]) > 0.99
  assert stats.mann_whitney_p([5.0] * 4, [5.0] * 4) == 1.0
