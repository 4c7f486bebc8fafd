"""Batched, time-limited, auto-resetting training env with a fresh random start per episode.

Brax's `AutoResetWrapper` resets a finished env to the first state it had at reset
(``info['first_pipeline_state']``), so every episode of one batch slot starts identically.
`RandomAutoResetWrapper` instead draws a new start from a key carried in ``info``.

`wrap_for_training(env, episode_length)` = RandomAutoReset(Episode(Vmap(env))), with Brax's
`VmapWrapper` and `EpisodeWrapper`. For a batch of B envs:

* ``reset(keys)``: keys uint32 [B, 2] (e.g. ``jax.random.split(key, B)``; raw keys, not
  ``jax.random.key`` typed keys, because Brax's EpisodeWrapper reads ``keys.shape[:-1]``).
* ``step(state, actions)``: actions int32 [B]. ``state.obs`` float32 [B, 4],
  ``state.reward`` / ``state.done`` float32 [B].
* ``state.done`` = termination OR truncation. At a step where it is 1, ``state.obs`` is
  already the first observation of the next episode (standard auto-reset); the final
  observation of the finished episode is not kept (the trainer bootstraps truncated steps
  from its value of the next obs, or from ``state.info['last_obs']``, see below).
* ``state.info`` (all [B] float32 unless stated):

  - ``'truncation'``: 1 where the episode hit the time limit without terminating (Brax
    semantics: bootstrap these steps), else 0.
  - ``'steps'``: steps taken in the current episode, counting the step just taken; at a
    done step it is the finished episode's length.
  - ``'episode_return'``, ``'episode_length'``: running return and length of the current
    episode, including the step just taken. **At a step where ``done`` is 1 they hold the
    finished episode's return and length**; they restart from zero on the next step.
    (Same values as Brax's ``info['episode_metrics']['sum_reward']`` / ``['length']``.)
  - ``'last_obs'`` float32 [B, 4]: the observation the step actually reached, before
    auto-reset (equal to ``obs`` where ``done`` is 0); use it to bootstrap truncations.
  - ``'reset_key'`` uint32 [B, 2]: per-env key for the next fresh start.
  - ``'episode_done'``, ``'episode_metrics'``: Brax EpisodeWrapper bookkeeping.
"""

from __future__ import annotations

from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper
import jax
import jax.numpy as jnp


class RandomAutoResetWrapper(Wrapper):
  """Resets done envs to a freshly drawn random start (batched env below it).

  Must wrap a batched `EpisodeWrapper`-ed env; the fresh start comes from the unwrapped
  env's ``reset`` vmapped over per-env keys kept in ``info['reset_key']``.
  """

  def reset(self, rng: jax.Array) -> State:
    """rng: uint32 [B, 2] keys, one per env."""
    reset_keys, episode_keys = _split_each(rng)
    state = self.env.reset(episode_keys)
    state.info["reset_key"] = reset_keys
    state.info["last_obs"] = state.obs
    state.info["episode_return"] = jnp.zeros_like(state.reward)
    state.info["episode_length"] = jnp.zeros_like(state.reward)
    return state

  def step(self, state: State, action: jax.Array) -> State:
    """action: int32 [B]."""
    # A finished episode's step counter restarts here (as in Brax's AutoResetWrapper),
    # so that EpisodeWrapper counts the new episode from one.
    steps = jnp.where(state.done > 0, jnp.zeros_like(state.info["steps"]), state.info["steps"])
    state.info.update(steps=steps)
    state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)

    next_reset_keys, start_keys = _split_each(state.info["reset_key"])
    fresh = jax.vmap(self.env.unwrapped.reset)(start_keys)
    done = state.done > 0

    def where_done(fresh_leaf, leaf):
      mask = jnp.reshape(done, done.shape + (1,) * (leaf.ndim - done.ndim))
      return jnp.where(mask, fresh_leaf, leaf)

    info = dict(state.info)
    info["reset_key"] = next_reset_keys
    info["last_obs"] = state.obs
    info["episode_return"] = info["episode_metrics"]["sum_reward"]
    info["episode_length"] = info["episode_metrics"]["length"]
    return state.replace(
        pipeline_state=jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state),
        obs=where_done(fresh.obs, state.obs),
        info=info,
    )


def _split_each(keys: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Splits each of keys [B, 2] in two: returns ([B, 2], [B, 2])."""
  pairs = jax.vmap(jax.random.split)(keys)  # [B, 2, 2]
  return pairs[:, 0], pairs[:, 1]


def wrap_for_training(env: Env, episode_length: int | None = None) -> Wrapper:
  """Batched, time-limited env with a fresh random start per episode (see module docstring).

  Args:
    env: an unbatched env, e.g. `nnrl.envs.WheeledCartPole()`.
    episode_length: truncation limit in control steps; None: the env's own
      (``env.episode_length``: the Deepbots cart-pole's 195).

  Returns:
    The wrapped env: ``reset(keys uint32 [B, 2])``, ``step(state, actions int32 [B])``.
  """
  if episode_length is None:
    episode_length = getattr(env, "episode_length", None)
    if episode_length is None:
      raise ValueError(f"{type(env).__name__} has no episode_length: give wrap_for_training one")
  return RandomAutoResetWrapper(EpisodeWrapper(VmapWrapper(env), episode_length, 1))
