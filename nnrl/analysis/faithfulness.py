"""How faithful and how compact each explanation of an actor's decisions is: one protocol for all.

The explanations (`EXPLANATIONS`, computed by ``nnrl.analysis.attribution``) attribute the
decision margin to the inputs: the paper's parts (reference 0), the parts against the baseline,
integrated gradients from 0 and from the baseline (the 2 x 2 of reference x explanation), exact
baseline Shapley values of the margin and of the chosen action's probability; beside them, an
order drawn at random. Every one is measured on the same states of an actor (its own greedy
states), against the same baseline ``b`` (default 0.5: centred, still, upright):

* **deletion and insertion** (Samek et al. 2017, "Evaluating the visualization of what a deep
  neural network has learned"; Petsiuk et al. 2018, RISE): the inputs ranked most evidence for
  the chosen action first (:func:`ranking`); deletion replaces the first ``k`` by the baseline,
  insertion starts from the baseline and puts the first ``k`` of ``x`` back, ``k = 0..L``. The
  watched score ``f`` is the chosen action's probability (a Q-network: its margin). Every curve
  is read from the score on the ``2^L`` coalitions that the Shapley values evaluate anyway: a
  random order's curve is then exact (the mean over the coalitions of each size, i.e. over all
  ``L!`` orders).
* **normalised AOPC**: at ``k = 0`` and ``k = L`` every order gives ``f(x)`` and ``f(b)``, so only
  ``k = 1..L-1`` (3 points for 4 inputs) tell orders apart. The mean drop over the actor's states
  ``mean_s (f(x) - f(x^(k)))`` (deletion), or the mean rise ``mean_s (f(b^(k)) - f(b))``
  (insertion), is divided by ``mean_s |f(x) - f(b)|`` and averaged over ``k = 1..L-1``: the
  share of the whole change between the states and the baseline that the first inputs carry,
  the same scale for every actor; higher is more faithful for both. The ratio of means, not
  the mean of per-state ratios: a state whose score hardly differs from the baseline's (the
  balancing actor's states sit near it) has little to share out and weighs little, instead of
  dividing a drop by a number near 0. The absolute value keeps "most evidence for the chosen
  action first" the best order on a state where the baseline favours that action more than
  ``x`` does. Where ``mean_s |f(x) - f(b)|`` itself is below `NEAR_ZERO` (an actor that decides
  the same everywhere) the normalised numbers are NaN, and left out of seed means and
  comparisons; ``near_zero_share`` reports the states whose own change is below it. ``aopc``
  is the unnormalised AOPC over ``k = 0..L``, the earlier number, kept for comparison.
* **compactness**: how many attributions, largest ``|.|`` first, hold `COVERAGE` of their absolute
  mass, for each explanation; for the paper's parts also the share of the margin's absolute mass
  the state holds (``sum_i |p_i| / (sum_i |p_i| + |rest|)``, its complement: biases and saturated
  units).
* **rank agreement with Shapley**: Spearman's rho (as Quantus' ``RankCorrelation``) of each
  explanation with the exact Shapley values of the margin, mean over states.
* **comparisons** over seeds are paired by seed index (every method trains seed ``s`` from the
  same key and is rolled out from the same starts): the mean paired difference with a 95%
  percentile-bootstrap interval (:func:`paired_difference`).

Quantus, the toolkit researchers know for these metrics, wraps PyTorch and TensorFlow models
only; these few functions compute the same definitions in JAX on the actor's own parameters.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from nnrl.analysis import attribution
from nnrl.analysis.decomposition import decompose

COVERAGE = 0.9
NEAR_ZERO = 1e-2  # mean |f(x) - f(b)| below this (a probability: one percentage point) is no change to share out
# Explanations by their explain.json key, with the label a reader sees; "random" is an order, no attribution.
EXPLANATIONS = {"paper_parts": "parts against 0 (the paper)", "baseline_parts": "parts against the baseline",
                "ig_zero": "integrated gradients from 0", "ig_baseline": "integrated gradients from the baseline",
                "shapley_margin": "Shapley values of the margin",
                "shapley_probability": "Shapley values of the probability", "random": "random order"}
REFERENCE = "shapley_margin"  # what rank agreement compares with
# The 2 x 2 of reference x explanation: {reference: {explanation: key}}.
REFERENCE_BY_EXPLANATION = {"0": {"parts": "paper_parts", "integrated gradients": "ig_zero"},
                            "baseline": {"parts": "baseline_parts", "integrated gradients": "ig_baseline"}}
# What the comparisons of two actors set side by side, per explanation.
COMPARED = ("aopc_deletion_normalised", "aopc_insertion_normalised", "parts_for_90pct", "rank_agreement_with_shapley")


def score(params: dict, obs: jax.Array, chosen: jax.Array, other: jax.Array, probability: bool) -> jax.Array:
  """What deletion watches: the chosen action's probability (a policy), else its margin [...]."""
  output = decompose(params, obs)["output"]
  if probability:
    return attribution.pick(jax.nn.softmax(output, axis=-1), chosen)
  return attribution.pick(output, chosen) - attribution.pick(output, other)


def coalition_scores(params: dict, obs: jax.Array, baseline: jax.Array, chosen: jax.Array, other: jax.Array,
                     probability: bool) -> jax.Array:
  """The score with each coalition's inputs from ``obs`` and the rest from the baseline [N, 2^L].

  Coalition ``S`` is column ``sum_{i in S} 2^i`` (``attribution.shapley_weights``' order).
  """
  coalitions, _ = attribution.shapley_weights(obs.shape[-1])
  hybrids = jnp.where(coalitions, obs[:, None, :], jnp.asarray(baseline, obs.dtype))  # [N, 2^L, L]
  return score(params, hybrids, chosen[:, None], other[:, None], probability)


def ranking(attributions: jax.Array) -> jax.Array:
  """Inputs by decreasing attribution (most evidence for the chosen action first) [..., inputs]."""
  return jnp.argsort(-attributions, axis=-1, stable=True)


def order_curves(values: jax.Array, order: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(deletion, insertion) curves [N, L + 1] of an order [N, L] from coalition scores [N, 2^L]."""
  inputs = order.shape[-1]
  first_k = jnp.cumsum(2 ** order, axis=-1)  # the coalition of the first k inputs, k = 1..L
  first_k = jnp.concatenate([jnp.zeros_like(first_k[:, :1]), first_k], axis=-1)
  everything = 2 ** inputs - 1
  take = lambda index: jnp.take_along_axis(values, index, axis=-1)
  return take(everything - first_k), take(first_k)


def random_order_curves(values: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(deletion, insertion) curves [N, L + 1] of an order at random: the mean over all L! orders."""
  inputs = int(np.log2(values.shape[-1]))
  coalitions, _ = attribution.shapley_weights(inputs)
  by_size = jax.nn.one_hot(coalitions.sum(1), inputs + 1)  # [2^L, L + 1]
  inserted = values @ (by_size / by_size.sum(0))  # the mean score over the coalitions of size k
  return inserted[:, ::-1], inserted


def deletion_curve(params: dict, obs: jax.Array, order: jax.Array, baseline: jax.Array,
                   chosen: jax.Array, probability: bool = True) -> jax.Array:
  """The score after replacing the first k inputs of ``order`` by the baseline, k = 0..inputs.

  Args:
    params: the acting network's params; obs: [N, inputs]; order: [N, inputs] input indices,
      most relevant first; baseline: [inputs]; chosen: [N] the actions explained.
    probability: watch the chosen action's probability (a policy's logits) or, if False, the
      margin (a Q-network's outputs).

  Returns:
    [N, inputs + 1]: the score with 0, 1, ..., all inputs replaced.
  """
  other = attribution.margin_parts(params, obs, chosen)["other"]
  return order_curves(coalition_scores(params, obs, baseline, chosen, other, probability), order)[0]


def insertion_curve(params: dict, obs: jax.Array, order: jax.Array, baseline: jax.Array,
                    chosen: jax.Array, probability: bool = True) -> jax.Array:
  """The score from the baseline with the first k inputs of ``order`` put back, k = 0..inputs [N, L + 1]."""
  other = attribution.margin_parts(params, obs, chosen)["other"]
  return order_curves(coalition_scores(params, obs, baseline, chosen, other, probability), order)[1]


def aopc(curve: jax.Array) -> jax.Array:
  """Samek et al.'s AOPC of deletion curves [..., L + 1]: ``mean_k (f(x) - f(x^(k)))``, k = 0..L."""
  return jnp.mean(curve[..., :1] - curve, axis=-1)


def normalised_curves(deletion, insertion):
  """Mean deletion drops and insertion rises as shares of ``mean |f(x) - f(b)|`` (module docstring).

  Args:
    deletion, insertion: curves [N, L + 1] of the same states and order.

  Returns:
    (deletion [L + 1]: ``mean (f(x) - f(x^(k))) / mean |f(x) - f(b)|``, insertion [L + 1]:
    ``mean (f(b^(k)) - f(b)) / mean |f(x) - f(b)|``, the scale ``mean |f(x) - f(b)|``); the
    curves are NaN where the scale is below `NEAR_ZERO`.
  """
  deletion, insertion = np.asarray(deletion, np.float64), np.asarray(insertion, np.float64)
  scale = float(np.abs(deletion[:, 0] - deletion[:, -1]).mean())
  if scale < NEAR_ZERO:
    return np.full(deletion.shape[1], np.nan), np.full(insertion.shape[1], np.nan), scale
  return (deletion[:, :1] - deletion).mean(0) / scale, (insertion - insertion[:, :1]).mean(0) / scale, scale


def normalised_aopc(normalised_curve):
  """The mean of a normalised curve [..., L + 1] over the points orders differ at, k = 1..L-1."""
  return normalised_curve[..., 1:-1].mean(-1)


def compactness(parts: jax.Array, rest: jax.Array, coverage: float = COVERAGE) -> dict[str, jax.Array]:
  """How few parts explain a margin.

  Args:
    parts: the margin's input parts [..., inputs]; rest: its rest [...].
    coverage: the share of the inputs' absolute mass to cover.

  Returns:
    {"parts_for_coverage": [...] the number of input parts, largest first, holding ``coverage``
    of ``sum_i |p_i|`` (0 when the state holds nothing), "state_share": [...]
    ``sum_i |p_i| / (sum_i |p_i| + |rest|)`` (0 when the margin has no mass at all)}.
  """
  magnitude = jnp.sort(jnp.abs(parts), axis=-1)[..., ::-1]
  inputs_mass = magnitude.sum(-1)
  covered = jnp.cumsum(magnitude, axis=-1) >= coverage * inputs_mass[..., None] * (1 - 1e-6)
  count = jnp.where(inputs_mass > 0, jnp.argmax(covered, axis=-1) + 1, 0)
  total = inputs_mass + jnp.abs(rest)
  return {"parts_for_coverage": count, "state_share": jnp.where(total > 0, inputs_mass / jnp.maximum(total, 1e-30), 0.0)}


def rank_agreement(a: np.ndarray, b: np.ndarray) -> float:
  """Mean Spearman rank correlation of two attributions [N, inputs] over the states.

  Spearman's rho is Pearson's correlation of the (average, for ties) ranks, as
  ``scipy.stats.spearmanr``, here for every state at once. States where either attribution is
  constant (no ranking) are left out; NaN if all are.
  """
  a, b = np.asarray(a, np.float64).reshape(-1, np.shape(a)[-1]), np.asarray(b, np.float64).reshape(-1, np.shape(b)[-1])
  ranked = [scipy.stats.rankdata(x, axis=-1) for x in (a, b)]
  ra, rb = (r - r.mean(-1, keepdims=True) for r in ranked)
  keep = (np.ptp(a, axis=-1) > 0) & (np.ptp(b, axis=-1) > 0)
  if not keep.any():
    return float("nan")
  ra, rb = ra[keep], rb[keep]
  return float(np.mean((ra * rb).sum(-1) / np.sqrt((ra ** 2).sum(-1) * (rb ** 2).sum(-1))))


@functools.partial(jax.jit, static_argnames=("probability", "ig_steps"))
def faithfulness_arrays(params: dict, states: jax.Array, baseline: jax.Array, probability: bool = True,
                        ig_steps: int = attribution.IG_STEPS) -> dict:
  """Every per-state array of the module docstring on states [N, inputs] of one network (jitted).

  Returns:
    {"margin", "state_share", "parts_for_coverage" (the paper's parts), "change" (``f(x) - f(b)``
    of the watched score), "piece_change_share" (``|piece change| / (sum_i |baseline part_i| +
    |piece change|)``), "same_piece" (b in x's linear piece), "ig_completeness_error",
    "ig_zero_completeness_error", "shapley_efficiency_error" (``|sum - (m(x) - m(reference))|``,
    the methods' own checks): [N]; "attributions": {explanation: [N, inputs]}; "deletion",
    "insertion": {explanation or "random": [N, inputs + 1]}; "attribution_parts_for_coverage":
    {explanation: [N]} (:func:`compactness` of its attributions)}.
  """
  baseline = jnp.broadcast_to(jnp.asarray(baseline, states.dtype), states.shape[-1:])
  split = attribution.margin_parts(params, states)
  chosen, other = split["chosen"], split["other"]
  against = attribution.margin_parts_against(params, states, baseline, chosen)
  # Both references in one vmapped IG: half the program to compile.
  from_zero, from_baseline = jax.vmap(lambda b: attribution.integrated_gradients(params, states, b, chosen, ig_steps))(
      jnp.stack([jnp.zeros_like(baseline), baseline]))
  ig = {"ig_zero": from_zero, "ig_baseline": from_baseline}
  margins = coalition_scores(params, states, baseline, chosen, other, False)  # [N, 2^L]
  scores = coalition_scores(params, states, baseline, chosen, other, probability)
  weights = jnp.asarray(attribution.shapley_weights(states.shape[-1])[1], states.dtype)
  # attribution.baseline_shapley, on the coalition scores that the curves read too.
  shapley = {"shapley_margin": margins @ weights, "shapley_probability": scores @ weights}
  attributions = {"paper_parts": split["parts"], "baseline_parts": against["parts"], **ig, **shapley}
  curves = {name: order_curves(scores, ranking(a)) for name, a in attributions.items()}
  curves["random"] = random_order_curves(scores)
  margin_at_zero = score(params, jnp.zeros_like(states), chosen, other, False)
  baseline_mass = jnp.abs(against["parts"]).sum(-1) + jnp.abs(against["piece_change"])
  return {"margin": split["margin"], **compactness(split["parts"], split["rest"]),
          "change": scores[:, -1] - scores[:, 0],
          "piece_change_share": jnp.where(baseline_mass > 0, jnp.abs(against["piece_change"])
                                          / jnp.maximum(baseline_mass, 1e-30), 0.0),
          "same_piece": against["same_piece"],
          "ig_completeness_error": jnp.abs(ig["ig_baseline"].sum(-1) - against["margin_change"]),
          "ig_zero_completeness_error": jnp.abs(ig["ig_zero"].sum(-1) - (split["margin"] - margin_at_zero)),
          "shapley_efficiency_error": jnp.abs(shapley["shapley_margin"].sum(-1) - against["margin_change"]),
          "attributions": attributions, "deletion": {k: v[0] for k, v in curves.items()},
          "insertion": {k: v[1] for k, v in curves.items()},
          # Per state here, not in `summarise`: there, on each seed's own number of states, every
          # new count compiled 13 small programs again (the same counts: every preset's golden
          # digests hold). Not the AOPC: computed in this program, its float32 mean moved by an ulp
          # (the dqn preset's golden case).
          "attribution_parts_for_coverage": {k: compactness(a, 0.0)["parts_for_coverage"]
                                             for k, a in attributions.items()}}


def nan_mean(values: np.ndarray, axis=0):
  """``nanmean`` without its warning: NaN where nothing is left."""
  values = np.asarray(values, np.float64)
  count = (~np.isnan(values)).sum(axis)
  return np.where(count > 0, np.nansum(values, axis) / np.maximum(count, 1), np.nan)


def summarise(arrays: dict, weight: np.ndarray) -> dict:
  """Per-network numbers from :func:`faithfulness_arrays`' arrays, over the states of weight > 0.

  Returns {} without such a state, else (floats, curves as lists [inputs + 1]): "state_share",
  "parts_for_90pct" (the paper's parts), "num_states", "mean_abs_change" (``mean |f(x) - f(b)|``,
  the normalisation), "near_zero_share" (states whose own change is below `NEAR_ZERO`), "same_piece_share", "piece_change_share", "ig_completeness_error_max",
  "ig_zero_completeness_error_max", "shapley_efficiency_error_max", "shapley_importance" [inputs]
  (mean |Shapley value of the margin|), and "explanations": {explanation: {"aopc",
  "aopc_deletion_normalised", "aopc_insertion_normalised", "deletion_curve", "insertion_curve",
  "deletion_curve_normalised", "insertion_curve_normalised", and but for the random order
  "parts_for_90pct", and but for it and the reference "rank_agreement_with_shapley"}}.
  """
  keep = np.asarray(weight).reshape(-1) > 0
  if not keep.any():
    return {}
  flat = jax.tree.map(lambda v: np.asarray(v)[keep], arrays)
  explanations = {}
  for name in EXPLANATIONS:
    deletion, insertion, _ = normalised_curves(flat["deletion"][name], flat["insertion"][name])
    numbers = {"aopc": float(aopc(flat["deletion"][name]).mean()),
               "aopc_deletion_normalised": float(normalised_aopc(deletion)),
               "aopc_insertion_normalised": float(normalised_aopc(insertion)),
               "deletion_curve": flat["deletion"][name].mean(0).round(6).tolist(),
               "insertion_curve": flat["insertion"][name].mean(0).round(6).tolist(),
               "deletion_curve_normalised": deletion.round(6).tolist(),
               "insertion_curve_normalised": insertion.round(6).tolist()}
    if name in flat["attributions"]:
      numbers["parts_for_90pct"] = float(flat["attribution_parts_for_coverage"][name].mean())
      if name != REFERENCE:
        numbers["rank_agreement_with_shapley"] = rank_agreement(flat["attributions"][name],
                                                                flat["attributions"][REFERENCE])
    explanations[name] = numbers
  return {"state_share": float(flat["state_share"].mean()),
          "parts_for_90pct": float(flat["parts_for_coverage"].mean()),
          "num_states": int(keep.sum()), "mean_abs_change": float(np.abs(flat["change"]).mean()),
          "near_zero_share": float((np.abs(flat["change"]) < NEAR_ZERO).mean()),
          "same_piece_share": float(flat["same_piece"].mean()),
          "piece_change_share": float(flat["piece_change_share"].mean()),
          "ig_completeness_error_max": float(flat["ig_completeness_error"].max()),
          "ig_zero_completeness_error_max": float(flat["ig_zero_completeness_error"].max()),
          "shapley_efficiency_error_max": float(flat["shapley_efficiency_error"].max()),
          "shapley_importance": np.abs(flat["attributions"][REFERENCE]).mean(0).round(6).tolist(),
          "explanations": explanations}


def mean_over_seeds(per_seed: list[dict]) -> dict:
  """The seed mean of :func:`summarise`'s numbers, key by key (curves point by point; the maximum
  of a ``*_max``; NaN left out; seeds with no state left out)."""
  seeds = [n for n in per_seed if n]
  if not seeds:
    return {}

  def mean(values, key):
    if isinstance(values[0], dict):
      return {k: mean([v[k] for v in values], k) for k in values[0]}
    array = np.asarray(values, np.float64)
    if key.endswith("_max"):
      return float(np.max(array))
    result = nan_mean(array)
    return result.round(6).tolist() if array.ndim > 1 else float(result)

  return mean(seeds, "")


def paired_difference(a, b, seed: int = 0) -> list[float]:
  """``mean(a - b)`` over the pairs (both finite) with a 95% percentile-bootstrap interval.

  Returns:
    [difference, low, high]; the interval is NaN with fewer than 2 pairs, everything is NaN
    without a pair.
  """
  from nnrl.analysis import stats
  d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
  d = d[np.isfinite(d)]
  if len(d) == 0:
    return [float("nan")] * 3
  if len(d) < 2 or np.ptp(d) == 0:  # no spread to resample
    return [float(d.mean())] + ([float("nan")] * 2 if len(d) < 2 else [float(d[0])] * 2)
  result = scipy.stats.bootstrap((d,), np.mean, n_resamples=stats.RESAMPLES, confidence_level=stats.CONFIDENCE,
                                 method="percentile", vectorized=True, rng=np.random.default_rng(seed))
  return [float(d.mean()), float(result.confidence_interval.low), float(result.confidence_interval.high)]


def explanation_differences(per_seed: list[dict], against: str = "paper_parts") -> dict:
  """Within one actor, each explanation's normalised AOPCs minus ``against``'s, paired over seeds.

  Returns {explanation: {"aopc_deletion_normalised" | "aopc_insertion_normalised": [difference,
  low, high]}} (explain.json's ``methods[m]["explanation_differences"]``).
  """
  seeds = [n["faithfulness"]["explanations"] for n in per_seed if n.get("faithfulness")]
  if not seeds:
    return {}
  return {name: {metric: paired_difference([s[name][metric] for s in seeds], [s[against][metric] for s in seeds])
                 for metric in ("aopc_deletion_normalised", "aopc_insertion_normalised")}
          for name in EXPLANATIONS if name != against}


def compare(methods: dict, balanced_return: float | None = None) -> dict:
  """The first method's explanations against each other method's, paired over seed indices.

  Args:
    methods: explain.json's methods.
    balanced_return: if given, only the seed indices whose greedy return reaches it in both
      methods (the seeds that balance) are paired.

  Returns:
    {other method: {"seeds": the number of pairs, "state_share": [difference, low, high],
    "explanations": {explanation: {metric of `COMPARED`: [difference, low, high]}}}}; {} with
    fewer than two methods.
  """
  names = list(methods)
  if len(names) < 2:
    return {}

  def by_seed(method):
    return {n["seed"]: n["faithfulness"] for n in methods[method]["per_seed"] if n.get("faithfulness")
            and (balanced_return is None or n.get("greedy_return", 0.0) >= balanced_return)}

  proposed, comparisons = by_seed(names[0]), {}
  for other in names[1:]:
    theirs = by_seed(other)
    seeds = sorted(proposed.keys() & theirs.keys())
    if not seeds:
      continue
    pair = lambda get: paired_difference([get(proposed[s]) for s in seeds], [get(theirs[s]) for s in seeds])
    comparisons[other] = {
        "seeds": len(seeds), "state_share": pair(lambda n: n["state_share"]),
        "explanations": {name: {metric: pair(lambda n: n["explanations"][name].get(metric, np.nan))
                                for metric in COMPARED if metric in proposed[seeds[0]]["explanations"][name]}
                         for name in EXPLANATIONS}}
  return comparisons
