"""The actor and critic of the paper (flax.linen).

Both are 4 -> 10 -> 10 -> out multilayer perceptrons with separate parameter
trees: only the actor is constrained to be non-negative, so the two must never
share a layer.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep
  Reinforcement Learning", ECML PKDD 2023, Section 4.
"""

import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.nn.initializers import Initializer

from nnrl.architecture import ACTOR_LAYERS, HIDDEN_LAYERS

RELU_CAP = 2.0
# The most rows (samples) a Dense layer's product is written out elementwise for (few_rows_dot).
FEW_ROWS = 16


def few_rows_dot(lhs: jax.Array, rhs: jax.Array, dimension_numbers, precision=None,
                 preferred_element_type=None) -> jax.Array:
  """A Dense layer's ``lhs @ kernel``, as a broadcast product and a sum when ``lhs`` has few rows.

  Why not ``lax.dot_general`` (flax's default) everywhere: vmapped over runs, a layer's
  product is a batched dot, which XLA:CPU computes as one small matrix product per run, and at
  Algorithm 1's sizes (a minibatch of 8 samples, or the one observation acted on, times a
  4 x 10 or 10 x 10 kernel) that call's fixed cost is most of the time: about 50 us per
  product for 32 runs, 12 of them in each minibatch step. Written as
  ``sum(lhs[..., None, :] * kernel.T, -1)`` it is one fusion that XLA vectorises across the
  runs; an Algorithm 1 chunk of the ``paper`` preset runs 2.1x faster so (bench/
  algorithm1_profile.py). For more rows (a whole episode of 195 as one minibatch, the
  vectorised agent's minibatches, an explanation's states) the matrix product is faster and
  is kept. The two forms can differ in the last bit of a sum; which one a layer uses depends
  only on its own shapes, never on how many runs are vmapped beside it. ``precision`` and
  ``preferred_element_type`` reach only the matrix product: the networks are float32, where
  the elementwise form has nothing to choose.
  """
  (lhs_contract, rhs_contract), batch = dimension_numbers
  rows = math.prod(lhs.shape[:-1])
  plain = tuple(lhs_contract) == (lhs.ndim - 1,) and tuple(rhs_contract) == (0,) and rhs.ndim == 2
  if rows > FEW_ROWS or not plain or any(batch):
    return jax.lax.dot_general(lhs, rhs, dimension_numbers, precision=precision,
                               preferred_element_type=preferred_element_type)
  return jnp.sum(lhs[..., None, :] * rhs.T, axis=-1)


def relu2(x: jax.Array) -> jax.Array:
  """ReLU capped at 2, ``min(max(x, 0), 2)``: the paper's "ReLU2"."""
  return jnp.clip(x, 0.0, RELU_CAP)


class Actor(nn.Module):
  """Policy network: observation [..., 4] -> action logits [..., num_actions].

  The hidden activations are ReLU2; the policy is ``softmax(logits)``. The
  logits (not the probabilities) are returned so that log-probabilities come
  from a numerically safe ``log_softmax``.

  Attributes:
    num_actions: number of discrete actions (2 for the cart-pole).
    hidden_sizes: widths of the hidden layers.
    kernel_init: initialiser of every weight matrix.
    bias_init: initialiser of every bias.
  """

  num_actions: int = 2
  hidden_sizes: Sequence[int] = (10, 10)
  kernel_init: Initializer = nn.initializers.lecun_normal()
  bias_init: Initializer = nn.initializers.zeros_init()

  @nn.compact
  def __call__(self, observation: jax.Array) -> jax.Array:
    x = observation
    for name, width in zip(HIDDEN_LAYERS, self.hidden_sizes, strict=True):
      x = relu2(nn.Dense(width, kernel_init=self.kernel_init, bias_init=self.bias_init, dot_general=few_rows_dot,
                         name=name)(x))
    return nn.Dense(
        self.num_actions, kernel_init=self.kernel_init, bias_init=self.bias_init, dot_general=few_rows_dot,
        name=ACTOR_LAYERS[-1]
    )(x)


class Critic(nn.Module):
  """Value network: observation [..., 4] -> state value [...] (ReLU hidden layers).

  The paper initialises the critic from a normal distribution; flax's default
  LeCun-normal kernels and zero biases are that.

  Attributes:
    hidden_sizes: widths of the hidden layers.
  """

  hidden_sizes: Sequence[int] = (10, 10)

  @nn.compact
  def __call__(self, observation: jax.Array) -> jax.Array:
    x = observation
    for width in self.hidden_sizes:
      x = nn.relu(nn.Dense(width, dot_general=few_rows_dot)(x))
    return nn.Dense(1, dot_general=few_rows_dot)(x)[..., 0]
