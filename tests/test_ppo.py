"""Tests for the PPO trainer: GAE by hand, and short real training runs."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from nnrl.envs import WheeledCartPole, wrap_for_training
from nnrl.methods import METHODS
from nnrl.ppo import HParams, PPOConfig, gae, make_train

SMALL = PPOConfig(num_envs=8, rollout_length=16, minibatch_size=32, update_epochs=2, episodes=40,
                  updates_per_chunk=4)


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


def test_bad_minibatch_is_rejected():
  env = wrap_for_training(WheeledCartPole(), 195)
  with pytest.raises(ValueError, match="minibatch-size 48 does not divide"):
    make_train(PPOConfig(num_envs=8, rollout_length=16, minibatch_size=48), env, METHODS["asga"])


@pytest.fixture(scope="module")
def env():
  return wrap_for_training(WheeledCartPole(), 195)


_COMPILED = {}


def _programs(env, method):
  """One trainer and one compile per method for the whole module (two runs each)."""
  if method not in _COMPILED:
    trainer = make_train(SMALL, env, METHODS[method])
    _COMPILED[method] = (jax.jit(jax.vmap(trainer.init)), jax.jit(jax.vmap(trainer.run_chunk)))
  return _COMPILED[method]


def _run(env, method, actor_lrs, chunks, seeds=(0, 1)):
  init, chunk = _programs(env, method)
  keys = jnp.stack([jax.random.PRNGKey(i) for i in seeds])
  hparams = HParams(jnp.asarray(actor_lrs, jnp.float32), jnp.full((2,), 0.003), jnp.full((2,), 100.0))
  state = init(keys, hparams)
  initial, metrics = state.actor_params, None
  for _ in range(chunks):
    state, metrics = chunk(state)
  return initial, state, metrics, chunk


@pytest.mark.parametrize("method", ["asga", "csga-kaiming"])
def test_short_training_keeps_actor_non_negative(env, method):
  initial, state, metrics, chunk = _run(env, method, [0.1, 0.1], chunks=2)
  for leaf in jax.tree.leaves(state.actor_params):
    assert bool(jnp.all(leaf >= 0)), method
  moved = [float(jnp.abs(a - b).max()) for a, b in zip(jax.tree.leaves(state.actor_params), jax.tree.leaves(initial))]
  assert max(moved) > 0  # the actor did learn something
  assert metrics.actor_loss.shape == (2, SMALL.updates_per_chunk)
  assert np.all(np.asarray(state.update) == 2 * SMALL.updates_per_chunk)
  # Episodes were logged in order: lengths >= 1, returns equal lengths (reward 1).
  episodes = np.asarray(state.episodes)
  assert np.all(episodes > 0)
  log = np.asarray(state.episode_log)
  for run in range(2):
    n = min(episodes[run], SMALL.episodes)
    assert np.all(log[run, :n, 1] >= 1)
    np.testing.assert_array_equal(log[run, :n, 0], log[run, :n, 1])
    assert np.all((log[run, :n, 2] > 0) & (log[run, :n, 2] <= 1))
  # Different seeds, different runs.
  assert not np.array_equal(log[0], log[1])


def test_unconstrained_actor_goes_negative(env):
  _, state, _, _ = _run(env, "unconstrained", [0.1, 0.1], chunks=1)
  assert min(float(leaf.min()) for leaf in jax.tree.leaves(state.actor_params)) < 0


def test_run_freezes_once_its_episodes_are_done(env):
  _, state, metrics, chunk = _run(env, "asga", [0.1, 0.1], chunks=2)
  while int(state.episodes.min()) < SMALL.episodes:
    state, metrics = chunk(state)
  frozen = state.actor_params
  state, metrics = chunk(state)
  assert not bool(metrics.applied.any())
  for a, b in zip(jax.tree.leaves(frozen), jax.tree.leaves(state.actor_params)):
    np.testing.assert_array_equal(a, b)


def test_nonfinite_update_stops_only_that_run(env):
  # An infinite learning rate makes run 1's update non-finite at once (a merely
  # huge one saturates ReLU2 and its gradient vanishes instead); run 0 goes on.
  _, state, metrics, _ = _run(env, "unconstrained", [0.1, float("inf")], chunks=1)
  bad = np.asarray(state.nonfinite_update)
  assert bad[0] == -1 and bad[1] == 0
  for leaf in jax.tree.leaves(state.actor_params):
    assert bool(jnp.all(jnp.isfinite(leaf)))  # run 1 kept its last good parameters
  assert bool(metrics.applied[0].all()) and not bool(metrics.applied[1].any())


def test_same_seed_is_bitwise_identical_and_chunk_compiles_once(env):
  _, state, _, chunk = _run(env, "asga", [0.1, 0.1], chunks=2, seeds=(3, 3))
  assert chunk._cache_size() == 1  # the second call reused the first compile
  for leaf in jax.tree.leaves((state.actor_params, state.critic_params, state.episode_log)):
    np.testing.assert_array_equal(leaf[0], leaf[1])


def test_whole_run_program_equals_the_chunked_run(env):
  # trainer.train is the whole run as one program; the CLI runs the same updates
  # chunk by chunk and stops once every seed has its episodes.
  trainer = make_train(SMALL, env, METHODS["asga"])
  keys = jnp.stack([jax.random.PRNGKey(i) for i in (0, 1)])
  hparams = HParams(jnp.full((2,), 0.1), jnp.full((2,), 0.003), jnp.full((2,), 100.0))
  whole, metrics = jax.jit(jax.vmap(trainer.train))(keys, hparams)
  assert metrics.actor_loss.shape == (2, SMALL.max_chunks, SMALL.updates_per_chunk)
  _, chunked, _, _ = _run(env, "asga", [0.1, 0.1], chunks=0)
  init, chunk = _programs(env, "asga")
  while int(chunked.episodes.min()) < SMALL.episodes:
    chunked, _ = chunk(chunked)
  for a, b in zip(jax.tree.leaves((whole.actor_params, whole.critic_params, whole.episode_log)),
                  jax.tree.leaves((chunked.actor_params, chunked.critic_params, chunked.episode_log))):
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("n", [1, 2, 8, 100, 2048])
def test_shuffle_indices_is_a_permutation(n):
  from nnrl.ppo import shuffle_indices

  orders = jax.vmap(lambda k: shuffle_indices(k, n))(jax.random.split(jax.random.PRNGKey(0), 64))
  for order in np.asarray(orders):
    np.testing.assert_array_equal(np.sort(order), np.arange(n))
  if n >= 8:  # different keys give different orders, and every position moves sometimes
    assert len({tuple(o) for o in np.asarray(orders)}) == 64
    assert (np.asarray(orders) != np.arange(n)).any(axis=0).all()


@pytest.mark.parametrize("grads, expected", [
    ({"a": jnp.array([3.0, 4.0])}, [0.3, 0.4]),  # norm 5 > 0.5: scaled by 0.1
    ({"a": jnp.array([0.3]), "b": jnp.array([0.4])}, [0.3, 0.4]),  # norm 0.5: clipped to itself
    ({"a": jnp.array([0.1, 0.2])}, [0.1, 0.2]),  # below: unchanged
    ({"a": jnp.zeros(2)}, [0.0, 0.0]),  # zero norm: no 0/0
])
def test_clip_by_global_norm_by_hand(grads, expected):
  from nnrl.ppo import clip_by_global_norm
  clipped, _ = clip_by_global_norm(0.5).update(grads, optax.EmptyState())
  np.testing.assert_allclose(np.concatenate([np.ravel(x) for x in jax.tree.leaves(clipped)]), expected, rtol=1e-6)
  reference, _ = optax.clip_by_global_norm(0.5).update(grads, optax.EmptyState())
  for a, b in zip(jax.tree.leaves(clipped), jax.tree.leaves(reference)):
    np.testing.assert_allclose(a, b, rtol=1e-6)
