"""Tests for the agents' optimiser chains (nnrl.agents.optimizers)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import nnrl
from nnrl.agents.optimizers import adam, clip_by_global_norm, make_optimizer, set_learning_rate


@pytest.mark.parametrize("grads, expected", [
    ({"a": jnp.array([3.0, 4.0])}, [0.3, 0.4]),  # norm 5 > 0.5: scaled by 0.1
    ({"a": jnp.array([0.3]), "b": jnp.array([0.4])}, [0.3, 0.4]),  # norm 0.5: clipped to itself
    ({"a": jnp.array([0.1, 0.2])}, [0.1, 0.2]),  # below: unchanged
    ({"a": jnp.zeros(2)}, [0.0, 0.0]),  # zero norm: no 0/0
])
def test_clip_by_global_norm_by_hand(grads, expected):
  clipped, _ = clip_by_global_norm(0.5).update(grads, optax.EmptyState())
  np.testing.assert_allclose(np.concatenate([np.ravel(x) for x in jax.tree.leaves(clipped)]), expected, rtol=1e-6)
  reference, _ = optax.clip_by_global_norm(0.5).update(grads, optax.EmptyState())
  for a, b in zip(jax.tree.leaves(clipped), jax.tree.leaves(reference)):
    np.testing.assert_allclose(a, b, rtol=1e-6)


def test_chain_clips_steps_and_projects_by_hand():
  params = jnp.array([0.02, 0.01])
  tx = make_optimizer("sgd", max_grad_norm=0.5, projection=nnrl.asga)
  state = set_learning_rate(tx.init(params), jnp.float32(0.1))
  grads = jnp.array([3.0, -4.0])  # norm 5: clipped to [0.3, -0.4]
  updates, _ = tx.update(grads, state, params)
  # sgd: -0.1 * [0.3, -0.4] = [-0.03, 0.04]; then |.|: |0.02 - 0.03| = 0.01, 0.05
  np.testing.assert_allclose(optax.apply_updates(params, updates), [0.01, 0.05], atol=1e-7)


def test_adam_is_optax_adam_to_a_rounding():
  # nnrl's Adam only reorders the bias corrections' roundings (nnrl.agents.optimizers).
  params = {"w": jnp.array([[0.5, -1.0], [2.0, 0.25]]), "b": jnp.array([0.1, -0.3])}
  ours, theirs = adam(1e-2), optax.adam(1e-2)
  ours_state, theirs_state = ours.init(params), theirs.init(params)
  ours_params = theirs_params = params
  for step in range(20):
    grads = jax.tree.map(lambda p: jnp.sin(p * (step + 1)), ours_params)  # any changing gradient
    ours_updates, ours_state = ours.update(grads, ours_state, ours_params)
    theirs_updates, theirs_state = theirs.update(grads, theirs_state, theirs_params)
    for a, b in zip(jax.tree.leaves(ours_updates), jax.tree.leaves(theirs_updates), strict=True):
      np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-9)
    ours_params = optax.apply_updates(ours_params, ours_updates)
    theirs_params = optax.apply_updates(theirs_params, theirs_updates)
  assert int(ours_state[0].count) == 20


def test_max_grad_norm_zero_clips_nothing():
  params = jnp.array([0.02, 0.01])
  tx = make_optimizer("sgd", max_grad_norm=0.0, projection=nnrl.asga)
  clipped = make_optimizer("sgd", max_grad_norm=0.5, projection=nnrl.asga)
  # The same state structure either way (a run's checkpoints and set_learning_rate rely on it).
  assert jax.tree.structure(tx.init(params)) == jax.tree.structure(clipped.init(params))
  state = set_learning_rate(tx.init(params), jnp.float32(0.1))
  updates, _ = tx.update(jnp.array([3.0, -4.0]), state, params)
  # sgd: -0.1 * [3, -4] = [-0.3, 0.4]; then |.|: |0.02 - 0.3| = 0.28, 0.41
  np.testing.assert_allclose(optax.apply_updates(params, updates), [0.28, 0.41], atol=1e-7)
