"""The acting network read layer by layer: its responses, its exact parts, and how much evidence cancels.

The one reader of an actor's (or a DQN Q-network's) weights that the explanations
(``nnrl.analysis.attribution``, ``nnrl.analysis.faithfulness``), ``nnrl.explain``,
``nnrl.diagnose`` and the video panel share; every other reading is built on these three:

* :func:`layer_responses`: the forward pass, every layer's response;
* :func:`decompose`: the outputs as one part per input and a rest (the Jacobian of the state's
  linear piece; ``nnrl.analysis.attribution``'s module docstring says what the parts mean);
* :func:`cancellation_ratio`: the share of the weighted evidence ``x_i * W_ij`` that is negative.

Both walk the layers through :func:`_layers`, the forward pass written once here. Why not
``nnrl.networks.Actor.apply``: the reading needs each layer's pre-activation (which ReLU2 piece
a unit is in) and runs in numpy float64 for the video panel as well as in JAX; and the flax
module writes a product of few rows elementwise (``nnrl.networks.few_rows_dot``, for training's
speed), which can differ from ``x @ kernel`` in the last bit. tests/test_explain.py checks that
the responses equal the flax actor's to float precision.

Definitions (also in explain.md): the contributions of layer ``k`` on state ``s`` are the terms
``x_i * W_ij`` [in, out], with ``x`` the observation for the first layer and the ReLU2 response
of the layer below after. The cancellation ratio is ``sum |min(term, 0)| / sum |term|`` pooled
over states, units and (for the total) layers. Biases are not terms by default
(``include_biases=False``): the ratio measures how much of the evidence the weights bring in is
cancelled. A non-negative actor on non-negative inputs has none: its ratio is 0.
"""

import functools
from collections.abc import Iterator

import jax
import jax.numpy as jnp

from nnrl.architecture import ACTOR_LAYERS
from nnrl.networks import RELU_CAP


def _layers(params: dict, obs, xp=jnp) -> Iterator[tuple[str, object, object, object]]:
  """(layer name, kernel, pre-activation, response) of each layer in turn: ReLU2 hidden layers, a linear output."""
  x = obs
  for name in ACTOR_LAYERS:
    kernel = params[name]["kernel"]
    pre = x @ kernel + params[name]["bias"]
    x = pre if name == ACTOR_LAYERS[-1] else xp.clip(pre, 0.0, RELU_CAP)
    yield name, kernel, pre, x


def layer_responses(params: dict, obs: jax.Array) -> dict[str, jax.Array]:
  """Every layer's response of the network (the maths of `nnrl.networks.Actor`).

  Args:
    params: the acting network's flax params, layers named by ``nnrl.architecture.ACTOR_LAYERS``.
    obs: observations [..., inputs].

  Returns:
    {"observation": [..., inputs], "hidden_0" and "hidden_1": [..., units] (ReLU2), "output":
    logits (or Q-values) [..., A], "probabilities": their softmax [..., A]}.
  """
  responses = {"observation": obs}
  for name, _, _, x in _layers(params, obs):
    responses[name] = x
  responses["probabilities"] = jax.nn.softmax(responses[ACTOR_LAYERS[-1]], axis=-1)
  return responses


def decompose(params: dict, obs, xp=jnp) -> dict:
  """The network's outputs on ``obs`` as a sum of one part per input and a rest.

  The one decomposition that the faithfulness numbers, nnrl.explain and the video panel
  (``nnrl.video.panel``, in float64 numpy: ``xp=numpy``) share.

  Args:
    params: the acting network's flax params (layers named by ``nnrl.architecture.ACTOR_LAYERS``).
    obs: observations [..., inputs].
    xp: the array module, ``jax.numpy`` (jittable) or ``numpy``.

  Returns:
    {"output": [..., A], "parts": [..., inputs, A] (``x_i * J_ia``), "rest": [..., A] (biases and
    the constants of the saturated units: ``output - sum_i parts``), "jacobian": [..., inputs, A]
    (``J``), "linear": [..., units of every hidden layer] (True where a unit is in its linear
    piece), and each hidden layer's response by its name}.
  """
  jacobian, responses, linear_units = None, {}, []  # jacobian [..., inputs, units] so far
  for name, kernel, pre, x in _layers(params, obs, xp):
    jacobian = xp.broadcast_to(kernel, obs.shape[:-1] + kernel.shape) if jacobian is None else jacobian @ kernel
    if name != ACTOR_LAYERS[-1]:
      linear = (pre > 0) & (pre < RELU_CAP)  # the unit passes changes of its input on
      linear_units.append(linear)
      jacobian = jacobian * linear[..., None, :]
      responses[name] = x
  parts = obs[..., :, None] * jacobian
  return {**responses, "output": x, "parts": parts, "rest": x - parts.sum(axis=-2), "jacobian": jacobian,
          "linear": xp.concatenate(linear_units, axis=-1)}


@functools.partial(jax.jit, static_argnames=("include_biases",))
def cancellation_ratio(params: dict, states: jax.Array, mask: jax.Array | None = None,
                       include_biases: bool = False) -> dict[str, jax.Array]:
  """Share of the network's weighted evidence that is negative, i.e. cancels other evidence.

  Args:
    params: the acting network's flax params.
    states: observations [..., inputs].
    mask: optional weights [...] (1 = a state to count, 0 = padding), e.g. rollout liveness.
    include_biases: whether each bias counts as one more term (input 1) per unit and state.

  Returns:
    {"total": [], and one [] per layer name}: ``sum |negative terms| / sum |terms|`` pooled
    over states and units; 0 where there are no non-zero terms.
  """
  responses = layer_responses(params, states)
  weight = jnp.ones(states.shape[:-1]) if mask is None else jnp.asarray(mask, jnp.float32)
  layer_inputs = ("observation",) + ACTOR_LAYERS[:-1]
  negative, total, ratios = 0.0, 0.0, {}
  for name, input_name in zip(ACTOR_LAYERS, layer_inputs):
    terms = responses[input_name][..., :, None] * params[name]["kernel"]  # [..., in, out]
    terms = terms.reshape(terms.shape[:-2] + (-1,))
    if include_biases:
      bias = params[name]["bias"]
      bias = jnp.broadcast_to(bias, terms.shape[:-1] + bias.shape)
      terms = jnp.concatenate([terms, bias], axis=-1)
    layer_negative = jnp.sum(weight * jnp.sum(jnp.abs(jnp.minimum(terms, 0.0)), -1))
    layer_total = jnp.sum(weight * jnp.sum(jnp.abs(terms), -1))
    ratios[name] = jnp.where(layer_total > 0, layer_negative / jnp.maximum(layer_total, 1e-30), 0.0)
    negative, total = negative + layer_negative, total + layer_total
  ratios["total"] = jnp.where(total > 0, negative / jnp.maximum(total, 1e-30), 0.0)
  return ratios
