"""Tests for the paper's Algorithm 1 (nnrl.agents.episodic_ppo).

The centre is a plain Python reference of one episode's update: GAE by a backward loop, then
for each pass the same permutation's minibatches of 8 taken as real, variable-sized arrays
(the last holds the remainder), each followed by one actor step and one critic step written
out by hand (clip the gradient's global norm, an SGD step, the method's projection). The
agent's fixed-shape, masked loops must give the same parameters.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl.agents import HParams, make_episodic_ppo
from nnrl.agents.episodic_ppo import Episode
from nnrl.compile_options import run_once_compiler_options
from nnrl.envs import WheeledCartPole
from nnrl.methods import METHODS
from nnrl.training import devices
from nnrl.settings.presets import PRESETS

PAPER = PRESETS["paper"].config  # an agent config's values are a preset's

CONFIG = dataclasses.replace(PAPER, episode_length=30, episodes=24, updates_per_chunk=6)


@pytest.fixture(scope="module")
def env():
  return WheeledCartPole()


def _agent(env, method, **changes):
  import dataclasses
  return make_episodic_ppo(dataclasses.replace(CONFIG, **changes), env, METHODS[method])


def _state(agent, seed=0, actor_lr=0.1, critic_lr=0.003):
  return agent.init(jax.random.PRNGKey(seed), HParams.create(actor_lr, critic_lr, 100.0))


def _episode(agent, state, length, terminated, steps=30, seed=0):
  """A hand-made episode of ``length`` real steps in a buffer of ``steps``, acted by ``state``'s actor."""
  keys = jax.random.split(jax.random.key(seed), 3)
  valid = (jnp.arange(steps) < length)[:, None]
  obs = jnp.where(valid, jax.random.uniform(keys[0], (steps, 4)), 0.0)
  next_obs = jnp.where(valid, jax.random.uniform(keys[1], (steps, 4)), 0.0)
  action = jnp.where(valid[:, 0], jax.random.bernoulli(keys[2], 0.5, (steps,)), 0).astype(jnp.int32)
  log_probs = jax.nn.log_softmax(agent.network.apply({"params": state.actor_params}, obs))
  log_prob = jnp.where(valid[:, 0], log_probs[jnp.arange(steps), action], 0.0)
  reward = valid[:, 0].astype(jnp.float32)
  done = jnp.zeros(steps).at[length - 1].set(1.0 if terminated else 0.0)
  return Episode(obs, action, log_prob, reward, next_obs, done, jnp.int32(length))


# -- the plain reference ------------------------------------------------------------------
def _reference_update(agent, state, episode, key):
  """One episode's update as a plain loop (module docstring); returns (actor, critic) params."""
  cfg = agent.config
  n = int(episode.length)
  f64 = lambda x: np.asarray(x, np.float64)
  obs, next_obs = f64(episode.obs[:n]), f64(episode.next_obs[:n])
  # Each gradient and critic value below is jitted on its own, one call per minibatch: the loop, the
  # clipping, the step and the projection stay plain Python and float64; only the evaluation of one
  # function is compiled (eager jax.grad costs 0.1 s a call, 5 s a case).
  critic = jax.jit(lambda params, x: agent.critic.apply({"params": params}, x))
  values, next_values = f64(critic(state.critic_params, obs)), f64(critic(state.critic_params, next_obs))
  terminated = bool(episode.terminated[n - 1])
  advantages, running = np.zeros(n), 0.0
  for t in reversed(range(n)):
    bootstrap = 0.0 if (t == n - 1 and terminated) else cfg.gamma * next_values[t]
    delta = 1.0 + bootstrap - values[t]
    running = delta + (0.0 if t == n - 1 else cfg.gamma * cfg.gae_lambda * running)
    advantages[t] = running
  returns = advantages + values
  if cfg.advantage == "mc":  # the Deepbots agent: unroll the rewards, G_t - V(s_t) per minibatch below
    returns, running = np.zeros(n), 0.0
    for t in reversed(range(n)):
      running = 1.0 + cfg.gamma * running
      returns[t] = running

  lr_actor, lr_critic = float(state.hparams.actor_lr), float(state.hparams.critic_lr)
  projection = {"asga": np.abs, "csga-kaiming": lambda p: np.maximum(p, 0.0), "unconstrained": lambda p: p}[
      agent.method.name]

  def clipped(grads):
    if cfg.max_grad_norm == 0:
      return jax.tree.map(lambda g: np.asarray(g, np.float64), grads)
    norm = math.sqrt(sum(float(np.sum(np.square(g))) for g in jax.tree.leaves(grads)))
    scale = min(1.0, cfg.max_grad_norm / norm) if norm > 0 else 1.0
    return jax.tree.map(lambda g: np.asarray(g, np.float64) * scale, grads)

  def surrogate_loss(params, idx, adv):
    log_probs = jax.nn.log_softmax(agent.network.apply({"params": params}, episode.obs[idx]))
    new = log_probs[jnp.arange(len(idx)), episode.action[idx]]
    ratio = jnp.exp(new - episode.log_prob[idx])
    adv = jnp.asarray(adv, jnp.float32)
    return -jnp.mean(jnp.minimum(ratio * adv, jnp.clip(ratio, 0.8, 1.2) * adv))

  def value_loss(params, idx, target):
    return jnp.mean((critic(params, episode.obs[idx]) - target) ** 2)

  actor_grad, critic_grad = jax.jit(jax.grad(surrogate_loss)), jax.jit(jax.grad(value_loss))

  actor_params = jax.tree.map(f64, state.actor_params)
  critic_params = jax.tree.map(f64, state.critic_params)
  as32 = lambda tree: jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tree)
  orders = np.asarray(agent.minibatch_orders(key, episode.length))
  for epoch in range(cfg.update_epochs):
    order = orders[epoch][:n]
    for start in range(0, n, cfg.minibatch_size):
      idx = jnp.asarray(order[start:start + cfg.minibatch_size])  # the last one: the remainder
      if cfg.advantage == "mc":  # V from the critic as this step finds it
        adv = returns[np.asarray(idx)] - f64(critic(as32(critic_params), episode.obs[idx]))
      else:
        adv = advantages[np.asarray(idx)]
      grads = clipped(actor_grad(as32(actor_params), idx, adv))
      actor_params = jax.tree.map(lambda p, g: projection(p - lr_actor * g), actor_params, grads)
      grads = clipped(critic_grad(as32(critic_params), idx, jnp.asarray(returns[np.asarray(idx)], jnp.float32)))
      critic_params = jax.tree.map(lambda p, g: p - lr_critic * g, critic_params, grads)
  return actor_params, critic_params


@pytest.mark.parametrize("method, length, terminated, changes", [
    ("asga", 13, True, {}),  # a failure: 2 minibatches a pass, the second of 5
    ("asga", 30, False, {}),  # the time limit: bootstrapped, 4 minibatches, the last of 6
    ("csga-kaiming", 17, True, {}),  # 8 + 8 + 1
    ("unconstrained", 8, True, {}),  # exactly one minibatch
    ("asga", 1, True, {}),  # a one-step episode
    # The Deepbots readings: Monte-Carlo advantages (no bootstrap, even at the time limit),
    # the whole episode as one minibatch, no gradient clipping.
    ("asga", 13, True, {"advantage": "mc"}),
    ("asga", 30, False, {"advantage": "mc", "minibatch_size": 30}),
    ("unconstrained", 17, True, {"advantage": "mc", "minibatch_size": 30, "max_grad_norm": 0.0}),
    ("csga-kaiming", 17, True, {"max_grad_norm": 0.0}),
    # Minibatches of more than networks.FEW_ROWS (16) samples, whose Dense products are matrix
    # products: 20 + 20 + 5 in a 60-step buffer, and a whole 40-step episode as one minibatch of 60.
    ("asga", 45, False, {"minibatch_size": 20, "episode_length": 60}),
    ("csga-kaiming", 40, True, {"advantage": "mc", "minibatch_size": 60, "episode_length": 60}),
])
def test_one_update_equals_the_plain_loop(env, method, length, terminated, changes):
  agent = _agent(env, method, **changes)
  # A larger actor rate than the paper's so that every step moves the actor visibly (less
  # where nothing clips the steps: float32's rounding would grow with them).
  unclipped = changes.get("max_grad_norm") == 0
  state = _state(agent, seed=3, actor_lr=0.05 if unclipped else 0.5, critic_lr=0.005 if unclipped else 0.05)
  episode = _episode(agent, state, length, terminated, steps=agent.config.episode_length)
  key = jax.random.PRNGKey(7)
  (actor, critic, *_), _ = jax.jit(agent.learn)(state, episode, key)
  expected_actor, expected_critic = _reference_update(agent, state, episode, key)
  for got, want in zip(jax.tree.leaves((actor, critic)), jax.tree.leaves((expected_actor, expected_critic))):
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
  moved = max(float(np.abs(np.asarray(a) - np.asarray(b)).max())
              for a, b in zip(jax.tree.leaves(actor), jax.tree.leaves(state.actor_params)))
  assert moved > 1e-3  # the comparison is not between two unchanged actors


def test_padding_changes_nothing(env):
  # The same 13 real steps in buffers of 30 and of 195 steps give the same update.
  short, long = _agent(env, "asga"), _agent(env, "asga", episode_length=195)
  state = _state(short, seed=3, actor_lr=0.5)
  small = _episode(short, state, 13, True)
  pad = lambda x: jnp.pad(x, [(0, 165)] + [(0, 0)] * (x.ndim - 1)) if x.ndim else x
  big = Episode(*(pad(x) for x in small))
  # Same permutation of the real steps: both orders come from the same key and the real
  # steps are sorted first, by the same random words (shuffle_indices).
  key = jax.random.PRNGKey(7)
  np.testing.assert_array_equal(short.minibatch_orders(key, 13)[:, :13], long.minibatch_orders(key, 13)[:, :13])
  a, _ = jax.jit(short.learn)(state, small, key)
  b, _ = jax.jit(long.learn)(state, big, key)
  for x, y in zip(jax.tree.leaves(a[:2]), jax.tree.leaves(b[:2])):
    np.testing.assert_allclose(x, y, rtol=0, atol=1e-6)


def test_rollout_stops_at_the_end_of_the_episode(env):
  agent = _agent(env, "unconstrained")
  state = _state(agent)
  # 16 runs acting and, in the same batch (one compile), one that does not: its rollout is empty.
  active = np.arange(17) < 16
  episodes = jax.jit(jax.vmap(lambda k, a: agent.rollout(state.actor_params, k, a)))(
      jax.random.split(jax.random.PRNGKey(0), 17), jnp.asarray(active))
  episodes = jax.tree.map(np.asarray, episodes)
  assert episodes.length[16] == 0 and not episodes.terminated[16].any() and not episodes.reward[16].any()
  lengths = episodes.length[:16]
  assert lengths.min() >= 1 and lengths.max() <= 30 and len(set(lengths.tolist())) > 1
  # Every step's log-probability, computed here in one call; the padding's rows are never read.
  log_probs = np.asarray(jax.nn.log_softmax(agent.network.apply({"params": state.actor_params}, episodes.obs)))
  for i, n in enumerate(lengths):
    terminated = episodes.terminated[i]
    assert terminated[n:].sum() == 0 and episodes.reward[i, n:].sum() == 0
    assert terminated[:n - 1].sum() == 0  # only the last step can be a failure
    if n < 30:
      assert terminated[n - 1] == 1.0  # an episode shorter than the limit failed
    np.testing.assert_array_equal(episodes.obs[i, n:], 0.0)
    np.testing.assert_allclose(episodes.obs[i, 1:n], episodes.next_obs[i, :n - 1], atol=1e-6)
    taken = log_probs[i, np.arange(n), episodes.action[i, :n]]
    np.testing.assert_allclose(episodes.log_prob[i, :n], taken, rtol=1e-5)


_PROGRAMS = {}


def _programs(env, method, runs):
  """(agent, init, chunk) of CONFIG's ``method`` for ``runs`` vmapped runs, traced once for the
  module (the trainer's compiler options, nnrl.training.runner)."""
  if (method, runs) not in _PROGRAMS:
    agent = _agent(env, method)
    _PROGRAMS[method, runs] = (agent, jax.jit(jax.vmap(agent.init), compiler_options=run_once_compiler_options()),
                               jax.jit(jax.vmap(agent.run_chunk), compiler_options=devices.compiler_options()))
  return _PROGRAMS[method, runs]


def _train(env, method, seeds=(0, 1), chunks=None, actor_lrs=(0.1, 0.1)):
  n = len(seeds)
  agent, init, chunk = _programs(env, method, n)
  keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
  hparams = HParams(jnp.asarray(actor_lrs, jnp.float32), jnp.full((n,), 0.003), jnp.full((n,), 100.0))
  state = init(keys, hparams)
  metrics = []
  for _ in range(agent.config.max_chunks if chunks is None else chunks):
    state, m = chunk(state)
    metrics.append(m)
  return state, metrics, chunk


@pytest.mark.parametrize("method", ["asga", pytest.param("csga-xavier", marks=pytest.mark.slow)])
def test_short_run_keeps_the_actor_non_negative_and_logs_every_episode(env, method):
  state, metrics, chunk = _train(env, method)
  assert np.asarray(state.episodes).tolist() == [24, 24] and np.asarray(state.update).tolist() == [24, 24]
  for leaf in jax.tree.leaves(state.actor_params):
    assert float(leaf.min()) >= 0.0
  log = np.asarray(state.episode_log)
  np.testing.assert_array_equal(log[:, :, 0], log[:, :, 1])  # reward 1 per step
  np.testing.assert_array_equal(log[:, :, 3], np.tile(np.arange(24), (2, 1)))  # one update per episode
  assert np.all((log[:, :, 1] >= 1) & (log[:, :, 1] <= 30))
  np.testing.assert_array_equal(np.asarray(state.env_steps), log[:, :, 1].sum(1))
  assert np.all(np.concatenate([np.asarray(m.applied) for m in metrics], axis=1))
  assert chunk._cache_size() == 1
  # Past its episodes a run does nothing more.
  frozen = state
  state, m = chunk(state)
  assert not np.asarray(m.applied).any()
  for a, b in zip(jax.tree.leaves((frozen.actor_params, frozen.episode_log, frozen.env_steps)),
                  jax.tree.leaves((state.actor_params, state.episode_log, state.env_steps))):
    np.testing.assert_array_equal(a, b)


def test_unconstrained_actor_goes_negative(env):
  # The projection is what keeps the actor non-negative: from the same exponential initial actor
  # and the same episode, ASGA's update stays non-negative and the unconstrained one's does not.
  # (One update, not a run: unconstrained's own initial actor has negative weights already, and
  # these updates are test_one_update_equals_the_plain_loop's programs, compiled by then.)
  asga, free = _agent(env, "asga"), _agent(env, "unconstrained")
  state = _state(asga, seed=3, actor_lr=0.5, critic_lr=0.05)
  assert min(float(leaf.min()) for leaf in jax.tree.leaves(state.actor_params)) >= 0
  episode, key = _episode(asga, state, 8, True), jax.random.PRNGKey(7)
  (projected, *_), _ = jax.jit(asga.learn)(state, episode, key)
  free_state = _state(free, seed=3, actor_lr=0.5, critic_lr=0.05).replace(actor_params=state.actor_params)
  (unprojected, *_), _ = jax.jit(free.learn)(free_state, episode, key)
  assert min(float(leaf.min()) for leaf in jax.tree.leaves(projected)) >= 0
  assert min(float(leaf.min()) for leaf in jax.tree.leaves(unprojected)) < 0


def test_a_run_does_not_depend_on_the_runs_beside_it(env):
  # Seeds 0 and 1 alone, and beside seed 2: the while loops run as long as the longest
  # episode of the batch, and the masked iterations must leave the others untouched.
  two, _, _ = _train(env, "asga", seeds=(0, 1))
  three, _, _ = _train(env, "asga", seeds=(0, 1, 2), actor_lrs=(0.1, 0.1, 0.1))
  for a, b in zip(jax.tree.leaves((two.actor_params, two.critic_params, two.episode_log)),
                  jax.tree.leaves((three.actor_params, three.critic_params, three.episode_log))):
    np.testing.assert_array_equal(a, b[:2])


@pytest.mark.slow
def test_whole_run_program_equals_the_chunked_run(env):
  agent = _programs(env, "asga", 2)[0]
  chunked, _, _ = _train(env, "asga")
  keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 1)])
  hparams = HParams(jnp.full((2,), 0.1), jnp.full((2,), 0.003), jnp.full((2,), 100.0))
  whole, _ = jax.jit(jax.vmap(agent.train), compiler_options=devices.compiler_options())(keys, hparams)
  for a, b in zip(jax.tree.leaves((whole.actor_params, whole.episode_log)),
                  jax.tree.leaves((chunked.actor_params, chunked.episode_log))):
    np.testing.assert_array_equal(a, b)


def test_nonfinite_update_stops_only_that_run(env):
  # (asga, whose program this module has compiled: |theta + inf * g| is not finite either.)
  state, metrics, _ = _train(env, "asga", chunks=1, actor_lrs=(0.1, float("inf")))
  assert np.asarray(state.nonfinite_update).tolist() == [-1, 0]
  assert np.asarray(state.episodes).tolist() == [6, 1]  # the failed run logs nothing more
  for leaf in jax.tree.leaves(state.actor_params):
    assert bool(jnp.all(jnp.isfinite(leaf)))


def test_a_minibatch_larger_than_an_episode_is_refused(env):
  with pytest.raises(ValueError, match="larger than an episode can be"):
    _agent(env, "asga", minibatch_size=31)


def test_monte_carlo_advantage_of_a_three_step_episode(env):
  # Rewards 1, 1, 1 and gamma 0.5: G = (1.75, 1.5, 1), nothing bootstrapped past the last step
  # although it is a time-limit end; the advantage is G - V(s_t).
  agent = _agent(env, "asga", advantage="mc", gamma=0.5)
  state = _state(agent)
  episode = _episode(agent, state, 3, terminated=False)
  advantages, returns = agent.advantages(state.critic_params, episode)
  values = agent.critic.apply({"params": state.critic_params}, episode.obs[:3])
  np.testing.assert_allclose(returns[:3], [1.75, 1.5, 1.0], rtol=1e-6)
  np.testing.assert_allclose(advantages[:3], np.array([1.75, 1.5, 1.0]) - values, rtol=1e-5, atol=1e-6)
  assert not np.any(returns[3:]) and not np.any(advantages[3:])


@pytest.mark.parametrize("minibatch_size, steps_per_pass", [(30, 1), (8, 2)])
def test_a_whole_episode_minibatch_takes_one_step_per_pass(env, minibatch_size, steps_per_pass):
  # Adam counts its steps: 5 passes over a 13-step episode are 5 steps with minibatches of 30
  # (the episode's buffer: each episode one minibatch, as Deepbots' train_step(batch_size=step + 1)),
  # 10 with minibatches of 8.
  agent = _agent(env, "asga", minibatch_size=minibatch_size, actor_optimizer="adam", critic_optimizer="adam")
  state = _state(agent, actor_lr=1e-3)
  (_, _, actor_opt, critic_opt), _ = jax.jit(agent.learn)(state, _episode(agent, state, 13, True), jax.random.key(1))
  # (each optimiser counts twice: Adam's moments and the injected learning rate's schedule)
  counts = [int(leaf) for leaf in jax.tree.leaves((actor_opt, critic_opt)) if jnp.issubdtype(leaf.dtype, jnp.integer)]
  assert len(counts) == 4 and set(counts) == {5 * steps_per_pass}


def test_monte_carlo_advantage_refuses_normalisation(env):
  with pytest.raises(ValueError, match="advantage 'mc'"):
    _agent(env, "asga", advantage="mc", normalize_advantages=True)
