"""Tests for vectorised PPO (nnrl.agents.vectorised_ppo): short real training runs."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl.compile_options import run_once_compiler_options
from nnrl.training import devices
from nnrl.agents import HParams, make_vectorised_ppo
from nnrl.envs import WheeledCartPole
from nnrl.methods import METHODS
from nnrl.settings.presets import PRESETS

VECTORISED = PRESETS["vectorised"].config  # an agent config's values are a preset's

SMALL = dataclasses.replace(VECTORISED, num_envs=8, rollout_length=16, minibatch_size=32, update_epochs=2, episodes=40,
                            updates_per_chunk=4)


def test_bad_minibatch_is_rejected(env):
  with pytest.raises(ValueError, match="minibatch-size 48 does not divide"):
    make_vectorised_ppo(dataclasses.replace(VECTORISED, num_envs=8, rollout_length=16, minibatch_size=48), env,
                        METHODS["asga"])


@pytest.fixture(scope="module")
def env():
  return WheeledCartPole()


_COMPILED = {}


def _programs(env, method):
  """One trainer and one compile per method for the whole module (two runs each), with the
  compiler options the trainer's own chunk program uses (nnrl.training.runner)."""
  if method not in _COMPILED:
    trainer = make_vectorised_ppo(SMALL, env, METHODS[method])
    _COMPILED[method] = (jax.jit(jax.vmap(trainer.init), compiler_options=run_once_compiler_options()),
                         jax.jit(jax.vmap(trainer.run_chunk), compiler_options=devices.compiler_options()))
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


@pytest.mark.parametrize("method", ["asga", pytest.param("csga-kaiming", marks=pytest.mark.slow)])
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
def test_whole_run_program_equals_the_chunked_run(env):
  # trainer.train is the whole run as one program; the CLI runs the same updates
  # chunk by chunk and stops once every seed has its episodes.
  trainer = make_vectorised_ppo(SMALL, env, METHODS["asga"])
  keys = jnp.stack([jax.random.PRNGKey(i) for i in (0, 1)])
  hparams = HParams(jnp.full((2,), 0.1), jnp.full((2,), 0.003), jnp.full((2,), 100.0))
  whole, metrics = jax.jit(jax.vmap(trainer.train), compiler_options=devices.compiler_options())(keys, hparams)
  assert metrics.actor_loss.shape == (2, trainer.config.max_chunks, SMALL.updates_per_chunk)
  _, chunked, _, _ = _run(env, "asga", [0.1, 0.1], chunks=0)
  init, chunk = _programs(env, "asga")
  while int(chunked.episodes.min()) < SMALL.episodes:
    chunked, _ = chunk(chunked)
  for a, b in zip(jax.tree.leaves((whole.actor_params, whole.critic_params, whole.episode_log)),
                  jax.tree.leaves((chunked.actor_params, chunked.critic_params, chunked.episode_log))):
    np.testing.assert_array_equal(a, b)


# Recorded with the trainer as it was before the agents were restructured (nnrl.ppo at
# commit 140a61d), on this machine: SMALL, seeds 0 and 1, two chunks, sums of each parameter
# leaf (flax order), episodes logged and the sum of their lengths. The restructured agent gave
# bitwise the same values here; the tolerance only allows for another CPU's float rounding.
RECORDED_BEFORE_THE_MOVE = {
    "asga": {"actor": [0.16241222922690213, 0.7532178204273805, 0.2052694930898724, 1.9845633909862954,
                       0.21926738508045673, 0.46628514723852277],
             "critic": [0.021901350265125075, -0.36810405156575143, 0.03557193720735086, 3.678642342798412,
                        0.12380305305123329, 1.8926127953454852],
             "episodes": [34, 35], "lengths": [879.0, 936.0]},
    "csga-kaiming": {"actor": [0.07852207243558951, 21.107706626673462, 0.11774017637071665, 38.72912624438436,
                               0.08630570024251938, 8.783321423223242],
                     "critic": [0.028416198039167284, -0.35522349062375724, 0.0420071845583152, 3.6954472637735307,
                                0.12771755456924438, 1.8753606965765357],
                     "episodes": [33, 38], "lengths": [911.0, 893.0]},
}


@pytest.mark.parametrize("method", ["asga", *(pytest.param(m, marks=pytest.mark.slow) for m in sorted(RECORDED_BEFORE_THE_MOVE) if m != "asga")])
def test_results_are_those_recorded_before_the_restructure(env, method):
  _, state, _, _ = _run(env, method, [0.1, 0.1], chunks=2)  # the trainer's program, seeds 0 and 1
  expected = RECORDED_BEFORE_THE_MOVE[method]
  sums = lambda tree: [float(np.asarray(x, np.float64).sum()) for x in jax.tree.leaves(tree)]
  np.testing.assert_allclose(sums(state.actor_params), expected["actor"], rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(sums(state.critic_params), expected["critic"], rtol=1e-5, atol=1e-6)
  assert np.asarray(state.episodes).tolist() == expected["episodes"]
  assert np.asarray(state.episode_log[:, :, 1]).sum(1).tolist() == expected["lengths"]


def test_a_failed_run_logs_no_more_episodes(env):
  # Its frozen policy's episodes are not training: they must not enter its score. (asga, whose
  # program the module has compiled: |theta + inf * g| is not finite either.)
  _, state, _, chunk = _run(env, "asga", [0.1, float("inf")], chunks=1)
  assert np.asarray(state.nonfinite_update).tolist() == [-1, 0]
  before = np.asarray(state.episodes)
  state, _ = chunk(state)
  after = np.asarray(state.episodes)
  assert after[1] == before[1] and after[0] > before[0]
