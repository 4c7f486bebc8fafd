"""The estimators of table.md and study.md (nnrl.analysis.estimators) against rliable and by hand.

The reference values were computed once, in a throwaway virtual environment (never a
dependency of nnrl), with rliable 1.2.0, arch 7.2.0, pandas 2.3.3, numpy 2.4.6, scipy 1.17.1:

  from rliable import library as rly, metrics
  rly.get_interval_estimates({k: s}, lambda x: np.array([metrics.aggregate_iqm(x),
                             metrics.aggregate_mean(x)]), reps=50000)          # for X and A
  rly.get_interval_estimates({k: [x, y]}, metrics.probability_of_improvement, reps=50000)  # X,Y; A,B
  rly.create_performance_profile({"B": B, "X": X}, [20.0, 25.0, 30.0, 40.0], reps=50000)
  rly.StratifiedBootstrap(x, y).conf_int(lambda x, y: metrics.aggregate_mean(x) - metrics.aggregate_mean(y),
                                         reps=50000, method="percentile")   # paired: A,B; C,A
  # (and np.mean(np.var(x, axis=0)) - np.mean(np.var(y, axis=0)) for the difference of variances)

(percentile intervals, 95%; the data below are the arrays given to it). The point estimates
must agree exactly; the intervals are Monte-Carlo estimates on both sides (rliable's
arch bootstrap and ours draw different resamples), so they agree to within its noise.
"""

import hypothesis
import hypothesis.strategies as st
import numpy as np
import pytest
import scipy.stats

from nnrl.analysis import estimators as ag

X = np.array([[43.0, 5.0, 32.0], [17.0, 28.0, 51.0], [6.0, 92.0, 127.0], [13.0, 52.0, 16.0], [30.0, 37.0, 17.0],
              [48.0, 11.0, 49.0], [45.0, 40.0, 38.0], [25.0, 13.0, 9.0], [35.0, 27.0, 85.0], [74.0, 18.0, 36.0]])
Y = np.array([[13.0, 14.0, 40.0], [24.0, 25.0, 16.0], [40.0, 22.0, 37.0], [20.0, 29.0, 59.0], [41.0, 42.0, 36.0],
              [5.0, 19.0, 47.0], [6.0, 20.0, 3.0], [22.0, 9.0, 7.0]])
A = np.array([22.6, 21.3, 22.8, 19.9, 24.3, 18.7, 20.2, 18.9, 24.6, 22.1, 18.1, 19.1, 18.8, 18.5, 18.1, 24.6, 21.1,
              19.4, 20.8, 19.2, 18.7, 21.7, 19.6, 23.6, 25.4, 19.3, 21.6, 20.1, 22.7, 19.1, 19.6, 20.5])[:, None]
B = np.array([30.1, 30.1, 25.4, 24.3, 27.1, 33.6, 26.3, 36.1, 22.1, 24.6, 33.3, 26.2, 31.9, 23.6, 24.0, 23.3, 35.2,
              22.2, 27.6, 27.9, 23.9, 25.1, 31.3, 24.0, 26.8, 26.1, 20.7, 30.1, 40.7, 25.2, 49.5, 22.6])[:, None]
TAUS = [20.0, 25.0, 30.0, 40.0]
# C: A plus a small per-seed change, so that C and A are paired by seed (a paired interval is narrow).
C = A + np.array([0.4, -0.3, 1.1, 0.2, 0.9, -0.5, 0.3, 0.7, 1.2, 0.1, -0.2, 0.6, 0.8, 0.5, -0.1, 1.0, 0.3,
                  0.2, 0.9, -0.4, 0.6, 0.7, 0.1, 0.5, 1.3, -0.2, 0.4, 0.8, 0.0, 0.3, 0.6, 0.2])[:, None]

# rliable's output: (point, [low, high]).
RLIABLE = {
    ("iqm", "X"): (32.25, (24.0625, 41.125)),
    ("mean", "X"): (37.3, (28.4, 47.3)),
    ("iqm", "A"): (20.34375, (19.56875, 21.38125)),
    ("mean", "A"): (20.78125, (20.0875, 21.521875)),
    ("poi", "XY"): (0.6333333333333334, (0.4770833333333333, 0.7791666666666667)),
    ("poi", "AB"): (0.06591796875, (0.0205078125, 0.12890625)),
}
RLIABLE_PROFILES = {
    "B": ([1.0, 0.65625, 0.34375, 0.0625], [1.0, 0.5, 0.1875, 0.0], [1.0, 0.8125, 0.5, 0.15625]),
    "X": ([2 / 3, 0.6333333333333333, 0.5333333333333333, 1 / 3], [0.5, 0.4666666666666667, 0.36666666666666664, 1 / 6],
          [0.8333333333333334, 0.8, 0.7, 0.5]),
}
# rliable's StratifiedBootstrap over two arrays (one draw of runs for both): (point, [low, high]).
RLIABLE_PAIRED = {
    ("mean", "AB"): (-7.371875, (-9.803125, -5.171875)),
    ("variance", "AB"): (-31.333466796875, (-61.039275390625, -8.28134765625)),
    ("mean", "CA"): (0.40625, (0.24375, 0.565625)),
    ("variance", "CA"): (1.2701953125, (0.43591455078125, 2.0971904296875)),
}
DATA = {"X": (X,), "A": (A,), "XY": (X, Y), "AB": (A, B), "CA": (C, A)}
STATISTICS = {"iqm": ag.iqm, "mean": ag.mean, "poi": ag.probability_of_improvement}


@pytest.mark.parametrize("key", list(RLIABLE), ids=lambda k: "-".join(k))
def test_against_rliable(key):
  name, data = key
  point, (low, high) = RLIABLE[key]
  scores = DATA[data]
  got = ag.estimate(STATISTICS[name], *scores, reps=20_000)
  assert got.value == pytest.approx(point, abs=1e-12)
  # Interval noise: a few percent of the interval's width (the endpoints sit on a lattice of
  # attainable values, e.g. multiples of 1/32 for a mean of 32 runs at one decimal).
  width = high - low
  assert got.low == pytest.approx(low, abs=0.06 * width)
  assert got.high == pytest.approx(high, abs=0.06 * width)


@pytest.mark.parametrize("key", list(RLIABLE_PAIRED), ids=lambda k: "-".join(k))
def test_paired_against_rliable(key):
  name, data = key
  point, (low, high) = RLIABLE_PAIRED[key]
  statistic = {"mean": ag.mean_difference, "variance": ag.variance_difference}[name]
  got = ag.estimate(statistic, *DATA[data], reps=20_000, paired=True)
  assert got.value == pytest.approx(point, abs=1e-9)
  width = high - low
  assert got.low == pytest.approx(low, abs=0.06 * width) and got.high == pytest.approx(high, abs=0.06 * width)
  if data == "CA":  # resampled apart, C - A's interval is several times wider: pairing matters here
    apart = ag.estimate(statistic, *DATA[data], reps=5000)
    assert apart.high - apart.low > 3 * width


def test_against_rliable_itself_where_it_imports():
  # rliable 1.2.0 imports with arch 7.2.0 and pandas < 3 (pip install rliable==1.2.0 'pandas<3'); not a
  # dependency of nnrl (README, statistics): skipped where it is not installed.
  library = pytest.importorskip("rliable.library")
  metrics = pytest.importorskip("rliable.metrics")
  difference = lambda x, y: metrics.aggregate_mean(x) - metrics.aggregate_mean(y)
  theirs = library.StratifiedBootstrap(C, A, random_state=np.random.RandomState(0)).conf_int(
      difference, reps=20_000, method="percentile", size=0.95).ravel()
  ours = ag.estimate(ag.mean_difference, C, A, reps=20_000, paired=True)
  width = theirs[1] - theirs[0]
  assert ours.value == pytest.approx(difference(C, A))
  assert ours.low == pytest.approx(theirs[0], abs=0.06 * width)
  assert ours.high == pytest.approx(theirs[1], abs=0.06 * width)
  intervals = library.get_interval_estimates({"X": X}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=20_000)[1]
  low, high = intervals["X"][:, 0]
  got = ag.estimate(ag.iqm, X, reps=20_000)
  assert got.low == pytest.approx(low, abs=0.06 * (high - low))
  assert got.high == pytest.approx(high, abs=0.06 * (high - low))


@pytest.mark.parametrize("name", list(RLIABLE_PROFILES))
def test_performance_profile_against_rliable(name):
  scores = {"B": B, "X": X}[name]
  point, low, high = ag.interval_estimate(lambda s: ag.score_distribution(s, TAUS), scores, reps=20_000)
  want_point, want_low, want_high = map(np.asarray, RLIABLE_PROFILES[name])
  np.testing.assert_allclose(point, want_point, atol=1e-12)
  # A share of 30 (or 32) runs moves in steps of 1/30 (1/32): at most one step apart.
  np.testing.assert_allclose(low, want_low, atol=1 / 29)
  np.testing.assert_allclose(high, want_high, atol=1 / 29)


def test_iqm_by_hand():
  # 8 runs: the lowest 2 and the highest 2 are cut, the mean of 3, 4, 5, 6 is left.
  assert ag.iqm(np.array([[8.0], [1.0], [7.0], [2.0], [6.0], [3.0], [5.0], [4.0]])) == 4.5
  # Over every run of every task (rliable's aggregate_iqm flattens): 1..8 in two tasks.
  assert ag.iqm(np.arange(1.0, 9.0).reshape(4, 2)) == 4.5
  # An outlier moves the mean, not the IQM.
  assert ag.iqm(np.array([[1.0], [2.0], [3.0], [1000.0]])) == 2.5
  assert ag.mean(np.array([[1.0, 10.0], [3.0, 30.0]])) == 11.0


@pytest.mark.filterwarnings("ignore:Mean of empty slice", "ignore:invalid value encountered")  # a cut of 0.5, even n
@hypothesis.settings(max_examples=200, deadline=None)
@hypothesis.given(batch=st.integers(1, 4), cases=st.integers(1, 40), distinct=st.sampled_from([3, 1000, 0]),
                  cut=st.sampled_from([0.0, 0.1, 0.25, 0.4, 0.5]), seed=st.integers(0, 2**31 - 1))
def test_trim_mean_is_scipys_bit_for_bit(batch, cases, distinct, cut, seed):
  # nnrl's copy of scipy.stats.trim_mean (what rliable's IQM calls), with many ties or none.
  rng = np.random.default_rng(seed)
  a = rng.integers(0, distinct, (batch, cases)).astype(float) if distinct else rng.normal(0, 1e3, (batch, cases))
  want = scipy.stats.trim_mean(a, proportiontocut=cut, axis=-1)
  got = ag.trim_mean(a, cut)
  assert got.dtype == want.dtype and got.shape == want.shape
  np.testing.assert_array_equal(got, want, strict=True)


@pytest.mark.filterwarnings("ignore:One or more sample arguments is too small")  # scipy, on the empty case
def test_trim_mean_of_nothing_and_a_cut_over_half_are_scipys():
  assert np.isnan(ag.trim_mean(np.zeros((0,)), 0.25)) and np.isnan(scipy.stats.trim_mean(np.zeros((0,)), 0.25))
  for trim in (lambda a: ag.trim_mean(a, 0.75), lambda a: scipy.stats.trim_mean(a, 0.75, axis=-1)):
    with pytest.raises(ValueError):
      trim(np.arange(4.0))


def test_probability_of_improvement_by_hand():
  # Pairs (x, y): 1 loses twice, 2 ties twice (1/2 each), 3 wins twice: (0 + 1 + 2) / 6.
  assert ag.probability_of_improvement(np.array([[1.0], [2.0], [3.0]]), np.array([[2.0], [2.0]])) == 0.5
  assert ag.probability_of_improvement(np.array([[3.0], [4.0]]), np.array([[1.0], [2.0]])) == 1.0
  assert ag.probability_of_improvement(np.array([[1.0], [2.0]]), np.array([[3.0], [4.0]])) == 0.0
  # Identical runs (two collapsed policies): 1/2, as rliable's special case gives.
  same = np.array([[18.0], [18.0], [19.0]])
  assert ag.probability_of_improvement(same, same) == 0.5
  # Averaged over tasks: task 0 gives 1, task 1 gives 0.
  assert ag.probability_of_improvement(np.array([[2.0, 0.0]]), np.array([[1.0, 1.0]])) == 0.5


def test_score_distribution_by_hand():
  # Strictly above each threshold, as rliable's score_distributions.
  np.testing.assert_array_equal(ag.score_distribution(np.array([[1.0], [2.0], [3.0], [4.0]]), [0.0, 2.0, 4.0]),
                                [1.0, 0.5, 0.0])


def test_intervals_cover_the_point_and_repeat_with_the_seed():
  first = ag.estimate(ag.iqm, A, reps=2000, seed=3)
  assert first.low <= first.value <= first.high
  assert ag.estimate(ag.iqm, A, reps=2000, seed=3) == first
  difference = ag.estimate(ag.mean_difference, A, B, reps=2000)
  assert difference.value == pytest.approx(A.mean() - B.mean())
  assert difference.high < 0  # A is clearly lower


def test_one_run_has_no_interval_and_empty_scores_are_refused():
  one = ag.estimate(ag.mean, np.array([[5.0]]))
  assert one.value == 5.0 and np.isnan(one.low) and np.isnan(one.high)
  assert one.format() == "5.00"
  with pytest.raises(ValueError, match="at least one"):
    ag.estimate(ag.mean, np.zeros((0, 1)))
  np.testing.assert_array_equal(ag.runs_column([1.0, None, 3.0]), [[1.0], [3.0]])
