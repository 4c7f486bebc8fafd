"""What the runner needs of an agent, and the bookkeeping every agent shares.

An agent is a frozen object holding its static configuration, its method (how the acting
network starts and which projection keeps it non-negative, ``nnrl.methods``) and its env; its
functions are pure and act on one run's state, and the runner adds the run axis with
``jax.vmap`` (seeds x sweep points) and shards it over the devices. The surface is rejax's,
kept to a :class:`Agent` protocol and a plain dict of agents (``nnrl.agents.AGENTS``):

* ``init(key, hparams) -> state`` and ``run_chunk(state) -> (state, metrics)``, where a chunk
  is ``config.updates_per_chunk`` updates in one ``lax.scan``, and ``config.max_chunks``
  chunks certainly complete ``config.episodes`` episodes (``nnrl.agents.configs.chunks_needed``);
* ``acting_params(state)``: the parameters of ``network``, the module whose argmax over its
  outputs is the greedy action (``nnrl.policy``: evaluation, explanation, rendering);
* ``saved_params(state)``: what ``params/<method>/`` keeps, e.g. ``{"actor", "critic"}``.

Every agent's state carries the fields of :class:`RunStatus`, which is all the host loop reads
between chunks, and ``metrics`` is a NamedTuple of per-update scalars [U] with an ``applied``
flag; the runner logs every other field to TensorBoard as ``update/<name>``.

Shared here, not the algorithms (PPO epochs and DQN replay stay apart), as plain functions:
the traced hyperparameters, the run-status counters of a fresh state (:func:`initial_status`),
the whole run as one program (:func:`whole_run`) and the non-finite guard; the episode log is
``nnrl.episode_log``, the chunk count and the settings checks every config makes are
``nnrl.agents.configs``'s.
"""

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from nnrl.episode_log import empty_log


class HParams(NamedTuple):
  """Traced hyperparameters: a sweep vmaps over them without recompiling.

  ``actor_lr`` is the learning rate of the acting network (the actor; a DQN's Q-network);
  ``critic_lr`` that of the critic (unused by agents without one).
  """

  actor_lr: jax.Array
  critic_lr: jax.Array
  exponential_rate: jax.Array

  @classmethod
  def create(cls, actor_lr: float, critic_lr: float, exponential_rate: float = 100.0) -> "HParams":
    return cls(jnp.float32(actor_lr), jnp.float32(critic_lr), jnp.float32(exponential_rate))


class RunStatus(Protocol):
  """The fields of every agent's state that the host loop reads (one run; vmapped: [R, ...]).

  Attributes:
    update: updates done so far (int32 []).
    episodes: training episodes completed so far (int32 []).
    env_steps: control steps taken so far (int32 []).
    nonfinite_update: the update whose loss or parameters went non-finite (the run then
      stops changing and logs nothing more), or -1 (int32 []).
    episode_log: the first ``config.episodes`` training episodes in the order they ended,
      [episodes, len(nnrl.episode_log.FIELDS)] float32; rows not yet reached are 0.
  """

  update: jax.Array
  episodes: jax.Array
  env_steps: jax.Array
  nonfinite_update: jax.Array
  episode_log: jax.Array


class Agent(Protocol):
  """One training algorithm bound to a config, a method and an env (module docstring)."""

  config: Any
  method: Any
  network: Any

  def init(self, key: jax.Array, hparams: HParams) -> RunStatus:
    ...

  def run_chunk(self, state: RunStatus) -> tuple[RunStatus, NamedTuple]:
    ...

  def acting_params(self, state: RunStatus) -> Any:
    ...

  def saved_params(self, state: RunStatus) -> dict[str, Any]:
    ...


def all_finite(*trees) -> jax.Array:
  """bool []: whether every leaf of every tree is finite."""
  return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(trees)]))


def keep_where(applied: jax.Array, new, old):
  """``new`` where ``applied`` else ``old``, leaf by leaf.

  Masked rather than branched: under vmap a ``lax.cond`` would run both sides anyway, and a
  select keeps the runs beside it bitwise untouched.
  """
  return jax.tree.map(lambda n, o: jnp.where(applied, n, o), new, old)


def initial_status(hparams: HParams, episodes: int) -> dict[str, Any]:
  """The ``RunStatus`` fields of a fresh state, and its hyperparameters (as float32 arrays)."""
  return dict(update=jnp.int32(0), episodes=jnp.int32(0), env_steps=jnp.int32(0), nonfinite_update=jnp.int32(-1),
              hparams=HParams(*(jnp.asarray(h, jnp.float32) for h in hparams)), episode_log=empty_log(episodes))


def whole_run(agent, key: jax.Array, hparams: HParams, *teacher):
  """The whole run as one program: ``config.max_chunks`` chunks (metrics leaves [C, U, ...]).

  ``teacher``: the PPO agents' optional ``init`` argument (``nnrl.agents.distillation``).
  """
  state = agent.init(key, hparams, *teacher)
  return jax.lax.scan(lambda s, _: agent.run_chunk(s), state, length=agent.config.max_chunks)


