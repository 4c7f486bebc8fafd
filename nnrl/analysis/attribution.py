"""How faithful and how compact a part-based explanation is: exact parts, deletion, IG.

On one state an actor of ReLU2 layers is affine in its input: each hidden unit is in one of
ReLU2's three pieces (0 below 0, the identity between 0 and the cap, the cap above it), so
``output_a = sum_i x_i * J_ia + rest_a``, where ``J`` is the product of the kernels through the
units in the linear piece and ``rest`` gathers the biases and the constant outputs of the units
at 0 or at the cap. :func:`decompose` computes these parts; they sum to the output to float
precision. The *decision margin* of the chosen action ``c`` against the other ``o``,
``output_c - output_o``, then splits into one part per input, ``x_i (J_ic - J_io)``, and a rest,
the part of the decision that does not depend on the state (:func:`margin_parts`).

Numbers on top of the parts, each named after the metric it follows:

* **compactness** (:func:`compactness`): how many input parts, largest first, hold 90% of the
  inputs' absolute mass, and the share of the margin's absolute mass that the state holds
  (``sum_i |p_i| / (sum_i |p_i| + |rest|)``; its complement is "the decision without the
  state": biases and saturated units);
* **deletion faithfulness** (:func:`deletion_curve`, :func:`aopc`): the AOPC of Samek et al.
  (2017), "Evaluating the visualization of what a deep neural network has learned" (most
  relevant first): the inputs are replaced one at a time by a baseline in the order an
  explanation ranks them, and the drop of the chosen action's probability is averaged over the
  steps ``k = 0..L``; beside it the same for every order at random (the mean over all
  permutations: with four inputs there are 24) and for the order integrated gradients gives;
* **integrated gradients** (:func:`integrated_gradients`; Sundararajan et al. 2017, "Axiomatic
  attribution for deep networks") of the margin from the same baseline, and the rank agreement
  of the two rankings (:func:`rank_agreement`, Spearman's rho, as Quantus'
  ``RankCorrelation``).

Quantus, the toolkit researchers know for these metrics, wraps PyTorch and TensorFlow models
only; these few functions compute the same definitions in JAX on the actor's own parameters.
For a Q-network (a DQN's advantage stream) the "probability" is replaced by the margin itself:
its outputs are no policy.
"""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

from nnrl.networks import ACTOR_LAYERS, RELU_CAP

DEFAULT_BASELINE = 0.5  # observations in [0, 1]: centred, still, upright
IG_STEPS = 64
COVERAGE = 0.9


def decompose(params: dict, obs, xp=jnp) -> dict:
  """The network's outputs on ``obs`` as a sum of one part per input and a rest.

  The one decomposition that the faithfulness numbers, nnrl.explain and the video panel
  (``nnrl.video.panel``, in float64 numpy: ``xp=numpy``) share.

  Args:
    params: the acting network's flax params (layers named by ``nnrl.networks.ACTOR_LAYERS``).
    obs: observations [..., inputs].
    xp: the array module, ``jax.numpy`` (jittable) or ``numpy``.

  Returns:
    {"output": [..., A], "parts": [..., inputs, A] (``x_i * J_ia``), "rest": [..., A] (biases and
    the constants of the saturated units: ``output - sum_i parts``), and each hidden layer's
    response by its name}.
  """
  x, jacobian, responses = obs, None, {}  # jacobian [..., inputs, units] of the layer reached so far
  for name in ACTOR_LAYERS:
    kernel, bias = params[name]["kernel"], params[name]["bias"]
    pre = x @ kernel + bias
    jacobian = xp.broadcast_to(kernel, obs.shape[:-1] + kernel.shape) if jacobian is None else jacobian @ kernel
    if name == ACTOR_LAYERS[-1]:
      x = pre
    else:
      linear = (pre > 0) & (pre < RELU_CAP)  # the unit passes changes of its input on
      jacobian = jacobian * linear[..., None, :]
      x = responses[name] = xp.clip(pre, 0.0, RELU_CAP)
  parts = obs[..., :, None] * jacobian
  return {**responses, "output": x, "parts": parts, "rest": x - parts.sum(axis=-2)}


def margin_parts(params: dict, obs: jax.Array, chosen: jax.Array | None = None) -> dict[str, jax.Array]:
  """The decision margin of the chosen action against the best other one, in parts.

  Args:
    params: the acting network's params.
    obs: observations [..., inputs].
    chosen: the actions taken [...]; by default the greedy ones.

  Returns:
    {"chosen": [...], "other": [...], "margin": [...], "parts": [..., inputs], "rest": [...]},
    with ``margin == parts.sum(-1) + rest``.
  """
  values = decompose(params, obs)
  output = values["output"]
  chosen = jnp.argmax(output, axis=-1) if chosen is None else jnp.asarray(chosen)
  others = jnp.where(jax.nn.one_hot(chosen, output.shape[-1], dtype=bool), -jnp.inf, output)
  other = jnp.argmax(others, axis=-1)
  pick = lambda tree, a: jnp.take_along_axis(tree, a[..., None], axis=-1)[..., 0]
  parts = pick(values["parts"], chosen[..., None]) - pick(values["parts"], other[..., None])
  rest = pick(values["rest"], chosen) - pick(values["rest"], other)
  return {"chosen": chosen, "other": other, "margin": pick(output, chosen) - pick(output, other),
          "parts": parts, "rest": rest}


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


def integrated_gradients(params: dict, obs: jax.Array, baseline: jax.Array, chosen: jax.Array,
                         steps: int = IG_STEPS) -> jax.Array:
  """Integrated gradients of the margin (chosen minus best other) w.r.t. each input.

  The path integral from ``baseline`` to ``obs`` is a midpoint Riemann sum of ``steps`` points.

  Args:
    params: the acting network's params; obs: [..., inputs]; baseline: [inputs] or as obs;
    chosen: the actions [...] whose margin is explained (the other action is the best other at
    ``obs``, held fixed along the path).

  Returns:
    attributions [..., inputs].
  """
  baseline = jnp.broadcast_to(jnp.asarray(baseline, obs.dtype), obs.shape)
  other = margin_parts(params, obs, chosen)["other"]

  def margin(x, c, o):
    output = decompose(params, x)["output"]
    return output[c] - output[o]

  grad = jax.grad(margin)
  alphas = (jnp.arange(steps) + 0.5) / steps

  def one(x, b, c, o):
    path = b + alphas[:, None] * (x - b)
    return (x - b) * jax.vmap(grad, in_axes=(0, None, None))(path, c, o).mean(0)

  result = jax.vmap(one)(obs.reshape(-1, obs.shape[-1]), baseline.reshape(-1, obs.shape[-1]),
                         jnp.reshape(chosen, (-1,)), jnp.reshape(other, (-1,)))
  return result.reshape(obs.shape)


def _score(params: dict, obs: jax.Array, chosen: jax.Array, other: jax.Array, probability: bool) -> jax.Array:
  """What deletion watches: the chosen action's probability (a policy), else its margin."""
  output = decompose(params, obs)["output"]
  pick = lambda values, a: jnp.take_along_axis(values, a[..., None], axis=-1)[..., 0]
  if probability:
    return pick(jax.nn.softmax(output, axis=-1), chosen)
  return pick(output, chosen) - pick(output, other)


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
  n, inputs = obs.shape
  other = margin_parts(params, obs, chosen)["other"]
  baseline = jnp.broadcast_to(jnp.asarray(baseline, obs.dtype), (inputs,))
  removed = jnp.cumsum(jax.nn.one_hot(order, inputs, dtype=jnp.int32), axis=1) > 0  # [N, inputs(k), inputs]
  removed = jnp.concatenate([jnp.zeros((n, 1, inputs), bool), removed], axis=1)  # k = 0 first
  deleted = jnp.where(removed, baseline, obs[:, None, :])  # [N, inputs + 1, inputs]
  scores = _score(params, deleted, jnp.repeat(chosen[:, None], inputs + 1, 1),
                  jnp.repeat(other[:, None], inputs + 1, 1), probability)
  return scores


def aopc(curve: jax.Array) -> jax.Array:
  """Samek et al.'s AOPC of deletion curves [..., L + 1]: ``mean_k (f(x) - f(x^(k)))``, k = 0..L."""
  return jnp.mean(curve[..., :1] - curve, axis=-1)


def random_order_curve(params: dict, obs: jax.Array, baseline: jax.Array, chosen: jax.Array,
                       probability: bool = True) -> jax.Array:
  """The deletion curve of an order drawn at random: the mean over every permutation [N, L + 1]."""
  n, inputs = obs.shape
  orders = jnp.asarray(list(itertools.permutations(range(inputs))))  # [inputs!, inputs]
  # One vmapped curve rather than inputs! copies of it: a smaller program to compile.
  curves = jax.vmap(lambda order: deletion_curve(params, obs, jnp.broadcast_to(order, (n, inputs)), baseline,
                                                 chosen, probability))(orders)
  return jnp.mean(curves, axis=0)


def ranking(attributions: jax.Array) -> jax.Array:
  """Inputs by decreasing attribution (most evidence for the chosen action first) [..., inputs]."""
  return jnp.argsort(-attributions, axis=-1, stable=True)


def rank_agreement(a: np.ndarray, b: np.ndarray) -> float:
  """Mean Spearman rank correlation of two attributions [N, inputs] over the states.

  States where either attribution is constant (no ranking) are left out; NaN if all are.
  """
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  rhos = [scipy.stats.spearmanr(x, y).statistic for x, y in zip(a, b) if np.ptp(x) > 0 and np.ptp(y) > 0]
  return float(np.mean(rhos)) if rhos else math.nan


def faithfulness_arrays(params: dict, states: jax.Array, baseline: jax.Array, probability: bool = True,
                        ig_steps: int = IG_STEPS) -> dict[str, jax.Array]:
  """Every per-state array of the module docstring on states [N, inputs] of one network (jittable).

  Returns:
    {"margin", "state_share", "parts_for_coverage", "ig_completeness_error": [N]; "parts", "ig":
    [N, inputs] the part-based and integrated-gradients attributions of the margin;
    "curve_parts", "curve_ig", "curve_random": [N, inputs + 1] the deletion curves of the
    part-based order, IG's order and a random order}. ``ig_completeness_error`` is
    ``|sum IG - (margin(x) - margin(baseline))|``, IG's own check (0 up to its Riemann sum).
  """
  split = margin_parts(params, states)
  chosen = split["chosen"]
  ig = integrated_gradients(params, states, baseline, chosen, ig_steps)
  at_baseline = jnp.broadcast_to(jnp.asarray(baseline, states.dtype), states.shape)
  base_margin = _score(params, at_baseline, chosen, split["other"], False)
  return {"margin": split["margin"], "parts": split["parts"], "ig": ig,
          **compactness(split["parts"], split["rest"]),
          "ig_completeness_error": jnp.abs(ig.sum(-1) - (split["margin"] - base_margin)),
          "curve_parts": deletion_curve(params, states, ranking(split["parts"]), baseline, chosen, probability),
          "curve_ig": deletion_curve(params, states, ranking(ig), baseline, chosen, probability),
          "curve_random": random_order_curve(params, states, baseline, chosen, probability)}


def summarise(arrays: dict, weight: np.ndarray) -> dict:
  """Per-network numbers from :func:`faithfulness_arrays`' arrays, over the states of weight > 0.

  Returns (floats): "state_share" and "parts_for_90pct" (means), "aopc_part_based",
  "aopc_integrated_gradients", "aopc_random" (AOPC of the mean deletion curves, i.e. the mean
  AOPC), "rank_agreement_with_ig", "ig_completeness_error_max", and "deletion_curves" {"part-based",
  "integrated gradients", "random": the mean curves [inputs + 1]}.
  """
  keep = np.asarray(weight).reshape(-1) > 0
  flat = {k: np.asarray(v).reshape((-1,) + np.shape(v)[np.ndim(weight):])[keep] for k, v in arrays.items()}
  if not keep.any():
    return {}
  curves = {name: flat[f"curve_{key}"].mean(0) for name, key in
            (("part-based", "parts"), ("integrated gradients", "ig"), ("random", "random"))}
  aopcs = {name: float(np.asarray(aopc(jnp.asarray(curve)))) for name, curve in curves.items()}
  return {"state_share": float(flat["state_share"].mean()),
          "parts_for_90pct": float(flat["parts_for_coverage"].mean()),
          "aopc_part_based": aopcs["part-based"], "aopc_integrated_gradients": aopcs["integrated gradients"],
          "aopc_random": aopcs["random"], "rank_agreement_with_ig": rank_agreement(flat["parts"], flat["ig"]),
          "ig_completeness_error_max": float(flat["ig_completeness_error"].max()),
          "deletion_curves": {name: curve.round(6).tolist() for name, curve in curves.items()}}


def faithfulness(params: dict, states: jax.Array, baseline: jax.Array, probability: bool = True,
                 ig_steps: int = IG_STEPS) -> dict[str, np.ndarray]:
  """:func:`faithfulness_arrays` in numpy, with each curve's AOPC per state ("aopc_parts",
  "aopc_ig", "aopc_random") and "rank_agreement" (a float)."""
  result = {k: np.asarray(v) for k, v in faithfulness_arrays(params, states, baseline, probability, ig_steps).items()}
  for name in ("parts", "ig", "random"):
    result[f"aopc_{name}"] = np.asarray(aopc(jnp.asarray(result[f"curve_{name}"])))
  result["rank_agreement"] = rank_agreement(result["parts"], result["ig"])
  return result


def mean_over_seeds(per_seed: list[dict]) -> dict:
  """The seed mean of :func:`summarise`'s numbers (the maximum of a ``*_max``; seeds with no state
  left out)."""
  seeds = [n for n in per_seed if n]
  if not seeds:
    return {}
  def over_seeds(key):
    values = np.asarray([n[key] for n in seeds])
    if key.endswith("_max"):
      return float(values.max())
    return float(values[~np.isnan(values)].mean()) if (~np.isnan(values)).any() else float("nan")

  mean = {k: over_seeds(k) for k, v in seeds[0].items() if isinstance(v, float)}
  mean["deletion_curves"] = {name: np.mean([n["deletion_curves"][name] for n in seeds], 0).round(6).tolist()
                             for name in seeds[0]["deletion_curves"]}
  return mean


# What compare sets side by side: (name, the proposed method's number, the other's).
COMPARED = (("state share", "state_share", "state_share"),
            ("parts for 90%", "parts_for_90pct", "parts_for_90pct"),
            ("AOPC part-based", "aopc_part_based", "aopc_part_based"),
            ("AOPC part-based vs the other's integrated gradients", "aopc_part_based", "aopc_integrated_gradients"))


def compare(methods: dict) -> dict:
  """The first method's explanation against each other method's, over seeds (explain.json's methods).

  For each number of `COMPARED`: the first method's seed mean minus the other's, with a 95%
  percentile-bootstrap interval over seeds (``nnrl.analysis.stats``). Empty with fewer than two
  methods. Returns {other method: {name: [difference, low, high]}}.
  """
  from nnrl.analysis import stats
  names = list(methods)
  if len(names) < 2:
    return {}
  seeds_of = lambda m: [n["faithfulness"] for n in methods[m]["per_seed"] if n.get("faithfulness")]
  proposed = seeds_of(names[0])
  comparisons = {}
  for other in names[1:]:
    theirs = seeds_of(other)
    if not proposed or not theirs:
      continue
    comparisons[other] = {label: list(stats.mean_difference([n[mine] for n in proposed],
                                                            [n[their] for n in theirs]))
                          for label, mine, their in COMPARED}
  return comparisons



