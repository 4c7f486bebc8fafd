"""Tests of nnrl.envs.brax_interop: Brax's own PPO trains on the registered cart-pole."""

import brax.envs
from brax.training.agents.ppo import train as brax_ppo
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import nnrl.envs
from nnrl.envs import brax_interop

_SHIMMED = "device_put_replicated"
needs_shim = pytest.mark.skipif(_SHIMMED in vars(jax), reason="this jax still has device_put_replicated")


@needs_shim
def test_importing_nnrl_patches_nothing():
  assert _SHIMMED not in vars(jax)
  with pytest.raises(AttributeError, match="device_put_replicated"):
    jax.device_put_replicated  # noqa: B018


@needs_shim
def test_the_patch_lasts_only_for_the_with_block():
  with brax_interop.jax_patched_for_brax():
    replicated = jax.device_put_replicated({"w": jnp.arange(3.0)}, jax.local_devices()[:1])
  assert _SHIMMED not in vars(jax)
  np.testing.assert_array_equal(replicated["w"], [[0.0, 1.0, 2.0]])  # a leading device axis
  assert replicated["w"].sharding.mesh.axis_names == ("i",)  # Brax's pmap axis


def test_get_environment_builds_the_cart_pole_with_its_kwargs():
  env = brax.envs.get_environment(nnrl.envs.BRAX_NAME, observation_range="symmetric", reset_noise=0.0)
  assert isinstance(env, nnrl.envs.WheeledCartPole)
  assert env.observation_range == "symmetric" and env.reset_noise == 0.0
  np.testing.assert_allclose(env.reset(jax.random.PRNGKey(0)).obs, 0.0, atol=1e-6)


@pytest.mark.parametrize("action", [jnp.zeros(2), jnp.float32(0.0), jnp.zeros(2, jnp.int32)])
def test_a_continuous_action_is_a_clear_error(action):
  env = nnrl.envs.WheeledCartPole()
  state = env.reset(jax.random.PRNGKey(0))
  with pytest.raises(ValueError, match=r"^action of dtype \w+ and shape \[.*\]: WheeledCartPole.step takes one "
                     r"discrete action, an integer of shape \[\] .*action_size=2 is the number of actions") as error:
    jax.jit(env.step)(state, action)
  assert "\n" not in str(error.value)


def test_categorical_distribution_by_hand():
  dist = brax_interop.CategoricalDistribution(2)
  logits = jnp.array([[0.0, 0.0], [jnp.log(3.0), 0.0]])  # probabilities (1/2, 1/2) and (3/4, 1/4)
  actions = jnp.array([1, 0], jnp.int32)
  np.testing.assert_allclose(dist.log_prob(logits, actions), np.log([0.5, 0.75]), rtol=1e-6)
  np.testing.assert_array_equal(dist.mode(logits)[1], 0)
  entropy = dist.entropy(logits, jax.random.PRNGKey(0))
  np.testing.assert_allclose(entropy, [np.log(2.0), -(0.75 * np.log(0.75) + 0.25 * np.log(0.25))], rtol=1e-6)
  samples = dist.sample(jnp.zeros((4000, 2)).at[:, 0].set(jnp.log(3.0)), jax.random.PRNGKey(1))
  assert samples.dtype == jnp.int32 and abs(float(jnp.mean(samples == 0)) - 0.75) < 0.03
  kl = dist.create_dist(logits[1]).kl_divergence(dist.create_dist(logits[0]))
  np.testing.assert_allclose(kl, 0.75 * np.log(1.5) + 0.25 * np.log(0.5), rtol=1e-6)


@pytest.fixture
def unoptimised_compiles():
  """XLA without its expensive passes (the same program; it compiles 2-3x faster here)."""
  before = jax.config.values["jax_disable_most_optimizations"]
  jax.config.update("jax_disable_most_optimizations", True)
  yield
  jax.config.update("jax_disable_most_optimizations", before)


def test_brax_ppo_trains_on_the_registered_env(unoptimised_compiles):
  del unoptimised_compiles
  env = brax.envs.get_environment(nnrl.envs.BRAX_NAME)
  steps = []
  with brax_interop.jax_patched_for_brax():
    make_policy, params, metrics = brax_ppo.train(
        environment=env, num_timesteps=4096, episode_length=nnrl.envs.EPISODE_LENGTH, num_envs=16,
        unroll_length=16, batch_size=8, num_minibatches=4, num_updates_per_batch=2, num_evals=1,
        run_evals=False, learning_rate=3e-3, entropy_cost=0.0, seed=0,
        network_factory=brax_interop.make_categorical_ppo_networks,
        progress_fn=lambda step, _: steps.append(step))
  assert steps and steps[-1] >= 4096
  _, policy_params, value_params = params
  assert policy_params["params"]["hidden_2"]["kernel"].shape == (10, 2)  # one logit per action
  assert value_params["params"]["hidden_2"]["kernel"].shape == (10, 1)
  assert np.isfinite(metrics["training/total_loss"]) and metrics["training/v_loss"] > 0
  # The trained policy's actions are what the env takes: one int32 index per observation.
  policy = make_policy(params, deterministic=True)
  actions, _ = policy(jnp.full((3, env.observation_size), 0.5), jax.random.PRNGKey(2))
  assert actions.shape == (3,) and actions.dtype == jnp.int32 and set(np.asarray(actions)) <= {0, 1}
