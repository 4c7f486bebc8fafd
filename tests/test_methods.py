"""Tests of nnrl.methods: each method's initial actor."""

import jax
import numpy as np
import pytest

from nnrl.methods import METHODS, init_actor


@pytest.mark.parametrize("bias", [0.0, 0.02])
def test_constant_biases_with_exponential_weights(bias):
  # The first author's exp_init + fill_bias: weights from Exp(rate), every bias the constant.
  key = jax.random.key(4)
  drawn = init_actor(METHODS["asga"], key, 4, 2, 100.0)
  filled = init_actor(METHODS["asga"], key, 4, 2, 100.0, bias=bias)
  assert set(filled) == {"hidden_0", "hidden_1", "output"}
  for layer in filled:
    np.testing.assert_array_equal(filled[layer]["bias"], np.full(filled[layer]["bias"].shape, bias, np.float32))
    np.testing.assert_array_equal(filled[layer]["kernel"], drawn[layer]["kernel"])  # the same draw
    assert np.all(np.asarray(filled[layer]["kernel"]) >= 0)
  # Exp(100) biases, for contrast: positive, mean about 1/100, none equal to the constant.
  biases = np.concatenate([np.asarray(drawn[layer]["bias"]) for layer in drawn])
  assert np.all(biases > 0) and not np.any(biases == bias)


def test_the_baselines_keep_their_weights_and_take_the_constant():
  key = jax.random.key(1)
  own = init_actor(METHODS["csga-kaiming"], key, 4, 2)
  filled = init_actor(METHODS["csga-kaiming"], key, 4, 2, bias=0.5)
  for layer in own:
    assert not np.any(own[layer]["bias"])  # flax's zeros
    np.testing.assert_array_equal(filled[layer]["bias"], 0.5)
    np.testing.assert_array_equal(filled[layer]["kernel"], own[layer]["kernel"])
