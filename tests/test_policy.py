"""Tests for the shared greedy rollout (nnrl.policy)."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl import policy
from nnrl.envs import WheeledCartPole
from nnrl.networks import Actor


class _Always(nn.Module):
  """A network whose argmax is always ``action``."""

  action: int

  @nn.compact
  def __call__(self, obs):
    return jnp.zeros(obs.shape[:-1] + (2,)).at[..., self.action].set(1.0)


@pytest.fixture(scope="module")
def env():
  return WheeledCartPole(reset_noise=0.0)


def test_always_forward_drives_off_the_track_and_stops_counting(env):
  trajectory = jax.jit(lambda key: policy.rollout(env, _Always(0), {}, key, 2, 195, with_qpos=True))(
      jax.random.PRNGKey(0))
  alive = np.asarray(trajectory.alive)
  assert np.all(np.asarray(trajectory.action) == 0)
  assert np.all(np.diff(alive, axis=1) <= 0)  # once terminated, never alive again
  length = int(alive[0].sum())
  assert 0 < length < 195
  # From rest both episodes are the same, and the return counts the steps taken alive.
  np.testing.assert_array_equal(np.asarray(trajectory.returns), [length, length])
  assert trajectory.qpos.shape == (2, 195, env.mj_model.nq)
  # The obs acted on is the one of the qpos recorded with it (cart position and pole angle).
  qpos, obs = np.asarray(trajectory.qpos[0]), np.asarray(trajectory.obs[0])
  np.testing.assert_allclose(obs[:length, 0], np.clip(0.5 + qpos[:length, 0] * 0.5 / 0.4, 0, 1), atol=1e-6)
  np.testing.assert_allclose(obs[:length, 2], np.clip(0.5 + qpos[:length, 1] * 0.5 / 0.23, 0, 1), atol=1e-6)


def test_evaluate_returns_what_an_episode_by_hand_returns(env):
  # Each episode played step by step on the host, the actor's argmax chosen there: its
  # return is the steps until the env says done (or the step limit).
  actor = Actor()
  params = actor.init(jax.random.PRNGKey(1), jnp.zeros(4))["params"]
  key, episodes, limit = jax.random.PRNGKey(2), 4, 50
  returns = np.asarray(policy.evaluate(env, actor, params, key, episodes, limit))
  reset, step = jax.jit(env.reset), jax.jit(env.step)
  logits = jax.jit(lambda obs: actor.apply({"params": params}, obs))
  by_hand = []
  for start in jax.random.split(key, episodes):
    state, total = reset(start), 0.0
    for _ in range(limit):
      state = step(state, int(np.argmax(np.asarray(logits(state.obs)))))
      total += float(state.reward)
      if float(state.done):
        break
    by_hand.append(total)
  np.testing.assert_allclose(returns, by_hand)
  assert returns.shape == (episodes,) and np.all((returns >= 1) & (returns <= limit))
