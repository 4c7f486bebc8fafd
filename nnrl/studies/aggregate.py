"""rliable's estimators in numpy: IQM, mean, probability of improvement, performance profiles.

Scores are ``[runs, tasks]`` arrays as in rliable (Agarwal et al., NeurIPS 2021); a study
has one task per cell, so "stratified" means resampled over seeds within the cell. Every
statistic takes a leading batch axis, ``[B, runs, tasks] -> [B, ...]``, so that
:func:`interval_estimate` evaluates it on all bootstrap resamples at once.

The estimators are those of ``rliable.metrics`` and ``rliable.library`` 1.2.0 (whose
repository is archived, and whose bootstrap, ``arch``, fails to import with pandas 3):

* :func:`iqm`: ``metrics.aggregate_iqm``, the 25% trimmed mean of every score;
* :func:`mean`: ``metrics.aggregate_mean``, the mean over tasks of the mean over runs;
* :func:`probability_of_improvement`: ``metrics.probability_of_improvement``, per task the
  Mann-Whitney U statistic over ``n m`` (ties count 1/2), averaged over tasks;
* :func:`score_distribution`: ``library.score_distributions``, the share of runs scoring
  more than each threshold (a performance profile);
* :func:`interval_estimate`: ``library.get_interval_estimates`` (``StratifiedBootstrap``, or
  ``StratifiedIndependentBootstrap`` for two score arrays), percentile intervals.

The point estimates equal rliable's exactly; the intervals are Monte-Carlo estimates that
agree with rliable's to within the bootstrap's own noise (``tests/test_study_aggregate.py``).

References:
  Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
  NeurIPS 2021.
"""

from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats

# One home for the confidence level, the resample count and the estimate (Table 1's statistics).
from nnrl.analysis.stats import CONFIDENCE, RESAMPLES, Estimate


def iqm(scores: np.ndarray) -> np.ndarray:
  """Interquartile mean of every score: ``[..., runs, tasks] -> [...]``."""
  scores = np.asarray(scores, np.float64)
  return stats.trim_mean(scores.reshape(*scores.shape[:-2], -1), proportiontocut=0.25, axis=-1)


def mean(scores: np.ndarray) -> np.ndarray:
  """Mean over tasks of the mean over runs: ``[..., runs, tasks] -> [...]``."""
  return np.mean(np.mean(np.asarray(scores, np.float64), axis=-2), axis=-1)


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
  """P(X > Y) + P(X = Y) / 2 per task, averaged over tasks: ``[..., n, tasks], [..., m, tasks] -> [...]``."""
  x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
  a, b = x[..., :, None, :], y[..., None, :, :]
  per_task = (a > b).mean(axis=(-3, -2)) + 0.5 * (a == b).mean(axis=(-3, -2))
  return per_task.mean(axis=-1)


def score_distribution(scores: np.ndarray, taus: Sequence[float]) -> np.ndarray:
  """Share of scores above each threshold: ``[..., runs, tasks] -> [..., len(taus)]``."""
  scores = np.asarray(scores, np.float64)
  flat = scores.reshape(*scores.shape[:-2], -1)
  return (flat[..., None, :] > np.asarray(taus, np.float64)[:, None]).mean(axis=-1)


def mean_difference(x: np.ndarray, y: np.ndarray) -> np.ndarray:
  """``mean(x) - mean(y)``: ``[..., n, tasks], [..., m, tasks] -> [...]``."""
  return mean(x) - mean(y)


def _resample(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
  """[reps, runs, tasks]: the runs of each task drawn with replacement, each task apart (stratified)."""
  runs, tasks = scores.shape
  index = rng.integers(0, runs, size=(reps, runs, tasks))
  return np.take_along_axis(np.broadcast_to(scores, (reps, runs, tasks)), index, axis=1)


def interval_estimate(statistic: Callable[..., np.ndarray], *scores: np.ndarray, reps: int = RESAMPLES,
                      confidence: float = CONFIDENCE, seed: int = 0, chunk: int = 1000) -> tuple[np.ndarray, ...]:
  """A statistic of one or more ``[runs, tasks]`` score arrays and its percentile bootstrap interval.

  Each array is resampled on its own (stratified: within each task). A statistic with an
  array result (a performance profile) gets one interval per entry.

  Args:
    statistic: maps arrays ``[B, runs, tasks]`` (one per score array) to ``[B, ...]``.
    *scores: the ``[runs, tasks]`` score arrays.
    reps: bootstrap resamples.
    confidence: coverage of the interval.
    seed: of the resampling (the same seed gives the same interval).
    chunk: resamples evaluated at once (bounds the memory).

  Returns:
    (value, low, high), each of the statistic's shape; low and high are NaN where some array
    has a single run (nothing to resample).
  """
  scores = tuple(np.asarray(s, np.float64) for s in scores)
  for s in scores:
    if s.ndim != 2 or s.shape[0] == 0 or s.shape[1] == 0:
      raise ValueError(f"scores must be [runs, tasks] with at least one of each, got shape {s.shape}")
  value = np.asarray(statistic(*(s[None] for s in scores)))[0]
  if min(s.shape[0] for s in scores) < 2:
    nan = np.full_like(value, np.nan, dtype=np.float64)
    return value, nan, nan
  rng = np.random.default_rng(seed)
  draws = []
  for start in range(0, reps, chunk):
    n = min(chunk, reps - start)
    draws.append(np.asarray(statistic(*(_resample(s, n, rng) for s in scores))))
  alpha = 100 * (1 - confidence) / 2
  low, high = np.percentile(np.concatenate(draws), [alpha, 100 - alpha], axis=0)
  return value, low, high


def estimate(statistic: Callable[..., np.ndarray], *scores: np.ndarray, **kwargs) -> Estimate:
  """:func:`interval_estimate` of a scalar statistic, as an :class:`Estimate`."""
  value, low, high = interval_estimate(statistic, *scores, **kwargs)
  return Estimate(float(value), float(low), float(high))


def runs_column(values: Sequence[float | None]) -> np.ndarray:
  """One cell's per-seed scores as ``[runs, 1]``, a failed run's (None) left out."""
  return np.asarray([v for v in values if v is not None], np.float64).reshape(-1, 1)
