"""Sign-preserving projections of actor parameters, as optax transformations.

Both are stateless and must be the *last* element of an ``optax.chain``: they
look at ``params + updates`` (the parameters the update would produce) and
rewrite ``updates`` so that ``optax.apply_updates`` lands in the non-negative
orthant.

- :func:`asga` (the paper's proposal) reflects: ``theta <- |theta + update|``.
- :func:`csga` (the paper's baseline) clips: ``theta <- max(0, theta + update)``.
- :func:`non_negative` chains an inner optimiser and :func:`asga` in that order.

The paper writes both as gradient *ascent* on the PPO objective. An optax chain
minimises the negated objective, so ``params + updates`` is the same point.

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep
  Reinforcement Learning", ECML PKDD 2023 (arXiv:2408.11455), Eqs. 5-6.
"""

import jax
import jax.numpy as jnp
import optax

AsgaState = optax.EmptyState

# optax keeps its own NO_PARAMS_MSG private; this is the same sentence.
_NO_PARAMS_MSG = (
    "You are using a transformation that requires the current value of "
    "parameters, but you are not passing `params` when calling `update`."
)


def asga() -> optax.GradientTransformation:
  """Absolute (sign-preserving) projection of the parameters: ASGA.

  Rewrites ``updates`` into ``|params + updates| - params``, so that after
  ``optax.apply_updates`` every parameter equals ``|old + update|``. Chained after
  ``optax.sgd(lr)`` this is the paper's ASGA, ``theta <- |theta + lr * grad|``;
  any inner optimiser (adam, momentum, clipping) works the same way. Use
  ``optax.masked`` or ``optax.partition`` to constrain only some parameters.

  In a chain of transformations, this must be the last one: the update it returns is
  exact, the one step that lands each parameter on ``|params + updates|``, and a
  transformation after it (a learning rate, momentum, clipping, weight decay) rescales
  or replaces that step, so the parameters can become negative, silently:
  ``optax.chain(asga(), optax.sgd(0.1))`` moves a parameter 0.5 with gradient 10 to
  ``0.5 - 0.1 * (|0.5 + 10| - 0.5) = -0.5``. `non_negative` builds the chain in the safe
  order.

  Floating point: for any ``params`` (of either sign) and any finite
  ``updates``, the applied parameter ``params + (|params + updates| - params)``
  is never negative, because IEEE rounding is monotone (the subtraction cannot
  round below ``-params``). For ``params >= 0`` it equals ``|params + updates|``
  up to the one rounding of that subtraction: within one ulp of
  ``max(params, |params + updates|)`` (exactly equal whenever the two are within
  a factor of two, by Sterbenz's lemma). XLA on CPU flushes subnormal numbers
  to zero, its inputs as well as its results, so there a result smaller than the
  smallest normal float (1.2e-38 in float32) may come out as 0, and so may one
  whose ``params`` and ``updates`` are both subnormal (``8e-39 + 8e-39``); both
  are still non-negative. If
  ``params + updates`` overflows, the parameter becomes ``+inf``.

  Non-finite updates: a NaN update gives a NaN parameter (NaN is not silently
  hidden; guard training against it); ``+inf`` or ``-inf`` gives ``+inf``.

  Returns:
    An :class:`optax.GradientTransformation` with no state.

  Raises:
    ValueError: from ``update`` when ``params`` is not passed.

  References:
    Kirtas et al., 2023, "Using Part-based Representations for Explainable Deep
    Reinforcement Learning", Eq. 5.
  """

  def init_fn(params):
    del params
    return AsgaState()

  def update_fn(updates, state, params=None):
    if params is None:
      raise ValueError(_NO_PARAMS_MSG)
    updates = jax.tree.map(
        lambda p, u: None if p is None else jnp.abs(p + u) - p,
        params,
        updates,
        is_leaf=lambda x: x is None,
    )
    return updates, state

  return optax.GradientTransformation(init_fn, update_fn)


def non_negative(inner: optax.GradientTransformation) -> optax.GradientTransformation:
  """``inner`` followed by ASGA: the safe way to keep parameters non-negative.

  Equal to ``optax.chain(inner, asga())``, with `asga` last, where it must be (see its
  docstring): whatever ``inner`` computes (``optax.sgd(0.1)`` for the paper's update,
  ``optax.adam``, a chain with clipping or a schedule), the parameters after
  ``optax.apply_updates`` are ``|params + inner's update|``, never negative. To constrain
  only some parameters, give them their own ``non_negative`` with ``optax.partition``
  (``optax.masked`` around it would leave the others' raw gradients as their updates).

  Args:
    inner: the optimiser whose updates are projected.

  Returns:
    An :class:`optax.GradientTransformation` whose state is ``inner``'s (in a chain's tuple);
    its ``update`` needs ``params`` (a ``ValueError`` without them).
  """
  return optax.chain(inner, asga())


def csga() -> optax.GradientTransformation:
  """Clipping projection of the parameters: the paper's CSGA baseline.

  ``theta <- max(0, theta + update)``. This is
  :func:`optax.keep_params_nonnegative` (reused, only given a ``params=None``
  default so that a missing ``params`` is a ``ValueError`` as in :func:`asga`): it sets
  the update to ``-params`` wherever ``params + updates < 0``. Parameters that
  start negative (Kaiming or Xavier init) are sent to 0 by their first update.

  In a chain of transformations, this should be the last one.

  Non-finite updates: a NaN update passes through (NaN < 0 is false), giving a
  NaN parameter; ``-inf`` clips to 0; ``+inf`` gives ``+inf``.

  Returns:
    An :class:`optax.GradientTransformation` with no state; ``update`` raises
    ``ValueError`` when ``params`` is not passed.

  References:
    Kirtas et al., 2023, "Using Part-based Representations for Explainable Deep
    Reinforcement Learning", Eq. 3 and Section 4.
  """
  clip = optax.keep_params_nonnegative()

  # optax's update takes `params` positionally, so a call without it fails with
  # a TypeError; give it the same default and ValueError as `asga`.
  def update_fn(updates, state, params=None):
    if params is None:
      raise ValueError(_NO_PARAMS_MSG)
    return clip.update(updates, state, params)

  return optax.GradientTransformation(clip.init, update_fn)
