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

Every agent's state extends :class:`RunStatus`, which is all the host loop reads between
chunks, and ``metrics`` is a NamedTuple of per-update scalars [U] with an ``applied`` flag; the
runner logs every other field to TensorBoard as ``update/<name>``.

Shared here, not the algorithms (PPO epochs and DQN replay stay apart): the traced
hyperparameters, the run status and its fresh values (:func:`initial_status`), the non-finite
guard (:func:`apply_if_finite`), and :class:`AgentCore`, which builds an agent and runs its
``update`` in chunks and as one whole program, so that the agents differ only in what they
roll out and how they learn. The episode log is ``nnrl.episode_log``; the chunk count and
the settings checks are ``nnrl.agents.configs``'s.
"""

import dataclasses
from typing import Any, NamedTuple, Protocol

import flax.struct
import jax
import jax.numpy as jnp

from nnrl.agents.configs import with_time_limit
from nnrl.episode_log import empty_log
from nnrl.methods import Method
from nnrl.networks import Actor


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


@flax.struct.dataclass(kw_only=True)
class RunStatus:
  """The fields every agent's state has (its base class): all that the host loop reads between chunks.

  One run's; vmapped, every leaf gains a leading [R]. Checkpoints keep a state's leaves by
  their names (``nnrl.training.checkpoint``), so these fields stand in every state as they did
  when each agent declared them itself.

  Attributes:
    update: updates done so far, applied or masked (int32 []).
    episodes: training episodes completed so far (int32 []).
    env_steps: control steps taken so far (int32 []).
    nonfinite_update: the update whose loss or parameters went non-finite (the run then
      stops changing and logs nothing more), or -1 (int32 []).
    hparams: this run's traced hyperparameters (float32 [] each).
    episode_log: the first ``config.episodes`` training episodes in the order they ended,
      [episodes, len(nnrl.episode_log.FIELDS)] float32; rows not yet reached are 0.
  """

  update: jax.Array
  episodes: jax.Array
  env_steps: jax.Array
  nonfinite_update: jax.Array
  hparams: HParams
  episode_log: jax.Array

  @property
  def active(self) -> jax.Array:
    """bool []: the run has not gone non-finite."""
    return self.nonfinite_update < 0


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


def apply_if_finite(state: RunStatus, live: jax.Array, losses, new, old, new_params) -> tuple[Any, jax.Array, jax.Array]:
  """The non-finite guard every agent's update ends with: an update is kept only where it is finite.

  Where the run is ``live`` and the update's ``losses`` and ``new_params`` are all finite, the
  update is applied; elsewhere ``old`` is kept (:func:`keep_where`). A live run whose update is
  not finite records it as its ``nonfinite_update`` and stops: it is no longer ``active``.

  Args:
    state: the run's state before the update (its ``update`` index and ``nonfinite_update``).
    live: bool []: the update may change the run (e.g. it is active, has episodes to train, learns).
    losses: the update's losses, a tree of scalars.
    new, old: the updated and the current learned state (parameters, optimiser states), alike trees.
    new_params: the part of ``new`` that must be finite (its parameters).

  Returns:
    (``new`` where applied else ``old``, applied bool [], the run's ``nonfinite_update`` int32 []).
  """
  finite = all_finite(losses, new_params)
  applied = live & finite
  return keep_where(applied, new, old), applied, jnp.where(live & ~finite, state.update, state.nonfinite_update)


def initial_status(hparams: HParams, episodes: int) -> dict[str, Any]:
  """The ``RunStatus`` fields of a fresh state, its hyperparameters as float32 arrays."""
  return dict(update=jnp.int32(0), episodes=jnp.int32(0), env_steps=jnp.int32(0), nonfinite_update=jnp.int32(-1),
              hparams=HParams(*(jnp.asarray(h, jnp.float32) for h in hparams)), episode_log=empty_log(episodes))


@dataclasses.dataclass(frozen=True)
class AgentCore:
  """What every agent does alike around its own ``init`` and ``update`` (an :class:`Agent`).

  An agent subclasses it with its own fields and two functions: ``init(key, hparams, ...)``, a
  fresh :class:`RunStatus` state, and ``update(state, _) -> (state, metrics)``, one update
  (what it rolls out and how it learns). Chunks, the whole run and building stay the same.

  Attributes:
    config: the static settings (``nnrl.agents.configs``).
    method: how the acting network starts and which projection keeps it non-negative.
    env: what it trains on: the batched, time-limited, auto-resetting env
      (``nnrl.envs.wrap_for_training``), or the unbatched one (``training_env``).
    network: the acting network (an :class:`~nnrl.networks.Actor`); its argmax is the greedy action.
  """

  config: Any
  method: Method
  env: Any
  network: Actor

  @classmethod
  def make(cls, config, env, method: Method, **parts):
    """The agent for ``method`` on the unbatched ``env``, its ``config`` validated here.

    A ``config`` whose ``episode_length`` is None takes the env's time limit (``with_time_limit``).

    ``parts``: the agent's own further fields (a critic, distillation's settings).
    """
    config = with_time_limit(config, env)
    config.validate()
    return cls(config, method, cls.training_env(env, config), Actor(num_actions=env.action_size), **parts)

  @staticmethod
  def training_env(env, config):
    """The batched env with ``config.episode_length`` as its time limit."""
    from nnrl.envs import wrap_for_training  # the env package loads MuJoCo: only when building
    return wrap_for_training(env, config.episode_length)

  def update(self, state: RunStatus, _=None) -> tuple[RunStatus, NamedTuple]:
    raise NotImplementedError

  def run_chunk(self, state: RunStatus) -> tuple[RunStatus, NamedTuple]:
    """``config.updates_per_chunk`` updates in one ``lax.scan`` (metrics leaves [U, ...])."""
    return jax.lax.scan(self.update, state, length=self.config.updates_per_chunk)

  def train(self, key: jax.Array, hparams: HParams, *teacher) -> tuple[RunStatus, NamedTuple]:
    """The whole run as one program: ``config.max_chunks`` chunks (metrics leaves [C, U, ...]).

    ``teacher``: the PPO agents' optional ``init`` argument (``nnrl.agents.distillation``).
    """
    state = self.init(key, hparams, *teacher)
    return jax.lax.scan(lambda s, _: self.run_chunk(s), state, length=self.config.max_chunks)
