"""Tests of the Gymnasium cart-pole on MuJoCo C (nnrl.envs.gymnasium_env) against the MJX env."""

import gymnasium
from gymnasium.utils.env_checker import check_env
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl.envs import EPISODE_LENGTH, WheeledCartPole
from nnrl.envs import gymnasium_env
from nnrl.envs.gymnasium_env import ENV_ID, WheeledCartPoleEnv

# tests/test_wheeled_cartpole.py::test_mjx_matches_mujoco_c: MJX within these of MuJoCo C
# over 100 physics steps (here 50 actions of 2 substeps).
QPOS_TOLERANCE, QVEL_TOLERANCE = 2e-3, 2e-2


@pytest.mark.filterwarnings("ignore:.*Box observation space m.*infinity")  # symmetric: cart unclipped
@pytest.mark.parametrize("model,observation_range", [("rolling", "unit"), ("rolling", "symmetric"),
                                                     ("contact", "unit")])
def test_check_env_passes(model, observation_range):
  env = gymnasium.make(ENV_ID, model=model, observation_range=observation_range)
  check_env(env.unwrapped)
  assert env.spec.max_episode_steps == EPISODE_LENGTH == 195
  assert env.action_space == gymnasium.spaces.Discrete(2)


def test_make_imports_the_module_itself():
  env = gymnasium.make(f"{gymnasium_env.__name__}:{ENV_ID}", reset_noise=0.0)
  observation, _ = env.reset(seed=0)
  np.testing.assert_array_equal(observation, [0.5, 0.5, 0.5, 0.5])  # at rest, centred, upright


@pytest.fixture(scope="module")
def mjx_step():
  env = WheeledCartPole()
  return env, jax.jit(env.step)


# (MJX reset key, actions): alternating, blocks of two, a random sequence; 50 actions each.
_CASES = [(0, np.tile([0, 1], 25)), (1, np.tile([0, 0, 1, 1], 13)[:50]),
          (2, np.random.default_rng(0).integers(0, 2, 50))]


@pytest.mark.parametrize("key,actions", _CASES)
def test_tracks_the_mjx_env(mjx_step, key, actions):
  """From an MJX start state, the same actions: the same trajectory, observations and ends."""
  mjx_env, step = mjx_step
  state = mjx_env.reset(jax.random.PRNGKey(key))
  env = WheeledCartPoleEnv()
  observation = env.set_state(np.asarray(state.pipeline_state.qpos), np.asarray(state.pipeline_state.qvel))
  np.testing.assert_allclose(observation, state.obs, atol=1e-6)
  mjx_done, c_done = [], []
  for action in actions:
    state = step(state, jnp.int32(action))
    observation, reward, terminated, truncated, _ = env.step(int(action))
    np.testing.assert_allclose(env.data.qpos, state.pipeline_state.qpos, atol=QPOS_TOLERANCE)
    np.testing.assert_allclose(env.data.qvel, state.pipeline_state.qvel, atol=QVEL_TOLERANCE)
    # The observation mapping: the MJX env's, applied to this env's state.
    np.testing.assert_allclose(observation, mjx_env.observe(jnp.asarray(env.data.qpos, jnp.float32),
                                                            jnp.asarray(env.data.qvel, jnp.float32)), atol=1e-6)
    assert reward == float(state.reward) == 1.0 and truncated is False
    mjx_done.append(bool(state.done))
    c_done.append(terminated)
  assert c_done == mjx_done
  assert abs(env.data.qvel[mjx_env._cart_dof]) > 0.05  # the cart moved: something was compared


def test_symmetric_observations_as_the_mjx_env():
  mjx_env, env = WheeledCartPole(observation_range="symmetric"), WheeledCartPoleEnv(observation_range="symmetric")
  qpos = np.zeros(env.mj_model.nq)
  qpos[mjx_env._cart_qpos], qpos[mjx_env._pole_qpos] = 0.6, -0.115
  qvel = np.zeros(env.mj_model.nv)
  qvel[mjx_env._cart_dof], qvel[mjx_env._pole_dof] = 0.4, 0.75
  np.testing.assert_allclose(env.set_state(qpos, qvel), [1.5, 1.0, -0.5, 0.5], rtol=1e-6)  # by hand
  np.testing.assert_allclose(env.set_state(qpos, qvel), mjx_env.observe(jnp.asarray(qpos), jnp.asarray(qvel)),
                             rtol=1e-6)


def test_reset_noise_is_uniform_within_its_bound():
  env = WheeledCartPoleEnv(reset_noise=0.05)
  env.reset(seed=0)
  starts = []
  for _ in range(300):
    env.reset()
    starts.append([env.data.qpos[env._cart_qpos], env.data.qvel[env._cart_dof],
                   env.data.qpos[env._pole_qpos], env.data.qvel[env._pole_dof]])
  deviation = np.abs(np.array(starts) - [env.rest_qpos[env._cart_qpos], 0.0, env.rest_qpos[env._pole_qpos], 0.0])
  assert np.all(deviation <= 0.05) and np.all(deviation.max(axis=0) > 0.045)
  assert np.all(np.abs(np.mean(starts, axis=0) - [0.0, 0.0, 0.0, 0.0]) < 0.01)


def test_a_fall_terminates():
  env = WheeledCartPoleEnv(reset_noise=0.0)
  env.reset(seed=0)
  qpos = env.rest_qpos.copy()
  qpos[env._pole_qpos] = 0.25  # just inside 15 degrees, falling
  env.set_state(qpos, np.zeros(env.mj_model.nv))
  ends = [env.step(1)[2] for _ in range(5)]  # backward: the cart pulls away under the pole
  assert ends[0] is False and ends[-1] is True


@pytest.mark.parametrize("action", [2, -1, 0.5, np.zeros(2)])
def test_a_bad_action_is_a_clear_error(action):
  env = WheeledCartPoleEnv()
  env.reset(seed=0)
  with pytest.raises(ValueError, match=r"^action .*: WheeledCartPoleEnv.step takes one discrete action, "
                     r"0 \(forward\) or 1 \(backward\)$"):
    env.step(action)


def test_render_mode_is_a_clear_error():
  with pytest.raises(ValueError, match="^render_mode 'human': WheeledCartPoleEnv draws nothing; use None"):
    WheeledCartPoleEnv(render_mode="human")


def test_unknown_observation_range():
  with pytest.raises(ValueError, match="observation range 'wide' is not one of unit, symmetric"):
    WheeledCartPoleEnv(observation_range="wide")
