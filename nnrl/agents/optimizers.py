"""The optimisers every agent builds: clipping, an inner optimiser with a traced rate, a projection.

An agent's network is trained by ``optax.chain(clip_by_global_norm(max_norm),
inject_hyperparams(sgd | adam)(learning_rate), projection)``, the projection (ASGA or CSGA,
``nnrl.optim``) last. The learning rate lives in the optimiser state as an array
(``optax.inject_hyperparams``), so a sweep can vmap over it and an annealing schedule can set
it between updates without recompiling.
"""

import jax
import jax.numpy as jnp
import optax

OPTIMIZERS = ("sgd", "adam")


def clip_by_global_norm(max_norm: float) -> optax.GradientTransformation:
  """``optax.clip_by_global_norm`` with one multiplication per element.

  Deliberately not optax's own, which computes ``(t / norm) * max_norm``: XLA's
  algebraic simplifier rewrites that pair of roundings differently in a
  sharded and in a single-device program, so a run trained on two devices
  would drift from the same run on one (nnrl.devices). Here each element is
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


def make_optimizer(name: str, max_grad_norm: float, projection=None) -> optax.GradientTransformation:
  """Clipping, then ``name`` ("sgd" or "adam") with an injected learning rate, then ``projection()``.

  The learning rate starts at 0: set it with :func:`set_learning_rate` after ``init``.
  """
  inner = {"sgd": optax.sgd, "adam": optax.adam}[name]
  chain = [clip_by_global_norm(max_grad_norm), optax.inject_hyperparams(inner)(learning_rate=0.0)]
  if projection is not None:
    chain.append(projection())
  return optax.chain(*chain)


def set_learning_rate(opt_state, lr: jax.Array):
  """Writes ``lr`` into the state of a :func:`make_optimizer` chain (its element 1)."""
  inner = opt_state[1]
  hyperparams = dict(inner.hyperparams, learning_rate=lr)
  return (opt_state[0], inner._replace(hyperparams=hyperparams), *opt_state[2:])
