"""Tests for the exponential initialiser."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nnrl


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float16])
def test_shape_dtype_and_non_negative(dtype):
  init = nnrl.exponential(100.0)
  values = init(jax.random.key(0), (7, 3), dtype)
  assert values.shape == (7, 3)
  assert values.dtype == dtype
  assert bool(jnp.all(values >= 0))


@pytest.mark.parametrize("rate", [1.0, 100.0])
def test_sample_mean_and_std_match_the_rate(rate):
  values = np.asarray(nnrl.exponential(rate)(jax.random.key(1), (200_000,)))
  # Exp(rate): mean = std = 1 / rate; the standard error of the mean is
  # (1/rate)/sqrt(n) ~ 0.2% here, so 2% is a loose but failing-capable bound.
  np.testing.assert_allclose(values.mean(), 1.0 / rate, rtol=0.02)
  np.testing.assert_allclose(values.std(), 1.0 / rate, rtol=0.02)


def test_works_as_flax_kernel_init():
  import flax.linen as nn

  layer = nn.Dense(4, kernel_init=nnrl.exponential(), bias_init=nnrl.exponential())
  params = layer.init(jax.random.key(2), jnp.ones((1, 3)))
  leaves = jax.tree.leaves(params)
  assert all(bool(jnp.all(x >= 0)) for x in leaves)


@pytest.mark.parametrize("rate", [0.0, -1.0])
def test_non_positive_rate_raises(rate):
  with pytest.raises(ValueError, match="rate"):
    nnrl.exponential(rate)
