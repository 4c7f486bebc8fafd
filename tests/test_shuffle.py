"""Tests for the minibatch orders (nnrl.agents.shuffle)."""

import jax
import numpy as np
import pytest

from nnrl.agents.shuffle import shuffle_indices


@pytest.mark.parametrize("n", [1, 2, 8, 100, 2048])
def test_shuffle_indices_is_a_permutation(n):
  orders = jax.vmap(lambda k: shuffle_indices(k, n))(jax.random.split(jax.random.PRNGKey(0), 64))
  for order in np.asarray(orders):
    np.testing.assert_array_equal(np.sort(order), np.arange(n))
  if n >= 8:  # different keys give different orders, and every position moves sometimes
    assert len({tuple(o) for o in np.asarray(orders)}) == 64
    assert (np.asarray(orders) != np.arange(n)).any(axis=0).all()


@pytest.mark.parametrize("num_valid", [0, 1, 5, 13, 195])
def test_valid_indices_come_first_in_random_order(num_valid):
  orders = np.asarray(jax.vmap(lambda k: shuffle_indices(k, 195, num_valid))(
      jax.random.split(jax.random.PRNGKey(1), 32)))
  for order in orders:
    np.testing.assert_array_equal(np.sort(order[:num_valid]), np.arange(num_valid))
    np.testing.assert_array_equal(order[num_valid:], np.arange(num_valid, 195))  # padding, in order
  if num_valid >= 5:
    assert len({tuple(o[:num_valid]) for o in orders}) > 16
