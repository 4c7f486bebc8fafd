"""Greedy evaluation of a trained actor: the paper's "evaluation" column.

Each episode starts from a fresh random start (the env's reset perturbation),
the actor takes the most probable action, and the return is the number of
control steps before the first termination, capped at the time limit.
"""

from typing import Any

import jax
import jax.numpy as jnp

from nnrl.networks import Actor


def evaluate(env, actor_params: Any, key: jax.Array, num_episodes: int = 100,
             episode_length: int = 195, actor: Actor | None = None) -> jax.Array:
  """Returns of ``num_episodes`` greedy episodes, float32 [num_episodes].

  Args:
    env: an unbatched env (``nnrl.envs.WheeledCartPole``).
    actor_params: the actor's flax params (no seed axis; vmap for several).
    key: PRNG key (raw uint32 [2]) choosing the start states.
    num_episodes: episodes, run in parallel.
    episode_length: the time limit.
    actor: the actor module (default: ``Actor(num_actions=env.action_size)``).
  """
  actor = actor or Actor(num_actions=env.action_size)
  states = jax.vmap(env.reset)(jax.random.split(key, num_episodes))

  def step(carry, _):
    state, alive, episode_return = carry
    action = jnp.argmax(actor.apply({"params": actor_params}, state.obs), axis=-1)
    state = jax.vmap(env.step)(state, action)
    # Reward counts while the episode has not yet terminated (the physics runs on).
    episode_return = episode_return + alive * state.reward
    alive = alive * (1.0 - state.done)
    return (state, alive, episode_return), None

  ones = jnp.ones((num_episodes,))
  (_, _, episode_return), _ = jax.lax.scan(step, (states, ones, 0.0 * ones), None, length=episode_length)
  return episode_return
