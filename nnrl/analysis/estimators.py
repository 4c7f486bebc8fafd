"""rliable's estimators in numpy: IQM, mean, probability of improvement, performance profiles,
and the stratified bootstrap that gives their intervals.

Scores are ``[runs, tasks]`` arrays as in rliable (Agarwal et al., NeurIPS 2021); a run
folder or a study cell is one task, so "stratified" means resampled over seeds within it.
Every statistic takes a leading batch axis, ``[B, runs, tasks] -> [B, ...]``, so that
:func:`interval_estimate` evaluates it on all bootstrap resamples at once.

The estimators are those of ``rliable.metrics`` and ``rliable.library`` 1.2.0:

* :func:`iqm`: ``metrics.aggregate_iqm``, the 25% trimmed mean of every score;
* :func:`mean`: ``metrics.aggregate_mean``, the mean over tasks of the mean over runs;
* :func:`probability_of_improvement`: ``metrics.probability_of_improvement``, per task the
  Mann-Whitney U statistic over ``n m`` (ties count 1/2), averaged over tasks;
* :func:`score_distribution`: ``library.score_distributions``, the share of runs scoring
  more than each threshold (a performance profile);
* :func:`interval_estimate`: ``library.get_interval_estimates``, percentile intervals, with
  ``StratifiedIndependentBootstrap`` (each score array resampled on its own: runs of two
  methods that share nothing) or, with ``paired=True``, ``StratifiedBootstrap`` over several
  arrays (one draw of run indices for all of them: the runs of one seed stay together).

This port, not rliable itself, is what nnrl runs (the README's statistics paragraph says why):
the point estimates equal rliable's exactly, and the intervals agree with rliable's to within
the bootstrap's own Monte-Carlo noise (``tests/test_estimators.py``). Both ``table.md``
(``nnrl.analysis.report``) and ``study.md`` (``nnrl.studies.report``) take their numbers from
here, through ``nnrl.analysis.stats``.

References:
  Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
  NeurIPS 2021.
"""

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np

CONFIDENCE = 0.95
RESAMPLES = 10_000


class Estimate(NamedTuple):
  """A statistic and its confidence interval."""

  value: float
  low: float
  high: float

  def format(self, digits: int = 2, signed: bool = False) -> str:
    """``value [low, high]``; ``value`` alone without an interval (one run), ``-`` without a value."""
    if not np.isfinite(self.value):
      return "-"
    sign = "+" if signed else ""
    interval = "" if not np.isfinite(self.low) else f" [{self.low:{sign}.{digits}f}, {self.high:{sign}.{digits}f}]"
    return f"{self.value:{sign}.{digits}f}{interval}"


def trim_mean(a: np.ndarray, proportiontocut: float) -> np.ndarray:
  """``scipy.stats.trim_mean(a, proportiontocut, axis=-1)``, the same numpy calls in the same order.

  Deliberately not scipy's own: ``import scipy.stats`` costs 0.7-1.0 s here, paid by every
  ``python -m nnrl.train`` that writes a table (issue 29), for these four lines. The result equals
  scipy's bit for bit (tests/test_estimators.py).
  """
  a = np.asarray(a)
  if a.size == 0:
    return np.float64(np.nan)
  cases = a.shape[-1]
  low = int(proportiontocut * cases)
  high = cases - low
  if low > high:
    raise ValueError(f"proportiontocut {proportiontocut} is too big: at most 0.5")
  kept = np.partition(a, (low, high - 1), axis=-1)[..., low:high]
  return np.mean(kept, axis=-1)


def iqm(scores: np.ndarray) -> np.ndarray:
  """Interquartile mean of every score: ``[..., runs, tasks] -> [...]``."""
  scores = np.asarray(scores, np.float64)
  return trim_mean(scores.reshape(*scores.shape[:-2], -1), proportiontocut=0.25)


def mean(scores: np.ndarray) -> np.ndarray:
  """Mean over tasks of the mean over runs: ``[..., runs, tasks] -> [...]``."""
  return np.mean(np.mean(np.asarray(scores, np.float64), axis=-2), axis=-1)


def variance(scores: np.ndarray) -> np.ndarray:
  """Mean over tasks of the variance over runs (ddof=0, the paper's Table 1): ``[..., runs, tasks] -> [...]``."""
  return np.mean(np.var(np.asarray(scores, np.float64), axis=-2), axis=-1)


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
  """``mean(x) - mean(y)``: ``[..., n, tasks], [..., m, tasks] -> [...]`` (paired or not: the same number)."""
  return mean(x) - mean(y)


def variance_difference(x: np.ndarray, y: np.ndarray) -> np.ndarray:
  """``variance(x) - variance(y)``: ``[..., n, tasks], [..., m, tasks] -> [...]``."""
  return variance(x) - variance(y)


def _resample(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
  """[reps, runs, tasks]: the runs of each task drawn with replacement, each task apart (stratified)."""
  runs, tasks = scores.shape
  index = rng.integers(0, runs, size=(reps, runs, tasks))
  return _take(scores, index)


def _take(scores: np.ndarray, index: np.ndarray) -> np.ndarray:
  return np.take_along_axis(np.broadcast_to(scores, index.shape), index, axis=1)


def interval_estimate(statistic: Callable[..., np.ndarray], *scores: np.ndarray, reps: int = RESAMPLES,
                      confidence: float = CONFIDENCE, seed: int = 0, chunk: int = 1000,
                      paired: bool = False) -> tuple[np.ndarray, ...]:
  """A statistic of one or more ``[runs, tasks]`` score arrays and its percentile bootstrap interval.

  Without ``paired`` each array is resampled on its own (stratified: within each task); with
  it, one draw of run indices resamples every array (they must have the same shape: run i of
  each array is the same seed). A statistic with an array result (a performance profile) gets
  one interval per entry.

  Args:
    statistic: maps arrays ``[B, runs, tasks]`` (one per score array) to ``[B, ...]``.
    *scores: the ``[runs, tasks]`` score arrays.
    reps: bootstrap resamples.
    confidence: coverage of the interval.
    seed: of the resampling (the same seed gives the same interval).
    chunk: resamples evaluated at once (bounds the memory).
    paired: resample the runs of every array together (rliable's ``StratifiedBootstrap``).

  Returns:
    (value, low, high), each of the statistic's shape; low and high are NaN where some array
    has a single run (nothing to resample).
  """
  scores = tuple(np.asarray(s, np.float64) for s in scores)
  for s in scores:
    if s.ndim != 2 or s.shape[0] == 0 or s.shape[1] == 0:
      raise ValueError(f"scores must be [runs, tasks] with at least one of each, got shape {s.shape}")
  if paired and len({s.shape for s in scores}) != 1:
    raise ValueError(f"paired scores must have one shape (run i of each is one seed), got {[s.shape for s in scores]}")
  value = np.asarray(statistic(*(s[None] for s in scores)))[0]
  if min(s.shape[0] for s in scores) < 2:
    nan = np.full_like(value, np.nan, dtype=np.float64)
    return value, nan, nan
  rng = np.random.default_rng(seed)
  draws = []
  for start in range(0, reps, chunk):
    n = min(chunk, reps - start)
    if paired:
      runs, tasks = scores[0].shape
      index = rng.integers(0, runs, size=(n, runs, tasks))
      resampled = [_take(s, index) for s in scores]
    else:
      resampled = [_resample(s, n, rng) for s in scores]
    draws.append(np.asarray(statistic(*resampled)))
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


def paired_columns(x: Sequence[float | None], y: Sequence[float | None]) -> tuple[np.ndarray, np.ndarray]:
  """Two methods' per-seed scores (entry i: seed i of both) as ``[runs, 1]`` each, keeping the
  seeds where both have a score (a failed run leaves its seed out of the pair)."""
  if len(x) != len(y):
    raise ValueError(f"paired scores need one score per seed for both methods, got {len(x)} and {len(y)}")
  kept = [(a, b) for a, b in zip(x, y) if a is not None and b is not None]
  return (np.asarray([a for a, _ in kept], np.float64).reshape(-1, 1),
          np.asarray([b for _, b in kept], np.float64).reshape(-1, 1))
