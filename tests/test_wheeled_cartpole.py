"""Tests of the MJX wheeled cart-pole, its training wrappers and its MJCF models."""

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
import numpy as np
import pytest

from nnrl.envs import OBSERVATION_NAMES, WheeledCartPole, wrap_for_training
from nnrl.envs import wheeled_cartpole as wc

EPISODE_LENGTH = 195


@pytest.fixture(scope="module")
def env():
  return WheeledCartPole()


@pytest.fixture(scope="module")
def jitted(env):
  return jax.jit(env.reset), jax.jit(env.step)


def _set_state(env, state, *, cart_x=0.0, pole_angle=0.0):
  """Moves the cart and pole of ``state`` (at rest) and recomputes its observation."""
  data = state.pipeline_state
  qpos = data.qpos.at[env._cart_qpos].set(cart_x).at[env._pole_qpos].set(pole_angle)
  qvel = jnp.zeros_like(data.qvel)
  return state.replace(pipeline_state=data.replace(qpos=qpos, qvel=qvel),
                       obs=env.observe(qpos, qvel))


def test_reset_and_step_shapes_dtypes(env, jitted):
  reset, step = jitted
  state = reset(jax.random.PRNGKey(0))
  assert env.observation_size == len(OBSERVATION_NAMES) == 4 and env.action_size == 2
  assert env.backend == "mjx" and env.n_substeps == 2
  assert state.obs.shape == (4,) and state.obs.dtype == jnp.float32
  state = step(state, jnp.int32(1))
  assert state.obs.shape == (4,) and state.obs.dtype == jnp.float32
  assert state.reward.dtype == jnp.float32 and float(state.reward) == 1.0
  assert state.done.shape == () and state.done.dtype == jnp.float32


def test_reset_is_perturbed_within_noise(env, jitted):
  reset, _ = jitted
  obs = np.stack([reset(k).obs for k in jax.random.split(jax.random.PRNGKey(1), 8)])
  raw = (obs - 0.5) * 2 * np.asarray(wc.OBSERVATION_RANGES)
  assert np.all(np.abs(raw) <= env.reset_noise + 1e-6)
  assert np.ptp(raw, axis=0).min() > 0.01  # Starts differ in every coordinate.


def test_forward_moves_cart_toward_plus_x(env, jitted):
  reset, step = jitted
  for action, sign in ((0, 1.0), (1, -1.0)):
    state = _set_state(env, reset(jax.random.PRNGKey(0)))
    for _ in range(5):
      state = step(state, jnp.int32(action))
    cart_x = float(state.pipeline_state.qpos[env._cart_qpos])
    # 5 steps at up to 0.2 m/s: about 0.027 m after the friction-limited start.
    assert sign * cart_x > 0.02, (action, cart_x)
    assert sign * (float(state.obs[1]) - 0.5) > 0.4  # Velocity near +-0.2 m/s.


def test_pole_falling_terminates(env, jitted):
  reset, step = jitted
  state = _set_state(env, reset(jax.random.PRNGKey(0)), pole_angle=0.05)
  for t in range(100):
    state = step(state, jnp.int32(t % 2))  # Alternating: the cart stays put.
    angle = float(state.pipeline_state.qpos[env._pole_qpos])
    assert bool(state.done) == (abs(angle) > wc.MAX_POLE_ANGLE)
    if state.done:
      break
  assert state.done and abs(angle) < 0.4, (t, angle)


def test_cart_leaving_track_terminates(env, jitted):
  reset, step = jitted
  state = _set_state(env, reset(jax.random.PRNGKey(0)), cart_x=0.37)
  for t in range(10):
    state = step(state, jnp.int32(0))
    cart_x = float(state.pipeline_state.qpos[env._cart_qpos])
    pole_angle = float(state.pipeline_state.qpos[env._pole_qpos])
    assert abs(pole_angle) < wc.MAX_POLE_ANGLE  # Only the cart can end it here.
    assert bool(state.done) == (cart_x > wc.MAX_CART_POSITION)
    if state.done:
      break
  assert state.done and t < 9


@pytest.fixture(scope="module")
def rollout(env):
  """Batched random-action rollout through wrap_for_training: per-step obs, done, info."""
  training_env = wrap_for_training(env, EPISODE_LENGTH)
  batch, steps = 32, 600

  @jax.jit
  def run(key):
    state = training_env.reset(jax.random.split(key, batch))

    def one_step(state, step_key):
      actions = jax.random.bernoulli(step_key, 0.5, (batch,)).astype(jnp.int32)
      state = training_env.step(state, actions)
      info = {k: state.info[k] for k in ("truncation", "episode_return", "episode_length",
                                         "steps", "last_obs")}
      return state, (state.obs, state.done, info)

    return jax.lax.scan(one_step, state, jax.random.split(key, steps))[1]

  return jax.device_get(run(jax.random.PRNGKey(3)))


def test_long_random_rollout_is_finite_and_normalised(rollout):
  obs, done, info = rollout
  assert obs.shape == (600, 32, 4) and done.shape == (600, 32)
  assert np.all(np.isfinite(obs)) and np.all((obs >= 0) & (obs <= 1))
  assert np.all(np.isfinite(info["last_obs"]))
  assert done.sum() > 100  # Random play drops the pole in a few dozen steps.


def test_finished_episode_return_and_fresh_start(rollout, env):
  obs, done, info = rollout
  ended = done > 0
  assert np.all(info["truncation"][~ended] == 0)
  # At a done step the info holds the finished episode; it restarts on the next step.
  np.testing.assert_array_equal(info["episode_return"][ended], info["episode_length"][ended])
  np.testing.assert_array_equal(info["episode_length"][ended], info["steps"][ended])
  lengths = info["episode_length"][ended]
  assert lengths.min() >= 1 and lengths.max() <= EPISODE_LENGTH
  next_step = np.roll(ended, 1, axis=0)
  next_step[0] = False
  assert np.all(info["episode_length"][next_step] == 1)
  # The obs after a done step is a fresh reset obs (near rest), not the fallen state...
  raw = (obs[ended] - 0.5) * 2 * np.asarray(wc.OBSERVATION_RANGES)
  assert np.all(np.abs(raw) <= env.reset_noise + 1e-6)
  assert np.all(np.abs(obs[ended] - info["last_obs"][ended]).max(-1) > 0.1)
  # ...and each episode of a slot starts differently (Brax's AutoReset would repeat one).
  slot_starts = obs[:, 0][ended[:, 0]]
  assert len(slot_starts) >= 3 and np.unique(slot_starts, axis=0).shape[0] == len(slot_starts)


class _NeverTerminating(WheeledCartPole):
  """The cart-pole with termination switched off, to reach the time limit."""

  def step(self, state, action):
    state = super().step(state, action)
    return state.replace(done=jnp.zeros_like(state.done))


def test_truncation_at_195_steps():
  training_env = wrap_for_training(_NeverTerminating(), EPISODE_LENGTH)

  @jax.jit
  def run(keys):
    state = training_env.reset(keys)

    def one_step(state, _):
      state = training_env.step(state, jnp.zeros(keys.shape[0], jnp.int32))
      return state, (state.done, state.info["truncation"], state.info["episode_return"])

    return jax.lax.scan(one_step, state, None, length=2 * EPISODE_LENGTH + 5)[1]

  done, truncation, episode_return = jax.device_get(run(jax.random.split(jax.random.PRNGKey(0), 2)))
  ends = np.nonzero(done[:, 0])[0]
  np.testing.assert_array_equal(ends, [EPISODE_LENGTH - 1, 2 * EPISODE_LENGTH - 1])
  np.testing.assert_array_equal(truncation[:, 0], done[:, 0])
  assert episode_return[ends[0], 0] == EPISODE_LENGTH and episode_return[ends[0] + 1, 0] == 1


def _c_rollout(env, actions, pole_angle):
  """MuJoCo C rollout of ``env``'s model from rest: (cart x, pole angle) per control step."""
  model, data = env.mj_model, mujoco.MjData(env.mj_model)
  data.qpos[:] = env.rest_qpos
  data.qpos[env._pole_qpos] = pole_angle
  path = []
  for action in actions:
    data.ctrl[:] = wc.WHEEL_SPEED if action == 0 else -wc.WHEEL_SPEED
    mujoco.mj_step(model, data, nstep=env.n_substeps)
    path.append((data.qpos[env._cart_qpos], data.qpos[env._pole_qpos]))
  return np.array(path)


# (action sequence, initial pole angle): alternating, blocks of two, a random sequence.
_TRACKING_CASES = [
    (np.tile([0, 1], 50), 0.02),
    (np.tile([0, 0, 1, 1], 25), 0.0),
    (np.random.default_rng(0).integers(0, 2, 100), 0.03),
]


@pytest.mark.parametrize("actions,pole_angle", _TRACKING_CASES)
def test_rolling_model_tracks_contact_model(actions, pole_angle):
  """Same actions on both models until the contact pole falls past 15 degrees.

  Tolerance over that window: 0.02 m of cart position and 0.08 rad of pole angle (the open
  loop pole is unstable, so errors grow towards the end of the window).
  """
  contact = _c_rollout(WheeledCartPole("contact"), actions, pole_angle)
  rolling = _c_rollout(WheeledCartPole("rolling"), actions, pole_angle)
  alive = np.cumprod(np.abs(contact[:, 1]) <= wc.MAX_POLE_ANGLE).astype(bool)
  assert alive.sum() >= 15
  error = np.abs(rolling - contact)[alive].max(axis=0)
  assert error[0] < 0.02 and error[1] < 0.08, error


@pytest.mark.parametrize("model", ["rolling", "contact"])
def test_mjx_matches_mujoco_c(model):
  """100 physics steps from the same state and controls: MJX within 2e-3 of MuJoCo C."""
  env = WheeledCartPole(model)
  mj_data = mujoco.MjData(env.mj_model)
  mj_data.qpos[:] = env.rest_qpos
  mj_data.qpos[env._pole_qpos] = 0.05
  mjx_data = mjx.put_data(env.mj_model, mj_data)
  mjx_step = jax.jit(mjx.step)
  controls = np.repeat([wc.WHEEL_SPEED, -wc.WHEEL_SPEED, wc.WHEEL_SPEED], [30, 40, 30])
  for control in controls:
    mj_data.ctrl[:] = control
    mujoco.mj_step(env.mj_model, mj_data)
    mjx_data = mjx_step(env.mjx_model, mjx_data.replace(ctrl=jnp.full(env.mj_model.nu, control)))
  assert abs(mj_data.qvel[env._cart_dof]) > 0.1  # The cart is moving: something happened.
  np.testing.assert_allclose(mjx_data.qpos, mj_data.qpos, atol=2e-3)
  np.testing.assert_allclose(mjx_data.qvel, mj_data.qvel, atol=2e-2)


def test_missing_file_is_a_clear_error(tmp_path):
  path = tmp_path / "absent.xml"
  with pytest.raises(ValueError, match=f"^{path}: MJCF file not found$"):
    WheeledCartPole(xml_path=str(path))


def test_malformed_file_is_a_clear_error(tmp_path):
  path = tmp_path / "broken.xml"
  path.write_text("<mujoco><worldbody><body></mujoco>")
  with pytest.raises(ValueError, match="broken.xml: malformed MJCF") as error:
    WheeledCartPole(xml_path=str(path))
  assert "\n" not in str(error.value)


def test_missing_joint_is_a_clear_error(tmp_path):
  path = tmp_path / "no_pole.xml"
  path.write_text('<mujoco><worldbody><body name="cart"><joint name="cart_x" type="slide"/>'
                  '<geom type="box" size="0.1 0.1 0.1"/></body></worldbody>'
                  '<actuator><velocity joint="cart_x"/></actuator></mujoco>')
  with pytest.raises(ValueError, match="no_pole.xml: model has no joint named 'pole_hinge'"):
    WheeledCartPole(xml_path=str(path))


def test_unknown_model_name():
  with pytest.raises(ValueError, match="unknown model 'wheely'"):
    WheeledCartPole("wheely")


def test_symmetric_observations_by_hand():
  # Deepbots: each of x / 0.4, v / 0.2, angle / 0.23, angular velocity / 1.5 in [-1, 1], the
  # cart position not clipped; the paper's unit range maps the same values to [0, 1], clipped.
  unit, symmetric = WheeledCartPole(), WheeledCartPole(observation_range="symmetric")
  qpos = jnp.zeros(unit.mj_model.nq).at[unit._cart_qpos].set(0.6).at[unit._pole_qpos].set(-0.115)
  qvel = jnp.zeros(unit.mj_model.nv).at[unit._cart_dof].set(0.4).at[unit._pole_dof].set(0.75)
  np.testing.assert_allclose(symmetric.observe(qpos, qvel), [1.5, 1.0, -0.5, 0.5], rtol=1e-6)
  np.testing.assert_allclose(unit.observe(qpos, qvel), [1.0, 1.0, 0.25, 0.75], rtol=1e-6)
  rest = symmetric.observe(jnp.asarray(symmetric.rest_qpos), jnp.zeros(symmetric.mj_model.nv))
  np.testing.assert_allclose(rest, 0.0, atol=1e-6)


def test_unknown_observation_range():
  with pytest.raises(ValueError, match="observation range 'wide' is not one of unit, symmetric"):
    WheeledCartPole(observation_range="wide")


def test_envs_share_a_physics_step_only_when_their_physics_are_the_same(env, jitted, tmp_path):
  # (wheeled_cartpole._PHYSICS_STEPS: one jitted physics step per distinct compiled model, so that
  # MJX is traced once per process, not once per env.)
  unit, symmetric = env, WheeledCartPole(observation_range="symmetric")
  assert unit._jitted_physics is symmetric._jitted_physics  # the observation is not the physics
  assert WheeledCartPole("contact")._jitted_physics is not unit._jitted_physics
  # The shipped MJCF with a pole of twice the mass, as a file of the user's: its own step, by its physics.
  with open(wc.default_xml_path("rolling")) as f:
    xml = f.read()
  heavy_pole = 'size="0.01 0.01 0.5" pos="0 0 0.5" mass="0.2"'
  assert xml.count(heavy_pole) == 1
  path = tmp_path / "heavy_pole.xml"
  path.write_text(xml.replace(heavy_pole, heavy_pole.replace('mass="0.2"', 'mass="0.4"')))
  heavy = WheeledCartPole(xml_path=str(path))
  assert heavy._jitted_physics is not unit._jitted_physics
  tilted = lambda env: _set_state(env, env.reset(jax.random.PRNGKey(0)), pole_angle=0.1)
  steps = ((unit, jitted[1]), (heavy, jax.jit(heavy.step)))  # the module's env's step is compiled already
  after = [step(tilted(e), jnp.int32(0)).pipeline_state.qvel for e, step in steps]
  assert not np.allclose(after[0], after[1])
