"""The episode log: one row per training episode, in the order the episodes ended.

Every agent's state carries ``episode_log`` [episodes, len(FIELDS)] float32, the first
``config.episodes`` training episodes; rows not yet reached are 0. Its columns, by name:

* ``RETURN``: the episode's return (the env's own reward, +1 per step);
* ``LENGTH``: its length in control steps;
* ``CHOSEN``: a PPO actor's mean probability of the action it took, or a DQN's share of
  greedy actions (the steps whose action was the argmax of the online Q-values);
* ``UPDATE``: the index of the update during which it ended.

Readers index with these names (``log[..., RETURN]``), never with a position.
"""

import jax
import jax.numpy as jnp

FIELDS = ("return", "length", "chosen_prob", "update")  # the CSV's column names, in order
RETURN, LENGTH, CHOSEN, UPDATE = range(len(FIELDS))


def empty_log(episodes: int) -> jax.Array:
  """A log of ``episodes`` rows, none reached yet: [episodes, len(FIELDS)] zeros."""
  return jnp.zeros((episodes, len(FIELDS)), jnp.float32)


def log_rows(episode_return: jax.Array, length: jax.Array, chosen: jax.Array, update: jax.Array) -> jax.Array:
  """Candidate rows [N, len(FIELDS)] from their columns, each [N]."""
  return jnp.stack([episode_return, length, chosen, update], axis=-1)


def log_episodes(episode_log: jax.Array, episodes: jax.Array, ended: jax.Array, new_rows: jax.Array
                 ) -> tuple[jax.Array, jax.Array]:
  """Appends the rows of the episodes that ended, in order, to the log.

  Args:
    episode_log: [E, F] the log so far; episodes: int32 [] its filled rows.
    ended: bool [N], which of the N candidate rows are finished episodes.
    new_rows: [N, F] the candidate rows (:func:`log_rows`), in the order the episodes ended.

  Returns:
    (the log with the new rows written after the filled ones, those past its end dropped;
    the new episode count).
  """
  index = jnp.where(ended, episodes + jnp.cumsum(ended) - 1, episode_log.shape[0])
  return (episode_log.at[index].set(new_rows, mode="drop"),
          episodes + jnp.sum(ended).astype(jnp.int32))
