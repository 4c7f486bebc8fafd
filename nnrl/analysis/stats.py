"""How sure a comparison of two methods over seeds is: bootstrap intervals with ``scipy.stats``.

For two methods' per-seed scores ``a`` [n] and ``b`` [m] (independent runs):

* :func:`mean_difference`: ``mean(a) - mean(b)`` with a percentile bootstrap confidence
  interval, the seeds of each method resampled with replacement;
* :func:`probability_of_improvement`: ``P(A > B)``, the chance that a run of A scores more
  than a run of B (ties count half): the Mann-Whitney U statistic divided by ``n m``, as
  Agarwal et al. define it for rliable, with a bootstrap interval the same way.

``rliable`` (the library of that paper) was the first choice: version 1.2.0 installs with
this stack but does not import (its dependency arch 7.2.0 fails against pandas 3.1 with a
``TypeError`` in ``deprecate_kwarg``), so this uses ``scipy.stats.bootstrap``, which jax
already depends on.

References:
  Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
  NeurIPS 2021.
"""

from typing import NamedTuple

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
RESAMPLES = 10_000


class Estimate(NamedTuple):
  """A statistic and its confidence interval."""

  value: float
  low: float
  high: float

  def format(self, digits: int = 2) -> str:
    """``value [low, high]``; ``value`` alone without an interval (one run), ``-`` without a value."""
    if not np.isfinite(self.value):
      return "-"
    interval = "" if not np.isfinite(self.low) else f" [{self.low:.{digits}f}, {self.high:.{digits}f}]"
    return f"{self.value:.{digits}f}{interval}"


def _difference_of_means(a, b, axis=-1):
  return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def _probability_of_improvement(a, b, axis=-1):
  a, b = np.moveaxis(a, axis, -1), np.moveaxis(b, axis, -1)
  greater = (a[..., :, None] > b[..., None, :]).mean(axis=(-1, -2))
  ties = (a[..., :, None] == b[..., None, :]).mean(axis=(-1, -2))
  return greater + 0.5 * ties


def _bootstrap(statistic, a, b, confidence: float, resamples: int, seed: int) -> Estimate:
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  if len(a) == 0 or len(b) == 0:
    raise ValueError("each method needs at least one score")
  value = float(statistic(a, b))
  if len(a) < 2 or len(b) < 2:  # one run: no spread to resample
    return Estimate(value, float("nan"), float("nan"))
  result = stats.bootstrap((a, b), statistic, n_resamples=resamples, confidence_level=confidence,
                           method="percentile", vectorized=True, paired=False,
                           rng=np.random.default_rng(seed))
  interval = result.confidence_interval
  return Estimate(value, float(interval.low), float(interval.high))


def mean_difference(a, b, confidence: float = CONFIDENCE, resamples: int = RESAMPLES, seed: int = 0) -> Estimate:
  """``mean(a) - mean(b)`` with a percentile bootstrap interval (module docstring)."""
  return _bootstrap(_difference_of_means, a, b, confidence, resamples, seed)


def probability_of_improvement(a, b, confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
                               seed: int = 0) -> Estimate:
  """``P(A > B) + P(A = B) / 2`` over pairs of runs, with a bootstrap interval."""
  return _bootstrap(_probability_of_improvement, a, b, confidence, resamples, seed)


def mann_whitney_p(a, b) -> float:
  """One-sided p-value of the Mann-Whitney U test that A tends to score more than B."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  if len(a) < 1 or len(b) < 1 or np.all(np.concatenate([a, b]) == a[0]):
    return 1.0 if len(a) and len(b) else float("nan")
  return float(stats.mannwhitneyu(a, b, alternative="greater").pvalue)
