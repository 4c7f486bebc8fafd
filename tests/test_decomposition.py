"""The network read layer by layer (nnrl.analysis.decomposition): responses and the cancellation ratio, by hand."""

import jax
import jax.numpy as jnp
import numpy as np
from hand_actors import drawn_actor, hand_actor, uniform_states

import nnrl
from nnrl.analysis import decomposition
from nnrl.networks import Actor


def test_layer_responses_match_the_flaxdrawn_actor():
  params = Actor().init(jax.random.key(0), jnp.zeros((4,)))["params"]
  obs = uniform_states(8)
  responses = decomposition.layer_responses(params, obs)
  np.testing.assert_allclose(responses["output"], Actor().apply({"params": params}, obs), rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(responses["probabilities"].sum(-1), 1.0, rtol=1e-6)
  assert responses["hidden_0"].shape == responses["hidden_1"].shape == (8, 10)
  assert float(responses["hidden_0"].min()) >= 0.0 and float(responses["hidden_0"].max()) <= 2.0


def test_cancellation_ratio_one_layer_by_hand():
  # Input [1, 1], weights [1, -1]: terms 1 and -1, so half the evidence cancels. The unit's
  # response is 0, so the later layers have no non-zero term and score 0.
  params = hand_actor(([[1.0], [-1.0]], [0.0]), ([[3.0]], [0.0]), ([[2.0, -5.0]], [0.0, 0.0]))
  ratios = decomposition.cancellation_ratio(params, jnp.ones((1, 2)))
  assert float(ratios["total"]) == 0.5
  assert float(ratios["hidden_0"]) == 0.5
  assert float(ratios["hidden_1"]) == 0.0 and float(ratios["output"]) == 0.0


def test_cancellation_ratio_three_layers_by_hand():
  # h0 = relu2(2 - 1) = 1, h1 = 1, logits terms 1 and -3.
  # Negative: 1 + 0 + 3 = 4 of total 3 + 1 + 4 = 8.
  params = hand_actor(([[2.0], [-1.0]], [0.0]), ([[1.0]], [0.0]), ([[1.0, -3.0]], [0.0, 0.0]))
  ratios = decomposition.cancellation_ratio(params, jnp.ones((1, 2)))
  np.testing.assert_allclose([ratios[k] for k in ("total", "hidden_0", "hidden_1", "output")],
                             [0.5, 1 / 3, 0.0, 0.75], rtol=1e-6)


def test_cancellation_ratio_biases_and_mask():
  # Bias -1 is one more negative term: (1 + 1) / (1 + 1 + 1) with biases, 1 / 2 without.
  params = hand_actor(([[1.0], [-1.0]], [-1.0]), ([[1.0]], [0.0]), ([[1.0, 1.0]], [0.0, 0.0]))
  states = jnp.ones((1, 2))
  assert float(decomposition.cancellation_ratio(params, states)["total"]) == 0.5
  np.testing.assert_allclose(decomposition.cancellation_ratio(params, states, include_biases=True)["total"], 2 / 3)
  # A masked-out state does not count: [1, 0] alone has no negative term.
  masked = decomposition.cancellation_ratio(params, jnp.array([[1.0, 0.0], [1.0, 1.0]]), jnp.array([1.0, 0.0]))
  assert float(masked["hidden_0"]) == 0.0


def test_cancellation_ratio_is_zero_for_non_negative_actor_and_positive_otherwise():
  non_negative = drawn_actor(nnrl.exponential(1.0), nnrl.exponential(10.0))
  signed = drawn_actor(jax.nn.initializers.lecun_normal())
  states = uniform_states()
  ratios = decomposition.cancellation_ratio(non_negative, states)
  assert all(float(r) == 0.0 for r in ratios.values())
  assert float(decomposition.cancellation_ratio(signed, states)["total"]) > 0.1
