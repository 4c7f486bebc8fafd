"""Comparisons of methods over seeds: differences with intervals, the paired test, Holm, subset variances.

One statistics path for ``table.md`` (``nnrl.analysis.report``) and ``study.md``
(``nnrl.studies.report``): every interval here is :mod:`nnrl.analysis.estimators`' percentile
bootstrap (rliable's estimators, in numpy), with the same resample count and seed.

* :func:`mean_difference`: ``mean(a) - mean(b)`` with a 95% interval; ``paired=True`` when
  entry i of both is seed i (one draw of seeds resamples both: rliable's ``StratifiedBootstrap``
  over two arrays), else each method's seeds are resampled apart;
* :func:`probability_of_improvement`: ``P(A > B)``, the chance that a run of A scores more
  than a run of B (ties count half), rliable's definition, with its interval;
* :func:`paired_permutation_p`: the one-sided p-value of a paired randomisation test: under
  the null hypothesis the two scores of a seed are exchangeable, so every way of swapping
  them within seeds is equally likely; for the mean this is the sign-flip test of the
  per-seed differences. Exact (every one of the ``2^n`` swaps) up to :data:`EXACT_SEEDS`
  seeds, else :data:`PERMUTATIONS` random swaps with ``p = (1 + k) / (1 + B)``;
* :func:`holm`: Holm's step-down adjustment of a family of p-values;
* :func:`subset_variances`: the variance of a score over every (or many random) k-seed
  subsets, for a 5-run variance compared like for like.

Why nnrl pairs: every method of a run (and of a study's cell) trains seed k from
``PRNGKey(k)`` and the agents split that key the same way whatever the method, so seed k's
episodes start from the same states, draw their actions from the same noise and evaluate from
the same starts, and its critic starts from the same parameters (``nnrl/agents``).

References:
  Agarwal et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice",
  NeurIPS 2021 (the estimators). Holm, "A Simple Sequentially Rejective Multiple Test
  Procedure", Scand. J. Statist. 1979. Phipson and Smyth, "Permutation P-values Should Never
  Be Zero", Stat. Appl. Genet. Mol. Biol. 2010 (the Monte-Carlo p-value).
"""

import itertools
import math
from collections.abc import Sequence

import numpy as np

from nnrl.analysis import estimators as est
from nnrl.analysis.estimators import CONFIDENCE, RESAMPLES, Estimate  # noqa: F401 (re-exported)

EXACT_SEEDS = 16  # up to 2^16 = 65,536 swaps: enumerated, the p-value is exact
PERMUTATIONS = 100_000  # random swaps beyond that: p moves by about sqrt(p / B), 0.0007 at p = 0.05
ALPHA = 0.05  # family-wise error rate of the confirmatory tests
SUBSETS = 250_000  # subsets enumerated at most (C(32, 5) = 201,376); beyond, as many drawn at random
STATISTICS = {"mean": est.mean_difference, "variance": est.variance_difference}


def _columns(a, b, paired: bool):
  if paired:
    return est.paired_columns(list(a), list(b))
  return est.runs_column(list(a)), est.runs_column(list(b))


def mean_difference(a, b, confidence: float = CONFIDENCE, resamples: int = RESAMPLES, seed: int = 0,
                    paired: bool = False) -> Estimate:
  """``mean(a) - mean(b)`` over seeds with a percentile bootstrap interval (module docstring).

  ``a`` and ``b`` are per-seed scores (None: a failed run, left out; paired, its seed is left out of both).
  """
  return difference(a, b, "mean", confidence, resamples, seed, paired)


def difference(a, b, statistic: str = "mean", confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
               seed: int = 0, paired: bool = False) -> Estimate:
  """``statistic(a) - statistic(b)`` (``"mean"`` or ``"variance"``, ddof=0) with its bootstrap interval."""
  x, y = _columns(a, b, paired)
  if not len(x) or not len(y):
    raise ValueError("each method needs at least one score")
  return est.estimate(STATISTICS[statistic], x, y, reps=resamples, confidence=confidence, seed=seed, paired=paired)


def probability_of_improvement(a, b, confidence: float = CONFIDENCE, resamples: int = RESAMPLES,
                               seed: int = 0) -> Estimate:
  """``P(A > B) + P(A = B) / 2`` over pairs of runs, with a bootstrap interval (each method's runs apart)."""
  x, y = _columns(a, b, paired=False)
  if not len(x) or not len(y):
    raise ValueError("each method needs at least one score")
  return est.estimate(est.probability_of_improvement, x, y, reps=resamples, confidence=confidence, seed=seed)


def _swaps(n: int, permutations: int, rng: np.random.Generator, chunk: int = 10_000):
  """Boolean [B, n] blocks of within-seed swaps: all 2^n (exact) or ``permutations`` random ones."""
  if n <= EXACT_SEEDS:
    patterns = np.arange(2**n)[:, None]
    yield (patterns >> np.arange(n)) & 1 == 1
    return
  for start in range(0, permutations, chunk):
    yield rng.random((min(chunk, permutations - start), n)) < 0.5


def paired_permutation_p(a, b, statistic: str = "mean", alternative: str = "greater",
                         permutations: int = PERMUTATIONS, seed: int = 0) -> float:
  """One-sided p-value that ``statistic(a) - statistic(b)`` is > 0 (``"greater"``) or < 0 (``"less"``).

  ``a`` and ``b`` are one score per seed of each method (None: a failed run; its seed is left
  out). The null distribution is that of the statistic over every way of swapping the two
  scores within seeds (module docstring); NaN without a seed that both scored.
  """
  if alternative not in ("greater", "less"):
    raise ValueError(f"alternative must be 'greater' or 'less', got {alternative!r}")
  x, y = (c[:, 0] for c in est.paired_columns(list(a), list(b)))
  n = len(x)
  if n == 0:
    return float("nan")
  sign = 1.0 if alternative == "greater" else -1.0
  of = lambda p, q: sign * STATISTICS[statistic](p[..., None], q[..., None])  # [B, n] -> [B]
  observed = float(of(x[None], y[None])[0])
  tolerance = 1e-9 * max(1.0, abs(observed))  # a swap that gives the same value, up to rounding, counts
  count = total = 0
  for swap in _swaps(n, permutations, np.random.default_rng(seed)):
    values = of(np.where(swap, y, x), np.where(swap, x, y))
    count += int(np.sum(values >= observed - tolerance))
    total += len(values)
  if n <= EXACT_SEEDS:
    return count / total  # the identity is among the swaps: p >= 2^-n
  return (1 + count) / (1 + total)


def holm(pvalues: Sequence[float], alpha: float = ALPHA) -> tuple[np.ndarray, np.ndarray]:
  """Holm's adjusted p-values and which hypotheses are rejected at family-wise level ``alpha``.

  The i-th smallest of m p-values is multiplied by ``m - i + 1`` (i from 1), the products made
  non-decreasing in that order and capped at 1; a hypothesis is rejected when its adjusted
  p-value is at most ``alpha``. A NaN p-value (a test without data) counts in m and is never
  rejected.
  """
  p = np.asarray(pvalues, np.float64)
  m = len(p)
  filled = np.where(np.isnan(p), 1.0, p)
  order = np.argsort(filled, kind="stable")
  adjusted_sorted = np.minimum(1.0, np.maximum.accumulate(filled[order] * (m - np.arange(m))))
  adjusted = np.empty(m)
  adjusted[order] = adjusted_sorted
  adjusted[np.isnan(p)] = np.nan
  return adjusted, np.where(np.isnan(p), False, adjusted <= alpha)


def subset_variances(scores, size: int = 5, limit: int = SUBSETS, seed: int = 0) -> np.ndarray:
  """The variance (ddof=0) of ``scores`` over every ``size``-seed subset, or ``limit`` random ones.

  Every subset when there are at most ``limit`` of them (32 seeds: 201,376 of 5); else
  ``limit`` subsets drawn at random, each of ``size`` distinct seeds. Empty with fewer than
  ``size`` scores (None: a failed run, left out).
  """
  x = est.runs_column(list(scores))[:, 0]
  if len(x) < size:
    return np.zeros(0)
  if math.comb(len(x), size) <= limit:
    index = np.fromiter(itertools.chain.from_iterable(itertools.combinations(range(len(x)), size)), np.int64)
    index = index.reshape(-1, size)
  else:
    rng = np.random.default_rng(seed)  # the first `size` of a random order: `size` distinct seeds
    index = np.concatenate([np.argsort(rng.random((min(10_000, limit - start), len(x))), axis=1)[:, :size]
                            for start in range(0, limit, 10_000)])
  return np.var(x[index], axis=1)
