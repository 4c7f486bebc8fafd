"""The DQN's replay memory: a ring buffer of transitions kept in the training state.

Fixed arrays, so that it lives inside the jitted, vmapped program like every other part of
the state, and a finished run's buffer stays bitwise unchanged (writes are masked, not
branched). ``nnrl.agents.dqn`` writes one batch of ``num_envs`` transitions per update and
samples minibatches from it.
"""

from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Replay:
  """A ring buffer of transitions, fixed arrays [buffer_size, ...] kept in the state.

  Deliberately not flashbax's item buffer, although flashbax 0.1.3 installs with the pinned
  jax and works under jit and vmap: a finished run must not write (it stops changing), and
  flashbax's ``add`` can be skipped per run only by selecting the whole buffer afterwards.
  Measured (``python bench/replay_buffer.py``: 5 runs vmapped, 50,000 slots, 16 transitions
  per update): 952 us per update that way, 6.3 us for flashbax's unmasked add and 8.0 us for
  this masked scatter. The buffer is also two dependencies (chex, toolz) lighter.

  Attributes:
    obs: [N, obs] the observation acted on.
    action: int32 [N] the action taken.
    reward: [N] the reward of the step (times ``reward_scale``).
    next_obs: [N, obs] the state the step reached, before any auto-reset
      (``info['last_obs']``): a time-limit end bootstraps from it.
    terminated: [N] 1 where the episode ended by failure (no bootstrap).
    index: int32 [] the slot the next transition goes to.
    filled: int32 [] slots holding a transition (at most N).
  """

  obs: jax.Array
  action: jax.Array
  reward: jax.Array
  next_obs: jax.Array
  terminated: jax.Array
  index: jax.Array
  filled: jax.Array

  @classmethod
  def empty(cls, size: int, observation_size: int) -> "Replay":
    return cls(jnp.zeros((size, observation_size)), jnp.zeros((size,), jnp.int32), jnp.zeros((size,)),
               jnp.zeros((size, observation_size)), jnp.zeros((size,)), jnp.int32(0), jnp.int32(0))

  @property
  def size(self) -> int:
    return self.action.shape[0]

  def add(self, batch: "ReplayBatch", write: jax.Array) -> "Replay":
    """Writes the B transitions of ``batch`` after the last ones, wrapping around.

    Args:
      batch: [B] leaves, B at most the buffer size.
      write: bool []; where False the buffer is returned unchanged (a finished run).
    """
    count = batch.action.shape[0]
    # An index past the end drops the write: cheaper than selecting the whole buffer.
    slots = jnp.where(write, (self.index + jnp.arange(count)) % self.size, self.size)
    put = lambda table, rows: table.at[slots].set(rows, mode="drop")
    return self.replace(
        obs=put(self.obs, batch.obs), action=put(self.action, batch.action), reward=put(self.reward, batch.reward),
        next_obs=put(self.next_obs, batch.next_obs), terminated=put(self.terminated, batch.terminated),
        index=jnp.where(write, (self.index + count) % self.size, self.index),
        filled=jnp.where(write, jnp.minimum(self.filled + count, self.size), self.filled))

  def sample(self, key: jax.Array, count: int) -> "ReplayBatch":
    """``count`` transitions drawn uniformly, with replacement, from the filled slots."""
    slots = jax.random.randint(key, (count,), 0, jnp.maximum(self.filled, 1))
    return ReplayBatch(self.obs[slots], self.action[slots], self.reward[slots], self.next_obs[slots],
                       self.terminated[slots])


class ReplayBatch(NamedTuple):
  """A batch of transitions ([B] leaves), as the buffer stores them."""

  obs: jax.Array  # [B, obs]
  action: jax.Array  # [B] int32
  reward: jax.Array  # [B]
  next_obs: jax.Array  # [B, obs] the state reached, before auto-reset
  terminated: jax.Array  # [B] 1 where the episode ended by failure
