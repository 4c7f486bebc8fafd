"""The explanations of an actor's decision and the protocol that measures them.

nnrl.analysis.attribution (the paper's parts, parts against a baseline, IG, exact Shapley values)
and nnrl.analysis.faithfulness (deletion, insertion, normalised AOPC, compactness, rank
agreement). Hand-built actors with known weights, each number worked out by hand in the comments.
"""

import itertools

import hypothesis
import hypothesis.strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from nnrl.analysis import attribution, faithfulness
from nnrl.analysis.decomposition import decompose


def _actor(w0, b0, w1, b1, w2, b2):
  f = lambda x: jnp.asarray(x, jnp.float32)
  return {"hidden_0": {"kernel": f(w0), "bias": f(b0)}, "hidden_1": {"kernel": f(w1), "bias": f(b1)},
          "output": {"kernel": f(w2), "bias": f(b2)}}


def _linear_actor(w, c):
  """Linear on [0, 1]^n: hidden units x + 0.5 (ReLU2's linear piece), logits [w . (x + 0.5) + c, 0]."""
  n = len(w)
  return _actor(w0=np.eye(n), b0=np.full(n, 0.5), w1=np.eye(n), b1=np.zeros(n),
                w2=np.stack([w, np.zeros(n)], axis=1), b2=[c, 0.0])


def _random_actor(seed, method="unconstrained", rate=3.0):
  from nnrl.methods import METHODS, init_actor
  return init_actor(METHODS[method], jax.random.PRNGKey(seed), 4, 2, rate)


sigmoid = lambda z: 1 / (1 + np.exp(-z))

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
  values = decompose(HAND, jnp.asarray(obs))
  np.testing.assert_allclose(values["output"], logits, atol=1e-6)
  np.testing.assert_allclose(values["parts"], parts, atol=1e-6)
  np.testing.assert_allclose(values["rest"], rest, atol=1e-6)
  split = attribution.margin_parts(HAND, jnp.asarray(obs))
  assert int(split["chosen"]) == chosen and int(split["other"]) == 1 - chosen
  np.testing.assert_allclose(split["parts"], margin_parts, atol=1e-6)
  np.testing.assert_allclose(split["rest"], margin_rest, atol=1e-6)
  np.testing.assert_allclose(split["parts"].sum() + split["rest"], logits[chosen] - logits[1 - chosen], atol=1e-6)


def test_parts_against_a_baseline_in_x_piece_are_integrated_gradients_exact_values():
  # x = [0.5, 0.4] and b = [0.3, 0.3] are both in the piece where both units pass (pre at b:
  # [0.4, 0.55]). Action 1; the margin's J = [1.5 - 2.5, 6 - 2] = [-1, 4]; (x - b) J = [-0.2, 0.4].
  obs, baseline = jnp.asarray([[0.5, 0.4]]), jnp.asarray([0.3, 0.3])
  split = attribution.margin_parts_against(HAND, obs, baseline)
  np.testing.assert_allclose(split["parts"], [[-0.2, 0.4]], atol=1e-6)
  np.testing.assert_allclose(split["piece_change"], [0.0], atol=1e-6)
  assert bool(split["same_piece"][0])
  ig = attribution.integrated_gradients(HAND, obs, baseline, split["chosen"])
  np.testing.assert_allclose(split["parts"], ig, atol=1e-6)
  # The paper's parts of the same margin measure x against 0 instead: x J = [-0.5, 1.6].
  np.testing.assert_allclose(attribution.margin_parts(HAND, obs)["parts"], [[-0.5, 1.6]], atol=1e-6)


def test_parts_against_a_baseline_in_another_piece_leave_the_change_of_piece_as_the_rest():
  # x = [2.5, 0.4] caps unit 0 (J(x) through unit 1: margin J = [0.5 - 1.5, 2 - 6] = [-1, -4]);
  # b = [0.5, 0.4] does not. Action 0: m(x) = 6.15 - 5.55 = 0.6, m(b) = 2.35 - 2.55 = -0.2.
  # parts (x - b) J = [-2, 0]; piece change = m(x) - m(b) - sum(parts) = 0.8 + 2 = 2.8.
  obs, baseline = jnp.asarray([[2.5, 0.4]]), jnp.asarray([0.5, 0.4])
  split = attribution.margin_parts_against(HAND, obs, baseline)
  np.testing.assert_allclose(split["parts"], [[-2.0, 0.0]], atol=1e-6)
  np.testing.assert_allclose(split["margin_change"], [0.8], atol=1e-6)
  np.testing.assert_allclose(split["piece_change"], [2.8], atol=1e-6)
  assert not bool(split["same_piece"][0])
  values = attribution.baseline_parts(HAND, obs, baseline)  # per logit: output == parts + rest, exactly
  np.testing.assert_allclose(values["parts"].sum(-2) + values["rest"], values["output"], atol=1e-6)
  np.testing.assert_allclose(values["output"] - values["at_baseline"],
                             values["parts"].sum(-2) + values["piece_change"], atol=1e-6)


# A network linear on [0, 1]^2: its margin for action 0 is w . x + (0.5 * sum(w) + c).
W, C = np.array([1.5, -0.8]), -0.2
LINEAR = _linear_actor(W, C)


def test_integrated_gradients_of_a_linear_model_are_input_minus_baseline_times_weight():
  obs = jnp.asarray([[0.9, 0.1], [0.2, 0.7], [0.5, 0.5]])
  chosen = jnp.zeros(3, jnp.int32)
  ig = attribution.integrated_gradients(LINEAR, obs, jnp.full(2, 0.5), chosen)
  np.testing.assert_allclose(ig, (np.asarray(obs) - 0.5) * W, atol=1e-6)


def test_shapley_values_of_a_linear_model_are_input_minus_baseline_times_weight():
  w = np.array([2.0, -1.0, 0.5, 0.25, -3.0])  # any small number of inputs: here 5, 32 coalitions
  x, b = jnp.asarray([0.9, 0.2, 0.7, 0.0, 1.0]), jnp.asarray([0.5, 0.1, 0.3, 0.6, 0.5])
  phi = attribution.baseline_shapley(lambda z: z @ w + 1.0, x, b)
  np.testing.assert_allclose(phi, (x - b) * w, atol=1e-6)
  # The actor's margin, as faithfulness measures it (coalition scores times the weights); action 0 both.
  obs = jnp.asarray([[0.9, 0.1], [0.6, 0.3]])
  arrays = faithfulness.faithfulness_arrays(LINEAR, obs, jnp.full(2, 0.5))
  np.testing.assert_allclose(arrays["attributions"]["shapley_margin"], (np.asarray(obs) - 0.5) * W, atol=1e-6)


def test_shapley_values_of_a_product_share_the_interaction_equally():
  # f = x0 x1 + x2 against 0: the interaction x0 x1 is split in halves, x2 is all its own.
  x = jnp.asarray([0.6, 0.5, 0.2])
  phi = attribution.baseline_shapley(lambda z: z[0] * z[1] + z[2], x, jnp.zeros(3))
  np.testing.assert_allclose(phi, [0.15, 0.15, 0.2], atol=1e-7)


@pytest.mark.parametrize("seed, method", [(0, "unconstrained"), (1, "asga")])
def test_shapley_values_sum_to_the_change_from_the_baseline(seed, method):
  params = _random_actor(seed, method)
  obs = jax.random.uniform(jax.random.PRNGKey(seed + 10), (32, 4))
  baseline = jnp.full(4, 0.5)
  arrays = faithfulness.faithfulness_arrays(params, obs, baseline)
  split = attribution.margin_parts(params, obs)
  margin_at = lambda x: faithfulness.score(params, x, split["chosen"], split["other"], False)
  change = margin_at(obs) - margin_at(jnp.broadcast_to(baseline, obs.shape))
  scale = float(jnp.abs(change).max()) + 1.0
  np.testing.assert_allclose(arrays["attributions"]["shapley_margin"].sum(-1), change, atol=2e-6 * scale)
  np.testing.assert_allclose(arrays["shapley_efficiency_error"], 0.0, atol=2e-6 * scale)
  probability_change = arrays["deletion"]["random"][:, 0] - arrays["deletion"]["random"][:, -1]
  np.testing.assert_allclose(arrays["attributions"]["shapley_probability"].sum(-1), probability_change, atol=1e-6)


def test_exact_shapley_refuses_too_many_inputs():
  with pytest.raises(ValueError, match="1 to 12 inputs.*got 13"):
    attribution.shapley_weights(13)


def test_the_deletion_curve_of_a_linear_model_is_the_hand_computed_one():
  obs = jnp.asarray([[0.9, 0.1]])  # margin 1.5 * 0.9 - 0.8 * 0.1 + 0.35 - 0.2 = 1.42 (action 0)
  margin = lambda x: W @ x + 0.5 * W.sum() + C
  split = attribution.margin_parts(LINEAR, obs)
  assert int(split["chosen"][0]) == 0
  order = faithfulness.ranking(split["parts"])  # parts [1.35, -0.08]: input 0 first
  np.testing.assert_array_equal(order, [[0, 1]])
  curve = faithfulness.deletion_curve(LINEAR, obs, order, jnp.full(2, 0.5), split["chosen"])
  by_hand = [sigmoid(margin(np.array([0.9, 0.1]))), sigmoid(margin(np.array([0.5, 0.1]))),
             sigmoid(margin(np.array([0.5, 0.5])))]
  np.testing.assert_allclose(curve[0], by_hand, atol=1e-6)
  np.testing.assert_allclose(faithfulness.aopc(curve), [np.mean(by_hand[0] - np.array(by_hand))], atol=1e-6)
  inserted = faithfulness.insertion_curve(LINEAR, obs, order, jnp.full(2, 0.5), split["chosen"])
  np.testing.assert_allclose(inserted[0], [by_hand[2], sigmoid(margin(np.array([0.9, 0.5]))), by_hand[0]], atol=1e-6)


def test_normalised_deletion_and_insertion_of_a_linear_model_are_the_hand_computed_ones():
  # Margin of action 0: w . (x + 0.5) + c = 2.2 at x, 1.0 at b; parts against b: [0.8, 0.3, 0.1],
  # so the order is 0, 1, 2. Deletion: margins 1.4, 1.1 at k = 1, 2; insertion: 1.8, 2.1.
  actor = _linear_actor(np.array([2.0, -1.0, 0.5]), -0.5)
  x, at_baseline = np.array([0.9, 0.2, 0.7]), np.full(3, 0.5)
  change = sigmoid(2.2) - sigmoid(1.0)
  deletion = np.mean([(sigmoid(2.2) - sigmoid(m)) / change for m in (1.4, 1.1)])
  insertion = np.mean([(sigmoid(m) - sigmoid(1.0)) / change for m in (1.8, 2.1)])
  # A second state at the baseline itself adds nothing to the drops nor to the change: the same
  # ratio of means. It is counted as a near-zero state.
  states = jnp.asarray(np.stack([x, at_baseline]), jnp.float32)
  arrays = faithfulness.faithfulness_arrays(actor, states, jnp.full(3, 0.5))
  np.testing.assert_array_equal(faithfulness.ranking(arrays["attributions"]["baseline_parts"])[0], [0, 1, 2])
  numbers = faithfulness.summarise(arrays, np.ones(2))
  assert numbers["near_zero_share"] == 0.5 and numbers["num_states"] == 2
  assert numbers["mean_abs_change"] == pytest.approx(change / 2, abs=1e-6)
  for name in ("baseline_parts", "ig_baseline", "shapley_margin", "shapley_probability"):
    result = numbers["explanations"][name]
    assert result["aopc_deletion_normalised"] == pytest.approx(deletion, abs=1e-5), name
    assert result["aopc_insertion_normalised"] == pytest.approx(insertion, abs=1e-5), name
    np.testing.assert_allclose(result["deletion_curve_normalised"][::3], [0.0, 1.0], atol=1e-5)
  # Only the baseline state left: no change to share out.
  alone = faithfulness.summarise(arrays, np.array([0.0, 1.0]))
  assert alone["near_zero_share"] == 1.0 and np.isnan(alone["explanations"]["random"]["aopc_deletion_normalised"])


def test_normalised_curves_are_a_ratio_of_means_and_a_drop_counts_as_one_where_the_baseline_scores_more():
  # State 0: f(x) = 0.4 below f(b) = 0.6; state 1: f(x) = 0.9, f(b) = 0.5. Mean |change| 0.3.
  deletion = np.array([[0.4, 0.3, 0.5, 0.6], [0.9, 0.6, 0.5, 0.5]])
  insertion = np.array([[0.6, 0.5, 0.45, 0.4], [0.5, 0.8, 0.9, 0.9]])
  deleted, inserted, scale = faithfulness.normalised_curves(deletion, insertion)
  assert scale == pytest.approx(0.3)
  np.testing.assert_allclose(deleted, [0.0, (0.1 + 0.3) / 2 / 0.3, (-0.1 + 0.4) / 2 / 0.3, (-0.2 + 0.4) / 2 / 0.3])
  np.testing.assert_allclose(inserted, [0.0, (-0.1 + 0.3) / 2 / 0.3, (-0.15 + 0.4) / 2 / 0.3, (-0.2 + 0.4) / 2 / 0.3])
  np.testing.assert_allclose(faithfulness.normalised_aopc(deleted), (0.4 / 0.6 + 0.3 / 0.6) / 2)
  flat = np.array([[0.5, 0.5, 0.5, 0.504]])  # |change| 0.004 < NEAR_ZERO: nothing to normalise by
  assert np.isnan(faithfulness.normalised_curves(flat, flat[:, ::-1])[0]).all()


def test_the_random_order_is_the_mean_over_every_order():
  params = _random_actor(3)
  obs = jax.random.uniform(jax.random.PRNGKey(4), (6, 4))
  split = attribution.margin_parts(params, obs)
  scores = faithfulness.coalition_scores(params, obs, jnp.full(4, 0.5), split["chosen"], split["other"], True)
  curves = [faithfulness.order_curves(scores, jnp.broadcast_to(jnp.asarray(order), (6, 4)))
            for order in itertools.permutations(range(4))]
  random = faithfulness.random_order_curves(scores)
  for kind in (0, 1):  # deletion, insertion
    np.testing.assert_allclose(random[kind], np.mean([c[kind] for c in curves], 0), atol=1e-6)
  np.testing.assert_allclose(curves[0][0][:, [0, -1]], curves[0][1][:, [-1, 0]])  # f(x) and f(b) at the ends


def test_an_ignored_input_has_no_part_and_deleting_it_changes_nothing():
  actor = _actor(w0=[[1.0, 0.4], [0.0, 0.0]], b0=[0.2, 0.1], w1=np.eye(2), b1=[0.0, 0.0],
                 w2=[[1.0, 0.2], [0.3, 1.0]], b2=[0.0, 0.1])
  obs = jnp.asarray([[0.8, 0.3], [0.1, 0.9]])
  split = attribution.margin_parts(actor, obs)
  np.testing.assert_array_equal(split["parts"][:, 1], 0.0)
  only_input_1 = jnp.asarray([[1, 0], [1, 0]])  # input 1 first, then input 0
  curve = faithfulness.deletion_curve(actor, obs, only_input_1, jnp.full(2, 0.5), split["chosen"])
  np.testing.assert_allclose(curve[:, 1], curve[:, 0], atol=1e-7)


def test_a_constant_policy_has_no_state_share_and_nothing_to_normalise():
  actor = _actor(w0=np.zeros((2, 2)), b0=[0.3, 0.5], w1=np.zeros((2, 2)), b1=[0.2, 0.0],
                 w2=np.zeros((2, 2)), b2=[1.0, 0.0])
  states = jnp.asarray(np.random.default_rng(0).uniform(size=(5, 2)), jnp.float32)
  numbers = faithfulness.summarise(faithfulness.faithfulness_arrays(actor, states, jnp.full(2, 0.5)), np.ones(5))
  assert numbers["state_share"] == 0.0 and numbers["parts_for_90pct"] == 0.0
  assert numbers["near_zero_share"] == 1.0
  assert numbers["explanations"]["paper_parts"]["aopc"] == pytest.approx(0.0, abs=1e-7)
  assert np.isnan(numbers["explanations"]["paper_parts"]["rank_agreement_with_shapley"])  # no ranking


def test_compactness_counts_the_largest_parts_that_hold_90_percent():
  parts = jnp.asarray([[5.0, -3.0, 1.0, 1.0], [0.0, 0.0, 2.0, 0.0]])  # masses 10 and 2
  counts = faithfulness.compactness(parts, jnp.asarray([10.0, 0.0]))
  np.testing.assert_array_equal(counts["parts_for_coverage"], [3, 1])  # 5 + 3 + 1 = 9 >= 9
  np.testing.assert_allclose(counts["state_share"], [0.5, 1.0])


def test_rank_agreement_is_spearman_per_state_with_ties_and_constant_states_left_out():
  rng = np.random.default_rng(0)
  a, b = rng.integers(0, 3, (40, 4)).astype(float), rng.normal(size=(40, 4))  # many ties in a
  keep = np.ptp(a, axis=1) > 0
  expected = np.mean([scipy.stats.spearmanr(x, y).statistic for x, y in zip(a[keep], b[keep])])
  assert faithfulness.rank_agreement(a, b) == pytest.approx(expected, abs=1e-12)
  assert np.isnan(faithfulness.rank_agreement(np.ones((3, 4)), b[:3]))


def test_paired_difference_pairs_the_seeds():
  a, b = [1.0, 2.0, 3.0, 4.0], [0.9, 1.9, 2.9, 3.9]  # unpaired, the spread of each swamps 0.1
  difference, low, high = faithfulness.paired_difference(a, b)
  assert difference == pytest.approx(0.1) and low == pytest.approx(0.1) and high == pytest.approx(0.1)
  assert np.isnan(faithfulness.paired_difference([1.0], [0.5])[1])
  assert faithfulness.paired_difference([1.0, np.nan, 3.0], [0.0, 1.0, 1.0])[0] == pytest.approx(1.5)


def test_a_symmetric_range_actor_reads_the_same_on_the_unit_range():
  params = _random_actor(5, "asga")
  obs = jax.random.uniform(jax.random.PRNGKey(6), (16, 4), minval=-1.0, maxval=1.0)
  unit = attribution.unit_range_params(params)
  mapped = attribution.to_unit_range(obs)
  np.testing.assert_allclose(decompose(unit, mapped)["output"], decompose(params, obs)["output"],
                             rtol=1e-5, atol=1e-5)
  assert float(mapped.min()) >= 0.0 and float(mapped.max()) <= 1.0
  assert bool(jnp.all(unit["hidden_0"]["kernel"] >= 0))  # still a non-negative actor's kernel
  assert bool(jnp.all(decompose(unit, mapped)["parts"] >= 0))  # the paper's reading holds
  assert bool(jnp.any(decompose(params, obs)["parts"] < 0))  # it does not on [-1, 1]


@hypothesis.settings(max_examples=25, deadline=None)
@hypothesis.given(seed=st.integers(0, 2**31 - 1), rate=st.sampled_from([1.0, 10.0, 100.0]))
def test_parts_sum_to_the_outputs_and_a_non_negative_actor_has_no_negative_part(seed, rate):
  from nnrl.methods import METHODS, init_actor
  key, obs_key = jax.random.split(jax.random.PRNGKey(seed))
  params = init_actor(METHODS["asga"], key, 4, 2, rate)
  obs = jax.random.uniform(obs_key, (16, 4))
  values = decompose(params, obs)
  np.testing.assert_allclose(values["parts"].sum(-2) + values["rest"], values["output"], rtol=1e-5, atol=1e-5)
  assert bool(jnp.all(values["parts"] >= 0))  # non-negative weights and inputs in [0, 1]
  split = attribution.margin_parts(params, obs)
  np.testing.assert_allclose(split["parts"].sum(-1) + split["rest"], split["margin"], rtol=1e-5, atol=1e-5)
  assert bool(jnp.all(split["margin"] >= 0))  # the greedy action's margin
