"""Tests for PPO's shared maths (nnrl.agents.ppo): GAE and the losses by hand."""

import jax
import jax.numpy as jnp
import numpy as np

from nnrl.agents.ppo import actor_loss, critic_loss, gae
from nnrl.networks import Actor, Critic


def test_gae_by_hand():
  # One env, three steps. Step 0 continues, step 1 is a time-limit end
  # (bootstrapped from the state it reached), step 2 is a failure.
  values = jnp.array([[1.0], [2.0], [3.0]])
  next_values = jnp.array([[2.0], [10.0], [7.0]])
  rewards = jnp.ones((3, 1))
  terminated = jnp.array([[0.0], [0.0], [1.0]])
  episode_end = jnp.array([[0.0], [1.0], [1.0]])
  gamma, lam = 0.5, 0.5
  advantages, returns = gae(values, next_values, rewards, terminated, episode_end, gamma, lam)
  d2 = 1.0 - 3.0  # failure: no bootstrap
  d1 = 1.0 + 0.5 * 10.0 - 2.0  # truncation: bootstrap, but no flow from step 2
  d0 = 1.0 + 0.5 * 2.0 - 1.0
  expected = np.array([[d0 + 0.25 * d1], [d1], [d2]])
  np.testing.assert_allclose(advantages, expected, rtol=1e-6)
  np.testing.assert_allclose(returns, expected + np.asarray(values), rtol=1e-6)


def test_gae_without_a_batch_axis():
  advantages, _ = gae(jnp.zeros(3), jnp.zeros(3), jnp.ones(3), jnp.array([0.0, 0.0, 1.0]),
                      jnp.array([0.0, 0.0, 1.0]), 1.0, 1.0)
  np.testing.assert_allclose(advantages, [3.0, 2.0, 1.0])


def _batch(n=6, seed=0):
  keys = jax.random.split(jax.random.key(seed), 4)
  return (jax.random.uniform(keys[0], (n, 4)), jax.random.bernoulli(keys[1], 0.5, (n,)).astype(jnp.int32),
          -0.7 + 0.1 * jax.random.normal(keys[2], (n,)), jax.random.normal(keys[3], (n,)))


def test_actor_loss_by_hand():
  actor = Actor()
  params = actor.init(jax.random.key(1), jnp.zeros(4))["params"]
  obs, action, old_log_prob, advantage = _batch()
  loss, (entropy, kl) = actor_loss(actor, params, obs, action, old_log_prob, advantage, 0.2, 0.01)
  log_probs = np.asarray(jax.nn.log_softmax(actor.apply({"params": params}, obs)), np.float64)
  new = log_probs[np.arange(6), np.asarray(action)]
  ratio = np.exp(new - np.asarray(old_log_prob))
  adv = np.asarray(advantage)
  surrogate = np.minimum(ratio * adv, np.clip(ratio, 0.8, 1.2) * adv).mean()
  expected_entropy = -(np.exp(log_probs) * log_probs).sum(-1).mean()
  np.testing.assert_allclose(loss, -surrogate - 0.01 * expected_entropy, rtol=1e-5)
  np.testing.assert_allclose(entropy, expected_entropy, rtol=1e-5)
  np.testing.assert_allclose(kl, ((ratio - 1) - (new - np.asarray(old_log_prob))).mean(), rtol=1e-4, atol=1e-7)


def test_a_mask_means_over_the_real_samples_only():
  # The padded batch with a mask equals the real samples alone, loss and gradient.
  actor, critic = Actor(), Critic()
  actor_params = actor.init(jax.random.key(1), jnp.zeros(4))["params"]
  critic_params = critic.init(jax.random.key(2), jnp.zeros(4))["params"]
  obs, action, old_log_prob, advantage = _batch(8)
  mask = jnp.array([1, 1, 1, 1, 1, 0, 0, 0], jnp.float32)
  real = lambda x: x[:5]
  grad_actor = jax.value_and_grad(lambda p, *a: actor_loss(actor, p, *a)[0])
  masked = grad_actor(actor_params, obs, action, old_log_prob, advantage, 0.2, 0.0, mask)
  alone = grad_actor(actor_params, real(obs), real(action), real(old_log_prob), real(advantage), 0.2, 0.0)
  for a, b in zip(jax.tree.leaves(masked), jax.tree.leaves(alone)):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
  returns = jnp.arange(8.0)
  masked = jax.value_and_grad(critic_loss, argnums=1)(critic, critic_params, obs, returns, mask)
  alone = jax.value_and_grad(critic_loss, argnums=1)(critic, critic_params, real(obs), real(returns))
  for a, b in zip(jax.tree.leaves(masked), jax.tree.leaves(alone)):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
