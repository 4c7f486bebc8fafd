"""Explanations of one decision of a ReLU2 network: exact parts, parts against a baseline, IG, Shapley.

On one state an actor of ReLU2 layers is affine in its input: each hidden unit is in one of
ReLU2's three pieces (0 below 0, the identity between 0 and the cap, the cap above it), so
``output_a = sum_i x_i * J_ia + rest_a``, where ``J`` is the product of the kernels through the
units in the linear piece and ``rest`` gathers the biases and the constant outputs of the units
at 0 or at the cap. The *decision margin* of the chosen action ``c`` against the other ``o`` is
``output_c - output_o``. The explanations, each an attribution of the margin to the inputs:

* **the paper's parts** (``nnrl.analysis.decomposition.decompose``, :func:`margin_parts`):
  ``x_i (J_ic - J_io)``, an input measured against 0, the lower edge of its range; with the rest
  they sum to the margin to float precision. In a non-negative actor each logit's parts are >= 0; the margin's parts are
  differences of two logits' parts and can be negative.
* **parts against a baseline** (:func:`baseline_parts`, :func:`margin_parts_against`):
  ``(x_i - b_i) J_i``, the same linear piece (that of ``x``), the input measured against the
  baseline ``b`` that deletion and IG use. They sum to ``f_x(b)``'s distance from ``f(x)``, where
  ``f_x`` is the affine function of x's piece; the *change of piece* ``f_x(b) - f(b)`` is the rest:
  ``f(x) - f(b) = sum_i parts_i + piece_change`` exactly. Where ``b`` lies in x's piece (every unit
  in the same ReLU2 piece at both), ``piece_change`` is 0 and, the piece being convex, the whole
  segment from ``b`` to ``x`` is in it: the parts are then integrated gradients' exact values.
* **integrated gradients** (:func:`integrated_gradients`; Sundararajan et al. 2017, "Axiomatic
  attribution for deep networks") from a reference, a midpoint Riemann sum.
* **exact baseline Shapley values** (:func:`baseline_shapley`; Sundararajan and Najmi 2020, "The
  many Shapley values for model explanation"): a coalition ``S`` of inputs takes ``x`` there and
  ``b`` elsewhere; all ``2^n`` coalitions are evaluated (16 for the cart-pole's four inputs), no
  sampling. They sum to ``f(x) - f(b)`` (efficiency) and give a linear model ``(x - b) * w``.

How faithful and how compact each explanation is: ``nnrl.analysis.faithfulness``.

Inputs in [-1, 1] (a run trained with ``--observation-range symmetric``): the part-based reading
needs non-negative inputs (a negative input times a non-negative path weight is negative
evidence). :func:`unit_range_params` writes the same network for ``x' = (x + 1) / 2`` in [0, 1]:
the first kernel doubles and its bias takes ``-sum_i W_ij``, so every decision is unchanged,
every kernel keeps its sign, and the parts read as on the paper's range (0 = the lower edge).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

from nnrl.analysis.decomposition import decompose
from nnrl.analysis.defaults import DEFAULT_BASELINE  # noqa: F401 (re-exported: nnrl.analysis.explain reads it here)
from nnrl.architecture import ACTOR_LAYERS

IG_STEPS = 64
MAX_SHAPLEY_INPUTS = 12  # 2^12 = 4096 evaluations of the network per state


def pick(values, action):
  """``values[..., action]`` for actions [...] (broadcast against values' leading axes)."""
  action = jnp.broadcast_to(jnp.asarray(action), values.shape[:-1])
  return jnp.take_along_axis(values, action[..., None], axis=-1)[..., 0]


def chosen_and_other(output: jax.Array, chosen: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
  """(the chosen actions [...], by default the greedy ones; the best other action [...]) of outputs [..., A]."""
  chosen = jnp.argmax(output, axis=-1) if chosen is None else jnp.asarray(chosen)
  others = jnp.where(jax.nn.one_hot(chosen, output.shape[-1], dtype=bool), -jnp.inf, output)
  return chosen, jnp.argmax(others, axis=-1)


def margin_parts(params: dict, obs: jax.Array, chosen: jax.Array | None = None) -> dict[str, jax.Array]:
  """The decision margin of the chosen action against the best other one, in the paper's parts.

  Args:
    params: the acting network's params.
    obs: observations [..., inputs].
    chosen: the actions taken [...]; by default the greedy ones.

  Returns:
    {"chosen": [...], "other": [...], "margin": [...], "parts": [..., inputs], "rest": [...]},
    with ``margin == parts.sum(-1) + rest``.
  """
  values = decompose(params, obs)
  chosen, other = chosen_and_other(values["output"], chosen)
  parts = pick(values["parts"], chosen[..., None]) - pick(values["parts"], other[..., None])
  return {"chosen": chosen, "other": other, "margin": pick(values["output"], chosen) - pick(values["output"], other),
          "parts": parts, "rest": pick(values["rest"], chosen) - pick(values["rest"], other)}


def baseline_parts(params: dict, obs, baseline, xp=jnp) -> dict:
  """The outputs' change from the baseline to ``obs`` in parts ``(x_i - b_i) J_ia`` on x's linear piece.

  Args:
    params: the acting network's params; obs: [..., inputs]; baseline: [inputs] or as obs.
    xp: the array module, as ``decompose``'s.

  Returns:
    {"output": [..., A] ``f(x)``, "at_baseline": [..., A] ``f(b)``, "parts": [..., inputs, A],
    "piece_change": [..., A] ``f_x(b) - f(b)`` (module docstring), "rest": [..., A]
    ``f(b) + piece_change`` (so that ``output == parts.sum(-2) + rest``, as ``decompose``'s),
    "same_piece": [...] True where every unit is in the same ReLU2 piece at ``x`` and ``b``
    (``piece_change`` is then 0)}. ``output - at_baseline == parts.sum(-2) + piece_change``.
  """
  baseline = xp.broadcast_to(xp.asarray(baseline, dtype=obs.dtype), obs.shape)
  at_x, at_b = decompose(params, obs, xp), decompose(params, baseline, xp)
  parts = (obs - baseline)[..., :, None] * at_x["jacobian"]
  rest = at_x["output"] - parts.sum(axis=-2)
  same_piece = xp.all(at_x["linear"] == at_b["linear"], axis=-1)
  for name in ACTOR_LAYERS[:-1]:  # and the same saturated units: 0 at both or the cap at both
    same_piece = same_piece & xp.all((at_x[name] > 0) == (at_b[name] > 0), axis=-1)
  return {"output": at_x["output"], "at_baseline": at_b["output"], "parts": parts,
          "piece_change": rest - at_b["output"], "rest": rest, "same_piece": same_piece}


def margin_parts_against(params: dict, obs: jax.Array, baseline: jax.Array,
                         chosen: jax.Array | None = None) -> dict[str, jax.Array]:
  """The margin's change from the baseline in parts against it (:func:`baseline_parts`).

  The margin compares the same two actions at ``x`` and at ``b``: the chosen one and the best
  other at ``x``.

  Returns:
    {"chosen", "other", "margin": [...] at x, "margin_change": [...] ``m(x) - m(b)``, "parts":
    [..., inputs], "piece_change": [...], "same_piece": [...]}, with ``margin_change ==
    parts.sum(-1) + piece_change``.
  """
  values = baseline_parts(params, obs, baseline)
  chosen, other = chosen_and_other(values["output"], chosen)
  margin_of = lambda v: pick(v, chosen) - pick(v, other)
  return {"chosen": chosen, "other": other, "margin": margin_of(values["output"]),
          "margin_change": margin_of(values["output"]) - margin_of(values["at_baseline"]),
          "parts": pick(values["parts"], chosen[..., None]) - pick(values["parts"], other[..., None]),
          "piece_change": margin_of(values["piece_change"]), "same_piece": values["same_piece"]}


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


def shapley_weights(inputs: int) -> tuple[np.ndarray, np.ndarray]:
  """Every coalition of ``inputs`` players and each one's weight in each player's Shapley value.

  Returns:
    (coalitions [2^inputs, inputs] bool, weights [2^inputs, inputs]): ``phi = values @ weights``
    for the game's values [2^inputs] on the coalitions, with ``weights[S, i] = w(|S| - 1)`` if
    ``i`` is in ``S``, else ``-w(|S|)``, ``w(s) = s! (n - 1 - s)! / n!``: the classic sum over
    ``S`` not holding ``i`` of ``w(|S|) (v(S + i) - v(S))``, regrouped by coalition.

  Raises:
    ValueError: fewer than 1 or more than `MAX_SHAPLEY_INPUTS` inputs.
  """
  if not 1 <= inputs <= MAX_SHAPLEY_INPUTS:
    raise ValueError(f"exact Shapley values need 1 to {MAX_SHAPLEY_INPUTS} inputs (2^n evaluations), got {inputs}")
  coalitions = (np.arange(2 ** inputs)[:, None] >> np.arange(inputs)) & 1 == 1
  size = coalitions.sum(1, keepdims=True)
  w = lambda s: math.factorial(s) * math.factorial(inputs - 1 - s) / math.factorial(inputs)
  weight_in = np.vectorize(lambda s: w(s - 1) if s > 0 else 0.0)(size)
  weight_out = np.vectorize(lambda s: w(s) if s < inputs else 0.0)(size)
  return coalitions, np.where(coalitions, weight_in, -weight_out)


def baseline_shapley(value, x: jax.Array, baseline: jax.Array) -> jax.Array:
  """Exact baseline Shapley values of ``value`` at one point ``x`` [n] against ``baseline`` [n].

  Vmap it over states (and seeds); ``n`` may be any small number of inputs (`shapley_weights`).

  Args:
    value: a function of one input [n] to a scalar, e.g. the decision margin.
    x, baseline: [n].

  Returns:
    [n], summing to ``value(x) - value(baseline)``.
  """
  coalitions, weights = shapley_weights(x.shape[-1])
  hybrids = jnp.where(coalitions, x, jnp.broadcast_to(jnp.asarray(baseline, x.dtype), x.shape))  # [2^n, n]
  return jax.vmap(value)(hybrids) @ jnp.asarray(weights, x.dtype)


def unit_range_params(params: dict) -> dict:
  """The same network for inputs ``x' = (x + 1) / 2`` in [0, 1] instead of ``x`` in [-1, 1].

  ``x = 2 x' - 1``, so the first layer's ``x @ W + c`` is ``x' @ (2 W) + (c - sum_i W_i)``: the
  decisions are unchanged and every kernel keeps its sign (a non-negative actor stays one; its
  first bias need not). See the module docstring for why explain reads [-1, 1] runs this way.
  """
  first = params[ACTOR_LAYERS[0]]
  return {**params, ACTOR_LAYERS[0]: {**first, "kernel": 2 * first["kernel"],
                                      "bias": first["bias"] - first["kernel"].sum(axis=0)}}


def to_unit_range(obs):
  """Observations in [-1, 1] mapped to [0, 1] (the inputs of :func:`unit_range_params`' network)."""
  return (obs + 1) / 2
