"""Random minibatch orders, from one single-operand sort."""

import jax
import jax.numpy as jnp


def shuffle_indices(key: jax.Array, n: int, num_valid: jax.Array | None = None) -> jax.Array:
  """A random permutation of ``range(n)`` [n] int32.

  With ``num_valid`` (an int32 [] that may be traced), the indices below it come first in a
  random order and the rest follow in index order: the order of an episode's real steps in a
  buffer padded to a fixed length.

  Deliberately not ``jax.random.permutation``: XLA on CPU runs that as two key-value sorts,
  which cost more than a whole epoch of minibatch steps here (bench/vs_brax.py measured
  0.93 ms of a 12.7 ms update). The index goes in the low bits of random uint32 words and the
  words are sorted; words whose high bits tie (about one pair per 2048 items) keep index
  order, a negligible bias. Padding words get all-ones high bits, so they sort after every
  valid word (ties again fall to the index, and valid indices are the smaller).
  """
  shift = max(1, (n - 1).bit_length())
  words = jax.random.bits(key, (n,), jnp.uint32) >> shift << shift
  index = jnp.arange(n, dtype=jnp.uint32)
  if num_valid is not None:
    words = jnp.where(index < num_valid, words, jnp.uint32(0xFFFFFFFF) >> shift << shift)
  return (jax.lax.sort(words | index) & ((1 << shift) - 1)).astype(jnp.int32)
