"""Tests for the ASGA and CSGA projections (nnrl.optim)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra import numpy as hnp

import nnrl


def _apply(tx, params, grads):
  state = tx.init(params)
  updates, _ = tx.update(grads, state, params)
  return optax.apply_updates(params, updates)


def test_asga_reflects_negative_results_by_hand():
  params = {"w": jnp.array([0.5, 0.1, 0.0, 2.0])}
  updates = {"w": jnp.array([0.25, -0.3, -0.5, -1.0])}
  new = _apply(nnrl.asga(), params, updates)
  np.testing.assert_allclose(new["w"], [0.75, 0.2, 0.5, 1.0], rtol=0, atol=1e-7)


def test_csga_clips_negative_results_by_hand():
  params = {"w": jnp.array([0.5, 0.1, 0.0, 2.0])}
  updates = {"w": jnp.array([0.25, -0.3, -0.5, -1.0])}
  new = _apply(nnrl.csga(), params, updates)
  np.testing.assert_allclose(new["w"], [0.75, 0.0, 0.0, 1.0], rtol=0, atol=1e-7)


def test_asga_with_sgd_is_the_paper_update():
  # theta <- |theta + eta * dJ/dtheta| with ascent; optax minimises -J, so sgd
  # produces -eta * d(-J)/dtheta = +eta * dJ/dtheta.
  params = jnp.array([0.02, 0.01, 0.3])
  grad_of_loss = jnp.array([1.0, 0.5, -1.0])  # loss = -J
  tx = optax.chain(optax.sgd(0.1), nnrl.asga())
  new = _apply(tx, params, grad_of_loss)
  np.testing.assert_allclose(new, [0.08, 0.04, 0.4], atol=1e-7)


def test_asga_with_adam_stays_non_negative_and_moves():
  params = jnp.full((5,), 1e-3)
  tx = optax.chain(optax.adam(0.1), nnrl.asga())
  state = tx.init(params)
  for _ in range(3):
    updates, state = tx.update(jnp.ones(5), state, params)
    params = optax.apply_updates(params, updates)
  assert jnp.all(params >= 0)
  # Adam's first step is -lr * sign(g): 1e-3 - 0.1 reflects to 0.099.
  assert jnp.all(params > 1e-3)


@pytest.mark.parametrize("projection", [nnrl.asga, nnrl.csga])
def test_params_none_raises(projection):
  tx = projection()
  state = tx.init({"w": jnp.ones(2)})
  with pytest.raises(ValueError, match="params"):
    tx.update({"w": jnp.ones(2)}, state)


def test_masked_constrains_only_the_actor():
  params = {"actor": jnp.array([0.1]), "critic": jnp.array([0.1])}
  grads = {"actor": jnp.array([1.0]), "critic": jnp.array([1.0])}
  tx = optax.chain(
      optax.sgd(0.3),
      optax.masked(nnrl.asga(), {"actor": True, "critic": False}),
  )
  new = _apply(tx, params, grads)
  np.testing.assert_allclose(new["actor"], [0.2], atol=1e-7)
  np.testing.assert_allclose(new["critic"], [-0.2], atol=1e-7)


def test_partition_constrains_only_the_actor():
  params = {"actor": jnp.array([0.1]), "critic": jnp.array([0.1])}
  grads = {"actor": jnp.array([1.0]), "critic": jnp.array([1.0])}
  tx = optax.partition(
      {"nonneg": optax.chain(optax.sgd(0.3), nnrl.asga()), "free": optax.sgd(0.3)},
      {"actor": "nonneg", "critic": "free"},
  )
  new = _apply(tx, params, grads)
  np.testing.assert_allclose(new["actor"], [0.2], atol=1e-7)
  np.testing.assert_allclose(new["critic"], [-0.2], atol=1e-7)


@pytest.mark.parametrize("projection", [nnrl.asga, nnrl.csga])
def test_jitted_update_does_not_recompile(projection):
  tx = optax.chain(optax.sgd(0.1), projection())
  traces = []

  @jax.jit
  def step(params, grads, state):
    traces.append(None)  # runs only while tracing
    updates, state = tx.update(grads, state, params)
    return optax.apply_updates(params, updates), state

  params = jnp.array([0.1, 0.2])
  state = tx.init(params)
  params, state = step(params, jnp.array([1.0, 3.0]), state)
  params, state = step(params, jnp.array([-1.0, 2.0]), state)
  assert len(traces) == 1
  assert jnp.all(params >= 0)


def test_non_finite_updates_are_not_hidden():
  params = jnp.array([0.5, 0.5, 0.5])
  updates = jnp.array([jnp.nan, jnp.inf, -jnp.inf])
  asga_new = _apply(nnrl.asga(), params, updates)
  assert jnp.isnan(asga_new[0])
  assert asga_new[1] == jnp.inf and asga_new[2] == jnp.inf
  csga_new = _apply(nnrl.csga(), params, updates)
  assert jnp.isnan(csga_new[0])
  assert csga_new[1] == jnp.inf and csga_new[2] == 0.0


# Finite float32 including subnormals, tiny and huge magnitudes.
_finite = st.floats(width=32, allow_nan=False, allow_infinity=False, allow_subnormal=True)
_non_negative = st.floats(
    min_value=0.0, width=32, allow_nan=False, allow_infinity=False, allow_subnormal=True
)


_TINY = np.finfo(np.float32).smallest_normal


def _flush(x):
  return np.where(np.abs(x) < _TINY, np.float32(0), x).astype(np.float32)


def _is_reflection(params, updates, new):
  """Where ``new`` is |params + updates| to within asga's one rounding.

  XLA's CPU kernels may treat subnormal inputs as zero and flush subnormal
  results to zero (documented in nnrl.asga): 8e-39 + 8e-39 is 1.6e-38, a normal
  float, yet comes out 0 once the inputs are flushed. So an element passes if it
  is right for the inputs as given or for the inputs flushed.
  """
  def within_rounding(p, u):
    with np.errstate(over="ignore", invalid="ignore"):  # inf - inf where it overflows
      reflected = np.abs(p + u)  # float32, one rounding, as XLA computes it
      ulp = np.maximum(np.spacing(np.maximum(p, reflected)), _TINY)
      return np.abs(new - reflected) <= ulp

  return within_rounding(params, updates) | within_rounding(_flush(params), _flush(updates))


@settings(max_examples=300, deadline=None)
@given(
    params=hnp.arrays(np.float32, 16, elements=_non_negative),
    updates=hnp.arrays(np.float32, 16, elements=_finite),
)
def test_asga_applied_params_are_non_negative_and_reflected(params, updates):
  new = np.asarray(_apply(nnrl.asga(), jnp.asarray(params), jnp.asarray(updates)))
  assert np.all(new >= 0), (params, updates, new)
  with np.errstate(over="ignore"):
    finite = np.isfinite(np.abs(params + updates))
  assert np.all(new[~finite] == np.inf)
  assert np.all(_is_reflection(params, updates, new)[finite]), (params, updates, new)


def test_the_reflection_reference_admits_flushed_subnormals_and_nothing_else():
  # The case hypothesis found on CI: both inputs subnormal, their sum normal.
  sub = np.full(3, 8.265255e-39, np.float32)
  assert _is_reflection(sub, sub, np.float32([0.0, 2 * 8.265255e-39, 0.0])).all()
  new = np.asarray(_apply(nnrl.asga(), jnp.asarray(sub), jnp.asarray(sub)))
  assert _is_reflection(sub, sub, new).all() and np.all(new >= 0)
  # By hand: |1 + (-3)| = 2, |0.5 + 0.25| = 0.75; one ulp off passes, more does not.
  p, u = np.float32([1.0, 0.5]), np.float32([-3.0, 0.25])
  assert _is_reflection(p, u, np.float32([2.0, 0.75])).all()
  assert _is_reflection(p, u, np.nextafter(np.float32([2.0, 0.75]), np.float32(9))).all()
  assert not _is_reflection(p, u, np.float32([4.0, 0.5])).any()
  assert not _is_reflection(p, u, np.float32([2.001, 0.7501])).any()


@settings(max_examples=200, deadline=None)
@given(
    params=hnp.arrays(np.float32, 16, elements=_non_negative),
    updates=hnp.arrays(np.float32, 16, elements=_finite),
)
def test_csga_applied_params_are_non_negative(params, updates):
  new = np.asarray(_apply(nnrl.csga(), jnp.asarray(params), jnp.asarray(updates)))
  assert np.all(new >= 0)


def test_non_negative_is_the_inner_optimiser_then_asga_by_hand():
  # sgd(0.1) then |.|: 0.02 + 0.1 * 1 = 0.12, 0.01 - 0.1 * 0.5 = -0.04 -> 0.04, 0.3 + 0.1 = 0.4.
  params = jnp.array([0.02, 0.01, 0.3])
  grad_of_loss = jnp.array([-1.0, 0.5, -1.0])
  guarded, chained = nnrl.non_negative(optax.sgd(0.1)), optax.chain(optax.sgd(0.1), nnrl.asga())
  updates, _ = guarded.update(grad_of_loss, guarded.init(params), params)
  expected, _ = chained.update(grad_of_loss, chained.init(params), params)
  np.testing.assert_array_equal(updates, expected)
  np.testing.assert_allclose(optax.apply_updates(params, updates), [0.12, 0.04, 0.4], atol=1e-7)


def test_asga_before_another_transformation_goes_negative():
  # What asga's docstring warns of: a transform after it rescales its exact update.
  params, grads = jnp.array([0.5]), jnp.array([10.0])
  wrong = optax.chain(nnrl.asga(), optax.sgd(0.1))
  np.testing.assert_allclose(_apply(wrong, params, grads), [0.5 - 0.1 * (10.5 - 0.5)], atol=1e-6)
  assert _apply(nnrl.non_negative(optax.sgd(0.1)), params, grads)[0] == 0.5


@settings(max_examples=100, deadline=None)
@given(
    params=hnp.arrays(np.float32, 8, elements=_non_negative),
    grads=hnp.arrays(np.float32, (3, 8), elements=st.floats(-1e3, 1e3, width=32)),
)
def test_non_negative_keeps_params_non_negative_and_equals_the_chain(params, grads):
  guarded, chained = nnrl.non_negative(optax.adam(0.1)), optax.chain(optax.adam(0.1), nnrl.asga())
  guarded_params = chained_params = jnp.asarray(params)
  guarded_state, chained_state = guarded.init(guarded_params), chained.init(chained_params)
  for grad in jnp.asarray(grads):
    updates, guarded_state = guarded.update(grad, guarded_state, guarded_params)
    guarded_params = optax.apply_updates(guarded_params, updates)
    updates, chained_state = chained.update(grad, chained_state, chained_params)
    chained_params = optax.apply_updates(chained_params, updates)
    assert np.all(np.asarray(guarded_params) >= 0), (params, grads, guarded_params)
  np.testing.assert_array_equal(guarded_params, chained_params)
