"""Tests for the actor and critic."""

import jax
import jax.numpy as jnp
import numpy as np

import nnrl
from nnrl.networks import ACTOR_LAYERS, FEW_ROWS, Actor, Critic, few_rows_dot, relu2


def test_relu2_by_hand():
  np.testing.assert_array_equal(relu2(jnp.array([-1.0, 0.5, 2.0, 3.5])), [0.0, 0.5, 2.0, 2.0])


def test_actor_shapes_and_layer_names():
  actor = Actor()
  params = actor.init(jax.random.key(0), jnp.zeros((4,)))["params"]
  assert tuple(params) == ACTOR_LAYERS
  assert params["hidden_0"]["kernel"].shape == (4, 10)
  assert params["hidden_1"]["kernel"].shape == (10, 10)
  assert params["output"]["kernel"].shape == (10, 2)
  logits = actor.apply({"params": params}, jnp.full((3, 4), 0.5))
  assert logits.shape == (3, 2)


def test_actor_hidden_response_is_capped():
  # With huge positive weights every hidden unit saturates at 2, so the logits
  # are exactly 2 * sum of the output kernel column plus the bias.
  actor = Actor(kernel_init=jax.nn.initializers.constant(100.0), bias_init=jax.nn.initializers.zeros)
  params = actor.init(jax.random.key(0), jnp.zeros((4,)))["params"]
  logits = actor.apply({"params": params}, jnp.ones((4,)))
  np.testing.assert_allclose(logits, [2.0 * 10 * 100.0] * 2)


def test_exponential_actor_is_non_negative():
  actor = Actor(kernel_init=nnrl.exponential(), bias_init=nnrl.exponential())
  params = actor.init(jax.random.key(1), jnp.zeros((4,)))
  assert all(bool(jnp.all(x >= 0)) for x in jax.tree.leaves(params))


def test_critic_shape():
  critic = Critic()
  params = critic.init(jax.random.key(0), jnp.zeros((4,)))
  assert critic.apply(params, jnp.zeros((5, 4))).shape == (5,)


def test_few_rows_dot_is_the_matrix_product_by_hand_and_keeps_it_for_many_rows():
  numbers = ((((1,), (0,)), ((), ())))
  x, w = jnp.array([[1.0, 2.0, 3.0]]), jnp.array([[1.0, 0.0], [0.5, 2.0], [-1.0, 1.0]])
  assert few_rows_dot(x, w, numbers).tolist() == [[-1.0, 7.0]]  # 1 + 1 - 3, 0 + 4 + 3
  key_x, key_w = jax.random.split(jax.random.PRNGKey(0))
  w = jax.random.normal(key_w, (10, 10))
  for rows in (1, 8, FEW_ROWS, FEW_ROWS + 1, 195):
    x = jax.random.normal(key_x, (rows, 10))
    np.testing.assert_allclose(few_rows_dot(x, w, numbers), x @ w, rtol=1e-5, atol=1e-5)
  many = jax.random.normal(key_x, (FEW_ROWS + 1, 10))
  assert jnp.array_equal(few_rows_dot(many, w, numbers), jax.lax.dot_general(many, w, numbers))
