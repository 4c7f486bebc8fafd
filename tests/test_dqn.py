"""Tests for the non-negative DQN (nnrl.agents.dqn).

Hand-computed cases for the pieces (TD targets with and without double DQN, the dueling
combination, the replay ring buffer), the transitions a real rollout stores (a time-limit end
bootstraps from the state it reached, a failure does not), and short real runs: the
Q-network stays non-negative under dqn-asga, a chunked run equals the whole-run program, a
non-finite run stops alone, and dqn-asga learns. The run through the command line (outputs,
the unconstrained network going negative, resume, devices) is in test_train.py.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl.agents import DQNConfig, HParams, make_dqn
from nnrl.agents.dqn_losses import dueling_q, td_targets
from nnrl.agents.replay import Replay, ReplayBatch
from nnrl.compile_options import run_once_compiler_options
from nnrl.envs import WheeledCartPole, wheeled_cartpole
from nnrl.methods import METHODS
from nnrl.settings.presets import PRESETS

PRESET = PRESETS["dqn"]
# The preset, shortened: 1000 episodes of 2 seeds train in a few seconds.
SHORT = dataclasses.replace(PRESET.config, episodes=1000, updates_per_chunk=500)


@pytest.fixture(scope="module")
def env():
  return WheeledCartPole()


def _hparams(runs, actor_lr=PRESET.actor_lr):
  return HParams(jnp.full((runs,), actor_lr, jnp.float32), jnp.full((runs,), PRESET.critic_lr, jnp.float32),
                 jnp.full((runs,), PRESET.exponential_rate, jnp.float32))


def _train(agent, seeds=2, hparams=None):
  """(final state, every chunk's metrics stacked [chunks, ...]), chunk by chunk as the runner trains."""
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds))
  state = jax.jit(jax.vmap(agent.init), compiler_options=run_once_compiler_options())(
      keys, _hparams(seeds) if hparams is None else hparams)
  # The chunk program, not the whole run in one (agent.train): half the compile, the same
  # states (the whole-run program equals the chunked run: tests/test_episodic_ppo.py, slow).
  chunk = jax.jit(jax.vmap(agent.run_chunk))
  metrics = []
  for _ in range(agent.config.max_chunks):
    state, chunk_metrics = chunk(state)
    metrics.append(chunk_metrics)
  return state, jax.tree.map(lambda *m: np.stack(m), *metrics)


# -- the pieces, by hand ---------------------------------------------------------------
def test_td_targets_by_hand():
  # Three transitions: a failure (no bootstrap), a time-limit end (bootstrapped from the state
  # it reached: stored as not terminated), an ordinary step.
  reward = jnp.array([1.0, 1.0, 1.0])
  terminated = jnp.array([1.0, 0.0, 0.0])
  next_q_online = jnp.array([[1.0, 2.0], [3.0, 0.0], [0.5, 0.4]])
  next_q_target = jnp.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]])
  # Double DQN: the online argmax (1, 0, 0) picks the target's values 20, 30, 50.
  np.testing.assert_allclose(td_targets(reward, terminated, next_q_online, next_q_target, 0.9, double_dqn=True),
                             [1.0, 1.0 + 0.9 * 30.0, 1.0 + 0.9 * 50.0])
  # Plain DQN: the target's own max, 40 and 60.
  np.testing.assert_allclose(td_targets(reward, terminated, next_q_online, next_q_target, 0.9, double_dqn=False),
                             [1.0, 1.0 + 0.9 * 40.0, 1.0 + 0.9 * 60.0])


def test_dueling_q_by_hand():
  # V + A - mean(A): A = (1, 3), V = 5 -> (4, 6); only A's differences reach Q.
  np.testing.assert_allclose(dueling_q(jnp.array([[1.0, 3.0]]), jnp.array([5.0])), [[4.0, 6.0]])
  np.testing.assert_allclose(dueling_q(jnp.array([[11.0, 13.0]]), jnp.array([5.0])), [[4.0, 6.0]])


def _batch(values):
  values = jnp.asarray(values, jnp.float32)
  return ReplayBatch(jnp.stack([values] * 4, -1), values.astype(jnp.int32), values, values[:, None] + jnp.zeros(4),
                     jnp.zeros_like(values))


def test_replay_wraps_around_and_samples_only_filled_slots():
  replay = Replay.empty(5, 4)
  replay = replay.add(_batch([1, 2, 3]), jnp.bool_(True))
  assert (int(replay.index), int(replay.filled)) == (3, 3)
  drawn = np.asarray(replay.sample(jax.random.key(0), 1000).reward)
  assert set(drawn.tolist()) == {1.0, 2.0, 3.0}  # never an empty slot's 0
  replay = replay.add(_batch([4, 5, 6]), jnp.bool_(True))  # 6 wraps around to slot 0
  np.testing.assert_array_equal(replay.reward, [6, 2, 3, 4, 5])
  np.testing.assert_array_equal(replay.obs[:, 0], [6, 2, 3, 4, 5])
  assert (int(replay.index), int(replay.filled)) == (1, 5)
  unchanged = replay.add(_batch([7, 8, 9]), jnp.bool_(False))  # a finished run writes nothing
  for a, b in zip(jax.tree.leaves(unchanged), jax.tree.leaves(replay), strict=True):
    np.testing.assert_array_equal(a, b)


def test_config_refuses_bad_settings():
  for changes, words in [({"buffer_size": 100, "minibatch_size": 128, "learning_starts": 0},
                          "smaller than a minibatch"),
                         ({"epsilon_end": 1.5}, "epsilon-end must be in [0, 1]"),
                         ({"epsilon_start": float("nan")}, "epsilon-start must be in [0, 1]"),
                         ({"target_update_period": 0}, "target-update-period must be a positive integer"),
                         ({"learning_starts": 60_000}, "learning would never start")]:
    with pytest.raises(ValueError, match=words.replace("[", r"\[").replace("]", r"\]")):
      dataclasses.replace(PRESET.config, **changes).validate()


# -- what a real rollout stores ----------------------------------------------------------------
def test_rollout_stores_truncation_as_bootstrapped_and_failure_as_terminal(env):
  # Random actions only (epsilon 1, no learning), a time limit of 30 steps: both ends occur
  # (a random policy's episodes last about 20 steps).
  limit, num_envs, updates = 30, 4, 150
  config = dataclasses.replace(PRESET.config, num_envs=num_envs, episode_length=limit, episodes=10_000,
                               buffer_size=num_envs * updates, minibatch_size=8, learning_starts=num_envs * updates,
                               epsilon_start=1.0, epsilon_end=1.0, updates_per_chunk=updates)
  agent = make_dqn(config, env, METHODS["dqn-asga"])
  state, _ = jax.jit(agent.run_chunk)(agent.init(jax.random.PRNGKey(0), HParams.create(3e-4, 1e-3, 30.0)))
  replay = jax.tree.map(np.asarray, state.replay)
  assert int(replay.filled) == num_envs * updates
  # The failure test, from the state each step reached (observations are 0.5 + raw * scale).
  scale = np.asarray(env._observation_scale)
  cart, angle = ((replay.next_obs[:, i] - 0.5) / scale[i] for i in (0, 2))
  failed = (np.abs(angle) > wheeled_cartpole.MAX_POLE_ANGLE) | (np.abs(cart) > wheeled_cartpole.MAX_CART_POSITION)
  # The angle's observation clips at 13.2 degrees, short of the 15 of a failure: there the
  # stored flag is the only witness, and it is taken as it is.
  known = (replay.next_obs[:, 2] > 0) & (replay.next_obs[:, 2] < 1)
  assert known.mean() > 0.9
  np.testing.assert_array_equal(replay.terminated[known], failed[known])  # a failure is terminal, nothing else
  failed = np.where(known, failed, replay.terminated > 0)
  ends = {"failure": 0, "truncation": 0}
  for e in range(num_envs):
    slots = np.arange(updates) * num_envs + e  # update u wrote env e's step at slot u * num_envs + e
    length = 0
    for slot, next_slot in zip(slots[:-1], slots[1:]):
      length += 1
      # The state reached and the next step's observation are normalised apart: a rounding apart.
      if np.allclose(replay.next_obs[slot], replay.obs[next_slot], rtol=0, atol=1e-5):
        assert not failed[slot] and length < limit  # the episode goes on
        continue
      # The episode ended: the next slot starts afresh, and the stored state is the one reached.
      assert failed[slot] or length == limit
      ends["failure" if failed[slot] else "truncation"] += 1
      length = 0
  assert ends["failure"] > 0 and ends["truncation"] > 0, ends
  np.testing.assert_allclose(replay.reward, config.reward_scale)  # +1 per step, scaled


# -- short real runs --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def asga_run(env):
  agent = make_dqn(SHORT, env, METHODS["dqn-asga"])
  state, metrics = _train(agent)
  return agent, state, metrics


def test_dqn_asga_keeps_every_q_network_parameter_non_negative(asga_run):
  _, state, metrics = asga_run
  assert bool(np.asarray(metrics.applied).any())
  for params in (state.q_params, state.target_params):
    leaves = jax.tree.leaves(params)
    assert min(float(np.min(leaf)) for leaf in leaves) >= 0.0
  # The unconstrained value stream of the dueling network is free to go negative.
  assert state.value_params is not None


def test_dqn_asga_learns(asga_run):
  # The first 50 episodes of each seed are nearly random (epsilon is still above 0.9): their
  # mean, about 26 here, is a random policy's return, known to about +-1 (a spread of ~10 per
  # episode over 100 episodes). After 1000 episodes the last 100 must average 1.5 times that
  # (about +13, many standard errors of both means beyond it); the seeds reach 40 and 89 here,
  # and 60-180 after 1200 episodes.
  _, state, _ = asga_run
  log = np.asarray(state.episode_log)
  assert (np.asarray(state.episodes) >= SHORT.episodes).all()
  random_return = log[:, :50, 0].mean()
  assert 15 < random_return < 35
  assert log[:, -100:, 0].mean() > 1.5 * random_return, (random_return, log[:, -100:, 0].mean(axis=1))


@pytest.mark.slow
def test_a_finished_run_stops_changing_and_nonfinite_stops_alone(env):
  # A 30-step time limit keeps the run short: 15 x 30 updates in 5 chunks.
  config = dataclasses.replace(SHORT, episodes=60, num_envs=4, episode_length=30, buffer_size=2000,
                               minibatch_size=32, learning_starts=64, updates_per_chunk=90, epsilon_decay_steps=2000)
  agent = make_dqn(config, env, METHODS["dqn-asga"])
  # Run 1's learning rate is inf: its first gradient step goes non-finite.
  hparams = HParams(jnp.array([3e-4, jnp.inf], jnp.float32), jnp.full((2,), 1e-3, jnp.float32),
                    jnp.full((2,), 30.0, jnp.float32))
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(2))
  state = jax.jit(jax.vmap(agent.init), compiler_options=run_once_compiler_options())(keys, hparams)
  chunk = jax.jit(jax.vmap(agent.run_chunk))
  for _ in range(agent.config.max_chunks):
    state, _ = chunk(state)
  # max_chunks is enough, and a run that has its episodes (or went non-finite) stops
  # changing: another chunk moves nothing but the update counter, and applies no update.
  assert int(state.nonfinite_update[0]) == -1 and int(state.episodes[0]) >= config.episodes
  after, metrics = chunk(state)
  assert not np.asarray(metrics.applied).any()
  np.testing.assert_array_equal(after.update, state.update + config.updates_per_chunk)
  for a, b in zip(jax.tree.leaves(after.replace(update=state.update)), jax.tree.leaves(state), strict=True):
    np.testing.assert_array_equal(a, b)
  bad = int(state.nonfinite_update[1])
  assert bad >= 0
  # The failed run kept its last finite parameters and logged no episode after it failed.
  assert all(np.isfinite(np.asarray(leaf[1])).all() for leaf in jax.tree.leaves(state.q_params))
  log = np.asarray(state.episode_log[1])
  assert (log[: int(state.episodes[1]), 3] <= bad).all()
  assert int(state.episodes[1]) < config.episodes
