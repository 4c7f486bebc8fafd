"""The optimisers every agent builds: clipping, an inner optimiser with a traced rate, a projection.

An agent's network is trained by ``optax.chain(clip_by_global_norm(max_norm),
inject_hyperparams(sgd | adam)(learning_rate), projection)``, the projection (ASGA or CSGA,
``nnrl.optim``) last. The learning rate lives in the optimiser state as an array
(``optax.inject_hyperparams``), so a sweep can vmap over it and an annealing schedule can set
it between updates without recompiling.

Clipping and Adam's moment scaling are written here rather than taken from optax, for one
reason (nnrl.training.devices): a run's numbers must not depend on how many devices the runs are
spread over, and optax's forms of both divide by a per-run scalar, which XLA rewrites
differently in a sharded and in a single-device program.
"""

from typing import Any

import jax
import jax.numpy as jnp
import optax

def clip_by_global_norm(max_norm: float) -> optax.GradientTransformation:
  """``optax.clip_by_global_norm`` with one multiplication per element.

  Deliberately not optax's own, which computes ``(t / norm) * max_norm``: XLA's
  algebraic simplifier rewrites that pair of roundings differently in a
  sharded and in a single-device program, so a run trained on two devices
  would drift from the same run on one (nnrl.training.devices). Here each element is
  ``t * scale`` with one scale per run, which leaves nothing to reorder. Clips
  when the norm is at least ``max_norm``, as optax does.
  """
  def update_fn(updates, state, params=None):
    del params
    norm = optax.tree.norm(updates)
    clip = norm >= max_norm
    scale = jnp.where(clip, max_norm / jnp.where(clip, norm, 1.0), 1.0)  # inner where: no 0/0
    return jax.tree.map(lambda t: t * scale.astype(t.dtype), updates), state

  return optax.GradientTransformation(optax.init_empty_state, update_fn)


def scale_by_adam(b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8) -> optax.GradientTransformation:
  """``optax.scale_by_adam`` with its bias corrections as one multiplication per element.

  The state is optax's (``optax.ScaleByAdamState``) and the update the same formula,
  ``mu_hat / (sqrt(nu_hat) + eps)``; only ``mu / (1 - b1^t)`` is computed as
  ``mu * (1 / (1 - b1^t))`` (and alike for ``nu``), which differs from optax's by at most a
  rounding. Deliberately not optax's own: with its division by the per-run scalar, a DQN or
  tuned-PPO run on two devices drifted from the same run on one (measured: every leaf of an
  actor differs after one step; bitwise equal with this form).
  """
  def init_fn(params):
    zeros = lambda: optax.tree.zeros_like(params)
    return optax.ScaleByAdamState(count=jnp.zeros([], jnp.int32), mu=zeros(), nu=zeros())

  def update_fn(updates, state, params=None):
    del params
    mu = optax.tree.update_moment(updates, state.mu, b1, 1)
    nu = optax.tree.update_moment_per_elem_norm(updates, state.nu, b2, 2)
    count = optax.safe_increment(state.count)
    step = count.astype(jnp.float32)
    mu_scale, nu_scale = 1.0 / (1.0 - b1**step), 1.0 / (1.0 - b2**step)
    scale = lambda m, v: (m * mu_scale.astype(m.dtype)) / (jnp.sqrt(v * nu_scale.astype(v.dtype)) + eps)
    scaled = jax.tree.map(scale, mu, nu)
    return scaled, optax.ScaleByAdamState(count=count, mu=mu, nu=nu)

  return optax.GradientTransformation(init_fn, update_fn)


def adam(learning_rate) -> optax.GradientTransformation:
  """``optax.adam`` (default betas and eps) on :func:`scale_by_adam`."""
  return optax.chain(scale_by_adam(), optax.scale_by_learning_rate(learning_rate))


def make_optimizer(name: str, max_grad_norm: float, projection=None) -> optax.GradientTransformation:
  """Clipping, then ``name`` ("sgd" or "adam") with an injected learning rate, then ``projection()``.

  ``max_grad_norm`` 0 clips nothing (``optax.identity``, whose empty state keeps the chain's
  state shaped as with clipping). The learning rate starts at 0: set it with
  :func:`set_learning_rate` after ``init``.
  """
  inner = {"sgd": optax.sgd, "adam": adam}[name]
  clip = clip_by_global_norm(max_grad_norm) if max_grad_norm > 0 else optax.identity()
  chain = [clip, optax.inject_hyperparams(inner)(learning_rate=0.0)]
  if projection is not None:
    chain.append(projection())
  return optax.chain(*chain)


def set_learning_rate(opt_state, lr: jax.Array):
  """Writes ``lr`` into the state of a :func:`make_optimizer` chain (its element 1)."""
  inner = opt_state[1]
  hyperparams = dict(inner.hyperparams, learning_rate=lr)
  return (opt_state[0], inner._replace(hyperparams=hyperparams), *opt_state[2:])


def init_with_rate(tx: optax.GradientTransformation, params, lr) -> Any:
  """``tx.init(params)`` with the learning rate ``lr`` written in (float32, not weakly typed).

  The exact dtype matters: a jitted chunk's output state then has exactly its input's types
  and never retraces.
  """
  return set_learning_rate(tx.init(params), jnp.asarray(lr, jnp.float32))


def remaining_share(episodes_done: jax.Array, episodes: int) -> jax.Array:
  """``clip(1 - episodes_done / episodes, 0, 1)``: the factor of a linear decay to 0 over the run."""
  return jnp.clip(1.0 - episodes_done / episodes, 0.0, 1.0)


def anneal_learning_rates(opt_states: tuple, rates: tuple, episodes_done: jax.Array, episodes: int) -> tuple:
  """Each optimiser state (or None) with its rate scaled by the share of the run's episodes left.

  ``rate * remaining_share(episodes_done, episodes)``: linear decay to 0 over the run.
  """
  remaining = remaining_share(episodes_done, episodes)
  return tuple(None if state is None else set_learning_rate(state, rate * remaining)
               for state, rate in zip(opt_states, rates))
