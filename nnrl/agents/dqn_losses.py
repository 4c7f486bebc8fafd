"""The DQN's losses, pure functions of (values, batch, settings): TD targets, Huber, dueling.

Kept apart from the agent (``nnrl.agents.dqn``) as PPO's losses are (``nnrl.agents.ppo``):
the agent binds them to its networks and its replay batches.
"""

import jax
import jax.numpy as jnp
import optax

from nnrl.agents.replay import ReplayBatch


def td_targets(reward: jax.Array, terminated: jax.Array, next_q_online: jax.Array, next_q_target: jax.Array,
               gamma: float, double_dqn: bool = True) -> jax.Array:
  """One-step TD targets ``r + gamma * (1 - terminated) * Q_target(s', a')`` [B].

  Args:
    reward, terminated: [B]; a time-limit end is not terminated: it bootstraps (from the
      state it reached, the transition's ``next_obs``).
    next_q_online, next_q_target: [B, A] the online and target networks' values of s'.
    gamma: discount.
    double_dqn: ``a'`` is the online argmax (double DQN); the target's own argmax otherwise.
  """
  chooser = next_q_online if double_dqn else next_q_target
  next_action = jnp.argmax(chooser, axis=-1)
  next_value = jnp.take_along_axis(next_q_target, next_action[:, None], axis=-1)[:, 0]
  return reward + gamma * (1.0 - terminated) * next_value


def huber(error: jax.Array, delta: float) -> jax.Array:
  """Huber loss of a TD error: ``error^2 / 2`` within ``delta``, ``delta * (|error| - delta / 2)`` beyond."""
  return optax.losses.huber_loss(error, delta=delta)


def dueling_q(advantages: jax.Array, value: jax.Array) -> jax.Array:
  """Q-values ``V(s) + A(s, a) - mean_a A(s, a)`` [..., A] from advantages [..., A] and a value [...].

  The advantage stream's level is free (only its differences reach Q), as a policy's logits
  are: a non-negative advantage network then needs only to order the actions, while the
  unconstrained value network carries the state's value.
  """
  return value[..., None] + advantages - jnp.mean(advantages, axis=-1, keepdims=True)


def q_loss(q_values, online, target, batch: ReplayBatch, gamma: float, huber_delta: float,
           double_dqn: bool) -> tuple[jax.Array, jax.Array]:
  """Mean Huber loss of the online Q-values of ``batch`` against fixed (double-)DQN targets.

  Args:
    q_values: ``q_values(params, obs [B, obs]) -> [B, A]``.
    online, target: the online and target parameters (whatever ``q_values`` takes).
    batch: sampled transitions ([B] leaves).
    gamma, huber_delta, double_dqn: as in ``nnrl.agents.dqn.DQNConfig``.

  Returns:
    (loss [], mean online Q-value of the actions taken []).
  """
  q = q_values(online, batch.obs)
  taken = jnp.take_along_axis(q, batch.action[:, None], axis=-1)[:, 0]
  next_q_target = q_values(target, batch.next_obs)
  # Without double DQN the online values of s' go unused and XLA drops them.
  next_q_online = q_values(online, batch.next_obs)
  target_q = jax.lax.stop_gradient(
      td_targets(batch.reward, batch.terminated, next_q_online, next_q_target, gamma, double_dqn))
  return jnp.mean(huber(taken - target_q, huber_delta)), jnp.mean(taken)
