"""Figure 3's input optimisation (nnrl.analysis.input_optimisation): it stays in the box and reaches its target."""

import jax
import numpy as np
import pytest
from hand_actors import drawn_actor, pole_angle_actor

import nnrl
from nnrl.analysis import input_optimisation


# ASGA reflects at 0, so a descent that wants to go below 0 settles where |x - lr * g| = x,
# at x = lr * g / 2: about 0.0013 at lr 0.1 here, 0.015 at lr 1.
@pytest.mark.parametrize("lr, zero_tolerance", [(0.1, 0.01), (1.0, 0.05)])
def test_input_optimisation_stays_in_the_box_and_reaches_the_target(lr, zero_tolerance):
  params = pole_angle_actor()
  starts = input_optimisation.input_starts(jax.random.key(3))
  out = input_optimisation.input_optimisation(params, starts, steps=200, lr=lr)
  assert out["results"].shape == (3, 2, 4) and out["losses"].shape == (3, 2, 201)
  assert float(out["results"].min()) >= 0.0 and float(out["results"].max()) <= 1.0
  assert np.all(np.asarray(out["result_probabilities"]) > np.asarray(out["start_probabilities"]))
  # Only the pole angle carries a gradient; it goes to the edge of the box the action wants.
  np.testing.assert_allclose(out["results"][:, :, [0, 1, 3]], np.broadcast_to(starts[:, None, [0, 1, 3]], (3, 2, 3)))
  np.testing.assert_allclose(out["results"][:, 0, 2], 1.0, atol=1e-3)
  np.testing.assert_array_less(out["results"][:, 1, 2], zero_tolerance)


def test_input_optimisation_stays_in_the_box_with_a_huge_learning_rate():
  # Steps of about 1e3 * 0.75 leave [0, 1] on both sides unless reflected at 0 and clipped at 1.
  starts = input_optimisation.input_starts(jax.random.key(1))
  results = input_optimisation.input_optimisation(pole_angle_actor(), starts, steps=3, lr=1e3)["results"]
  assert float(results.min()) >= 0.0 and float(results.max()) <= 1.0
  assert float(results.max()) == 1.0


def test_input_optimisation_does_not_recompile():
  starts = input_optimisation.input_starts(jax.random.key(0))
  input_optimisation.input_optimisation(pole_angle_actor(), starts, steps=20, lr=0.1)
  size = input_optimisation.input_optimisation._cache_size()
  input_optimisation.input_optimisation(drawn_actor(nnrl.exponential(1.0)), starts, steps=20, lr=0.3)
  assert input_optimisation.input_optimisation._cache_size() == size
