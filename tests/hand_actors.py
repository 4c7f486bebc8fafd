"""Small actors for the tests of the network's reading: drawn, made by hand, and one whose decision is known."""

import jax
import jax.numpy as jnp
import numpy as np


def drawn_actor(kernel_init, bias_init=jax.nn.initializers.zeros, seed=0):
  """4 -> 10 -> 10 -> 2 actor params drawn directly (faster than flax's eager init)."""
  keys = iter(jax.random.split(jax.random.key(seed), 6))
  shapes = {"hidden_0": (4, 10), "hidden_1": (10, 10), "output": (10, 2)}
  return {name: {"kernel": kernel_init(next(keys), shape), "bias": bias_init(next(keys), shape[1:])}
          for name, shape in shapes.items()}


def hand_actor(*kernels_and_biases):
  """Hand-made actor params from (kernel, bias) pairs, one per layer of ACTOR_LAYERS."""
  return {name: {"kernel": jnp.asarray(k, jnp.float32), "bias": jnp.asarray(b, jnp.float32)}
          for name, (k, b) in zip(("hidden_0", "hidden_1", "output"), kernels_and_biases)}


def pole_angle_actor():
  """Non-negative actor: forward logit 3 * min(2 * pole angle, 2), backward logit 3.

  At pole angle 0.5 both actions have probability 0.5; forward wins above, backward below.
  """
  hidden_0 = np.zeros((4, 10)); hidden_0[2, 0] = 2.0
  hidden_1 = np.zeros((10, 10)); hidden_1[0, 0] = 1.0
  output = np.zeros((10, 2)); output[0, 0] = 3.0
  return hand_actor((hidden_0, np.zeros(10)), (hidden_1, np.zeros(10)), (output, [0.0, 3.0]))


def uniform_states(n=64, seed=0):
  return jax.random.uniform(jax.random.key(seed), (n, 4))
