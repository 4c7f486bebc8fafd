"""The exact decomposition of an actor's decision, compactness, deletion (AOPC) and IG.

Hand-built actors with known weights, each number worked out by hand in the comments.
"""

import hypothesis
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl.analysis import attribution


def _actor(w0, b0, w1, b1, w2, b2):
  f = lambda x: jnp.asarray(x, jnp.float32)
  return {"hidden_0": {"kernel": f(w0), "bias": f(b0)}, "hidden_1": {"kernel": f(w1), "bias": f(b1)},
          "output": {"kernel": f(w2), "bias": f(b2)}}


# 2 inputs, 2 + 2 hidden units, 2 actions. hidden_1 is the identity, so J = W0 (active) @ W2.
HAND = _actor(w0=[[1.0, 0.5], [0.0, 2.0]], b0=[0.1, -0.2], w1=[[1.0, 0.0], [0.0, 1.0]], b1=[0.0, 0.0],
              w2=[[2.0, 0.0], [1.0, 3.0]], b2=[0.3, 0.0])


@pytest.mark.parametrize("obs, logits, parts, rest, chosen, margin_parts, margin_rest", [
    # Both units linear: pre = [0.6, 0.85]; J = W0 @ W2 = [[2.5, 1.5], [2, 6]]; parts x_i J_i;
    # rest = b2 + b0 @ W2 = [0.3, -0.6]. Action 1 (2.55 > 2.35): margin parts [0.75 - 1.25, 2.4 - 0.8].
    ([0.5, 0.4], [2.35, 2.55], [[1.25, 0.75], [0.8, 2.4]], [0.3, -0.6], 1, [-0.5, 1.6], -0.9),
    # Unit 1 below 0 (pre -0.35): only unit 0 passes, J = [[2, 0], [0, 0]]; rest = 0.1 * 2 + 0.3.
    ([0.5, -0.2], [1.5, 0.0], [[1.0, 0.0], [0.0, 0.0]], [0.5, 0.0], 0, [1.0, 0.0], 0.5),
    # Unit 0 capped (pre 2.6 -> 2): its constant 2 * W2[0] = [4, 0] joins the rest; J through unit
    # 1 only = [[0.5, 1.5], [2, 6]]; rest = [4, 0] + (-0.2) * W2[1] + b2 = [4.1, -0.6].
    ([2.5, 0.4], [6.15, 5.55], [[1.25, 3.75], [0.8, 2.4]], [4.1, -0.6], 0, [-2.5, -1.6], 4.7),
])
def test_parts_in_each_relu2_piece_are_the_hand_values_and_sum_to_the_margin(obs, logits, parts, rest, chosen,
                                                                          margin_parts, margin_rest):
  values = attribution.decompose(HAND, jnp.asarray(obs))
  np.testing.assert_allclose(values["output"], logits, atol=1e-6)
  np.testing.assert_allclose(values["parts"], parts, atol=1e-6)
  np.testing.assert_allclose(values["rest"], rest, atol=1e-6)
  split = attribution.margin_parts(HAND, jnp.asarray(obs))
  assert int(split["chosen"]) == chosen and int(split["other"]) == 1 - chosen
  np.testing.assert_allclose(split["parts"], margin_parts, atol=1e-6)
  np.testing.assert_allclose(split["rest"], margin_rest, atol=1e-6)
  np.testing.assert_allclose(split["parts"].sum() + split["rest"], logits[chosen] - logits[1 - chosen], atol=1e-6)


# A network linear on [0, 1]^2: hidden units x + 0.5 (in ReLU2's linear piece), the logits
# [w . (x + 0.5) + c, 0]. Its margin for action 0 is w . x + (0.5 * sum(w) + c).
W, C = np.array([1.5, -0.8]), -0.2
LINEAR = _actor(w0=np.eye(2), b0=[0.5, 0.5], w1=np.eye(2), b1=[0.0, 0.0], w2=[[W[0], 0.0], [W[1], 0.0]], b2=[C, 0.0])


def test_integrated_gradients_of_a_linear_model_are_input_minus_baseline_times_weight():
  obs = jnp.asarray([[0.9, 0.1], [0.2, 0.7], [0.5, 0.5]])
  chosen = jnp.zeros(3, jnp.int32)
  ig = attribution.integrated_gradients(LINEAR, obs, jnp.full(2, 0.5), chosen)
  np.testing.assert_allclose(ig, (np.asarray(obs) - 0.5) * W, atol=1e-6)


def test_the_deletion_curve_of_a_linear_model_is_the_hand_computed_one():
  obs = jnp.asarray([[0.9, 0.1]])  # margin 1.5 * 0.9 - 0.8 * 0.1 + 0.35 - 0.2 = 1.42 (action 0)
  sigmoid = lambda z: 1 / (1 + np.exp(-z))
  margin = lambda x: W @ x + 0.5 * W.sum() + C
  split = attribution.margin_parts(LINEAR, obs)
  assert int(split["chosen"][0]) == 0
  order = attribution.ranking(split["parts"])  # parts [1.35, -0.08]: input 0 first
  np.testing.assert_array_equal(order, [[0, 1]])
  curve = attribution.deletion_curve(LINEAR, obs, order, jnp.full(2, 0.5), split["chosen"])
  by_hand = [sigmoid(margin(np.array([0.9, 0.1]))), sigmoid(margin(np.array([0.5, 0.1]))),
             sigmoid(margin(np.array([0.5, 0.5])))]
  np.testing.assert_allclose(curve[0], by_hand, atol=1e-6)
  np.testing.assert_allclose(attribution.aopc(curve), [np.mean(by_hand[0] - np.array(by_hand))], atol=1e-6)
  # At random: the mean of the two orders' curves.
  other_order = [by_hand[0], sigmoid(margin(np.array([0.9, 0.5]))), by_hand[2]]
  random = attribution.random_order_curve(LINEAR, obs, jnp.full(2, 0.5), split["chosen"])
  np.testing.assert_allclose(random[0], (np.array(by_hand) + np.array(other_order)) / 2, atol=1e-6)


def test_an_ignored_input_has_no_part_and_deleting_it_changes_nothing():
  actor = _actor(w0=[[1.0, 0.4], [0.0, 0.0]], b0=[0.2, 0.1], w1=np.eye(2), b1=[0.0, 0.0],
                 w2=[[1.0, 0.2], [0.3, 1.0]], b2=[0.0, 0.1])
  obs = jnp.asarray([[0.8, 0.3], [0.1, 0.9]])
  split = attribution.margin_parts(actor, obs)
  np.testing.assert_array_equal(split["parts"][:, 1], 0.0)
  only_input_1 = jnp.asarray([[1, 0], [1, 0]])  # input 1 first, then input 0
  curve = attribution.deletion_curve(actor, obs, only_input_1, jnp.full(2, 0.5), split["chosen"])
  np.testing.assert_allclose(curve[:, 1], curve[:, 0], atol=1e-7)


def test_a_constant_policy_has_no_state_share():
  actor = _actor(w0=np.zeros((2, 2)), b0=[0.3, 0.5], w1=np.zeros((2, 2)), b1=[0.2, 0.0],
                 w2=np.zeros((2, 2)), b2=[1.0, 0.0])
  states = jnp.asarray(np.random.default_rng(0).uniform(size=(5, 2)), jnp.float32)
  result = attribution.faithfulness(actor, states, jnp.full(2, 0.5))
  np.testing.assert_array_equal(result["state_share"], 0.0)
  np.testing.assert_array_equal(result["parts_for_coverage"], 0)
  np.testing.assert_allclose(result["aopc_parts"], 0.0, atol=1e-7)
  assert np.isnan(result["rank_agreement"])  # no ranking to agree with


def test_compactness_counts_the_largest_parts_that_hold_90_percent():
  parts = jnp.asarray([[5.0, -3.0, 1.0, 1.0], [0.0, 0.0, 2.0, 0.0]])  # masses 10 and 2
  counts = attribution.compactness(parts, jnp.asarray([10.0, 0.0]))
  np.testing.assert_array_equal(counts["parts_for_coverage"], [3, 1])  # 5 + 3 + 1 = 9 >= 9
  np.testing.assert_allclose(counts["state_share"], [0.5, 1.0])


@hypothesis.settings(max_examples=25, deadline=None)
@hypothesis.given(seed=st.integers(0, 2**31 - 1), rate=st.sampled_from([1.0, 10.0, 100.0]))
def test_parts_sum_to_the_outputs_and_a_non_negative_actor_has_no_negative_part(seed, rate):
  from nnrl.methods import METHODS, init_actor
  key, obs_key = jax.random.split(jax.random.PRNGKey(seed))
  params = init_actor(METHODS["asga"], key, 4, 2, rate)
  obs = jax.random.uniform(obs_key, (16, 4))
  values = attribution.decompose(params, obs)
  np.testing.assert_allclose(values["parts"].sum(-2) + values["rest"], values["output"], rtol=1e-5, atol=1e-5)
  assert bool(jnp.all(values["parts"] >= 0))  # non-negative weights and inputs in [0, 1]
  split = attribution.margin_parts(params, obs)
  np.testing.assert_allclose(split["parts"].sum(-1) + split["rest"], split["margin"], rtol=1e-5, atol=1e-5)
  assert bool(jnp.all(split["margin"] >= 0))  # the greedy action's margin
