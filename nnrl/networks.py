"""The actor and critic of the paper (flax.linen).

Both are 4 -> 10 -> 10 -> out multilayer perceptrons with separate parameter
trees: only the actor is constrained to be non-negative, so the two must never
share a layer.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep
  Reinforcement Learning", ECML PKDD 2023, Section 4.
"""

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.nn.initializers import Initializer

# Names of the actor's Dense layers, in order; nnrl.explain reads them.
ACTOR_LAYERS = ("hidden_0", "hidden_1", "output")
RELU_CAP = 2.0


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
    for name, width in zip(ACTOR_LAYERS[:-1], self.hidden_sizes, strict=True):
      x = relu2(nn.Dense(width, kernel_init=self.kernel_init, bias_init=self.bias_init, name=name)(x))
    return nn.Dense(
        self.num_actions, kernel_init=self.kernel_init, bias_init=self.bias_init, name=ACTOR_LAYERS[-1]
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
      x = nn.relu(nn.Dense(width)(x))
    return nn.Dense(1)(x)[..., 0]
