"""Non-negative initialisers for actor parameters.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep
  Reinforcement Learning", ECML PKDD 2023 (arXiv:2408.11455), Eq. 4.
"""

import jax
import jax.numpy as jnp
from jax.nn.initializers import Initializer


def exponential(rate: float = 100.0) -> Initializer:
  """Builds an initialiser that draws every value from Exp(rate).

  The paper prints the sample as ``ln(U(0, 1)) / rate``, which is negative; the
  exponential sample it means is ``-ln(U) / rate``, with mean ``1 / rate``. All
  values are ``>= 0``, so an actor starts inside the non-negative set that ASGA
  keeps it in.

  Args:
    rate: the rate ``lambda > 0`` of the distribution (the paper uses 100, so the
      mean weight is 0.01); a Python number or a (possibly traced) scalar.

  Returns:
    An initialiser ``(key, shape, dtype) -> jax.Array`` in the style of
    ``jax.nn.initializers``, usable as a flax ``kernel_init`` or ``bias_init``.

  References:
    Kirtas et al., 2023, "Using Part-based Representations for Explainable Deep
    Reinforcement Learning".
  """
  # A traced rate (a hyperparameter sweep vmaps over it) cannot be checked here.
  if isinstance(rate, (int, float)) and not rate > 0:
    raise ValueError(f"exponential: rate must be > 0, got {rate!r}")

  def init(key: jax.Array, shape, dtype=jnp.float32) -> jax.Array:
    # jax.random.exponential draws -log(U) with the right tail handling, rate 1.
    return jax.random.exponential(key, shape, dtype) / jnp.asarray(rate, dtype)

  return init
