"""What Brax's own trainers need to train on `nnrl.envs.WheeledCartPole`.

Importing `nnrl.envs` registers the cart-pole with Brax (``"wheeled_cartpole"``; keyword
arguments of ``brax.envs.get_environment`` go to `WheeledCartPole`). Two more pieces make
``brax.training.agents.ppo.train`` run on it:

* `jax_patched_for_brax` (or `patch_jax_for_brax`): brax 0.14.2's PPO, SAC and APG trainers
  call ``jax.device_put_replicated``, which jax 0.10 removed. Nothing is patched on import;
  the patch is applied only where asked, and only while jax lacks the function.
* `make_categorical_ppo_networks`: Brax's network factories build Gaussian policies over a
  continuous action vector of ``action_size`` dimensions. The cart-pole's ``action_size=2``
  is the number of *discrete* actions (int32 0 forward / 1 backward), so its policy is a
  categorical over 2 logits; pass this factory as ``network_factory``.

Example::

  import brax.envs
  from brax.training.agents.ppo import train as ppo
  import nnrl.envs
  from nnrl.envs import brax_interop

  env = brax.envs.get_environment("wheeled_cartpole")
  with brax_interop.jax_patched_for_brax():
    make_policy, params, metrics = ppo.train(
        environment=env, num_timesteps=100_000, episode_length=195, num_envs=64,
        network_factory=brax_interop.make_categorical_ppo_networks)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
import contextlib

from brax.training import distribution
from brax.training import networks as brax_networks
from brax.training import types as brax_types
from brax.training.agents.ppo import networks as ppo_networks
import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec
import numpy as np

from nnrl.networks import relu2

# Brax's trainers name their pmap axis "i" (`_PMAP_AXIS_NAME` in brax/training/agents/*/train.py).
_BRAX_PMAP_AXIS = "i"
_SHIMMED = "device_put_replicated"


def _device_put_replicated(tree, devices: Sequence[jax.Device]):
  """``jax.device_put_replicated``: ``tree`` copied onto each of ``devices`` along a new leading axis.

  The copies are one array sharded over a mesh whose axis is named like Brax's pmap axis;
  jax's own leftover implementation names it "_device_put_replicated", which makes Brax's
  training epoch compile twice (once for the initial state, once for its own outputs).
  """
  sharding = NamedSharding(Mesh(np.array(devices), (_BRAX_PMAP_AXIS,)), PartitionSpec(_BRAX_PMAP_AXIS))
  stacked = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * len(devices)), tree)
  return jax.device_put(stacked, sharding)


def patch_jax_for_brax() -> bool:
  """Gives jax a ``device_put_replicated`` for Brax's trainers, for the rest of the process.

  Does nothing where jax still has its own (versions before 0.10). Prefer
  `jax_patched_for_brax`, which undoes the patch afterwards.

  Returns:
    True if the stand-in was installed by this call, False if jax needed none or already has it.
  """
  if _SHIMMED in vars(jax):
    return False
  setattr(jax, _SHIMMED, _device_put_replicated)
  return True


@contextlib.contextmanager
def jax_patched_for_brax() -> Iterator[None]:
  """`patch_jax_for_brax` for the duration of a ``with`` block; jax is as it was afterwards."""
  installed = patch_jax_for_brax()
  try:
    yield
  finally:
    if installed:
      delattr(jax, _SHIMMED)


class _Categorical:
  """A categorical distribution over the last axis of ``logits`` [..., num_actions] (Brax's API)."""

  def __init__(self, logits: jax.Array):
    self.logits = logits
    # Brax's PPO loss logs the mean/min/max of `loc` and `scale`: the logits and probabilities.
    self.loc = logits
    self.scale = jax.nn.softmax(logits)

  def sample(self, seed: jax.Array) -> jax.Array:
    return jax.random.categorical(seed, self.logits)

  def mode(self) -> jax.Array:
    return jnp.argmax(self.logits, axis=-1)

  def log_prob(self, actions: jax.Array) -> jax.Array:
    log_probs = jax.nn.log_softmax(self.logits)
    return jnp.take_along_axis(log_probs, actions.astype(jnp.int32)[..., None], axis=-1)[..., 0]

  def entropy(self) -> jax.Array:
    log_probs = jax.nn.log_softmax(self.logits)
    return -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1)

  def kl_divergence(self, old: _Categorical) -> jax.Array:
    """KL(self || old), summed over the actions."""
    log_p, log_q = jax.nn.log_softmax(self.logits), jax.nn.log_softmax(old.logits)
    return jnp.sum(jnp.exp(log_p) * (log_p - log_q), axis=-1)


class CategoricalDistribution(distribution.ParametricDistribution):
  """Brax ``ParametricDistribution`` of one discrete action: the parameters are its logits.

  Samples and modes are int32 action indices [...], which go to the env unchanged.
  """

  def __init__(self, num_actions: int):
    super().__init__(param_size=num_actions, postprocessor=distribution.IdentityPostprocessor(),
                     event_ndims=0, reparametrizable=False)

  def create_dist(self, parameters: jax.Array) -> _Categorical:
    return _Categorical(parameters)


def make_categorical_ppo_networks(
    observation_size: brax_types.ObservationSize,
    action_size: int,
    preprocess_observations_fn: brax_types.PreprocessObservationFn = brax_types.identity_observation_preprocessor,
    policy_hidden_layer_sizes: Sequence[int] = (10, 10),
    value_hidden_layer_sizes: Sequence[int] = (10, 10),
    policy_activation: Callable[[jax.Array], jax.Array] = relu2,
    value_activation: Callable[[jax.Array], jax.Array] = nn.relu,
) -> ppo_networks.PPONetworks:
  """Brax PPO networks for discrete actions; the defaults are the paper's.

  A ``network_factory`` for ``brax.training.agents.ppo.train``: its signature is that of
  ``brax.training.agents.ppo.networks.make_ppo_networks`` (change the defaults with
  ``functools.partial``). The policy network outputs ``action_size`` logits, and the
  action distribution is a categorical over them.

  Args:
    observation_size: the env's observation size (4 for the cart-pole).
    action_size: the number of discrete actions (the cart-pole's ``action_size``, 2).
    preprocess_observations_fn: Brax's observation normaliser, passed by ``train``.
    policy_hidden_layer_sizes: hidden widths of the actor (the paper: 10, 10).
    value_hidden_layer_sizes: hidden widths of the critic (the paper: 10, 10).
    policy_activation: the actor's hidden activation (the paper: ReLU capped at 2).
    value_activation: the critic's hidden activation (ReLU).

  Returns:
    ``PPONetworks`` whose ``parametric_action_distribution`` is a `CategoricalDistribution`.
  """
  kernel_init = jax.nn.initializers.lecun_normal()  # flax's default, as nnrl's own networks
  # distribution_type="tanh_normal" only makes make_policy_network a plain MLP of param_size
  # outputs ("normal" would add a noise scale); the distribution itself is the categorical.
  policy = brax_networks.make_policy_network(
      action_size, observation_size, preprocess_observations_fn,
      hidden_layer_sizes=policy_hidden_layer_sizes, activation=policy_activation,
      kernel_init=kernel_init, distribution_type="tanh_normal")
  value = brax_networks.make_value_network(
      observation_size, preprocess_observations_fn, hidden_layer_sizes=value_hidden_layer_sizes,
      activation=value_activation, kernel_init=kernel_init)
  return ppo_networks.PPONetworks(policy_network=policy, value_network=value,
                                  parametric_action_distribution=CategoricalDistribution(action_size))
