"""PPO's maths, which both PPO agents share, as free functions (as Brax keeps ``ppo/losses.py``):
GAE, the Monte-Carlo returns and the losses. What the agents share beyond it is
``nnrl.agents.actor_critic``.

The losses take the network module and its parameters, so the vectorised and the episodic
agent bind the same functions to their own data; an optional ``mask`` [N] (1 = a real sample,
0 = padding) turns every mean into a mean over the real samples only, which is how the
episodic agent trains on an episode's last, shorter minibatch with fixed shapes.

References:
  Schulman et al., "Proximal Policy Optimization Algorithms", 2017.
  Schulman et al., "High-Dimensional Continuous Control Using Generalized Advantage
  Estimation", 2016.
"""

import jax
import jax.numpy as jnp


def gae(values: jax.Array, next_values: jax.Array, rewards: jax.Array, terminated: jax.Array,
        episode_end: jax.Array, gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
  """Generalised advantage estimation over a rollout ([T] or [T, B] arrays, time first).

  A time-limit end is bootstrapped from the value of the state it reached
  (``next_values``); a failure (``terminated``) is not. Advantages never flow across the
  end of an episode (``episode_end``, 1 at the last step of an episode, either kind).

  Returns:
    (advantages, returns), both shaped like ``values``, with returns = advantages + values.
  """
  deltas = rewards + gamma * (1.0 - terminated) * next_values - values

  def backward(advantage, step):
    delta, end = step
    advantage = delta + gamma * lam * (1.0 - end) * advantage
    return advantage, advantage

  _, advantages = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, episode_end), reverse=True)
  return advantages, advantages + values


def discounted_returns(rewards: jax.Array, gamma: float) -> jax.Array:
  """The Monte-Carlo return of every step of one episode, rewards [T] -> [T].

  ``G_t = r_t + gamma G_{t+1}`` from ``G_T = 0``: nothing is bootstrapped, whether the
  episode failed or hit its time limit (the Deepbots agent's "unroll rewards"). Zero rewards
  past the episode's end add nothing, so a padded buffer gives the episode's returns.
  """
  def backward(following, reward):
    value = reward + gamma * following
    return value, value

  _, returns = jax.lax.scan(backward, jnp.zeros_like(rewards[0]), rewards, reverse=True)
  return returns


def masked_mean(x: jax.Array, mask: jax.Array | None) -> jax.Array:
  """Mean of x [N], over the samples where mask [N] is 1 when a mask is given."""
  if mask is None:
    return x.mean()
  return jnp.sum(mask * x) / jnp.maximum(jnp.sum(mask), 1.0)


def actor_loss(actor, actor_params, obs: jax.Array, action: jax.Array, old_log_prob: jax.Array,
               advantage: jax.Array, clip_eps: float, entropy_coef: float = 0.0,
               mask: jax.Array | None = None) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
  """The negated PPO clipped surrogate (a loss to minimise), minus the entropy bonus.

  Args:
    actor: the policy module (logits out); actor_params its parameters.
    obs [N, obs], action [N] int, old_log_prob [N] (log-probability of the action under the
      policy that collected it), advantage [N].
    clip_eps: the ratio clipping epsilon.
    entropy_coef: weight of the entropy bonus.
    mask: [N] sample weights (1 real, 0 padding), or None for a plain mean.

  Returns:
    (loss [], (entropy [], approximate KL [])).
  """
  log_probs = jax.nn.log_softmax(actor.apply({"params": actor_params}, obs))
  log_prob = jnp.take_along_axis(log_probs, action[:, None], axis=-1)[:, 0]
  ratio = jnp.exp(log_prob - old_log_prob)
  # Standard PPO; the paper's printed min(r_clip A, r_clip A) is a typo.
  surrogate = jnp.minimum(ratio * advantage, jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps) * advantage)
  entropy = masked_mean(-jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1), mask)
  approx_kl = masked_mean((ratio - 1.0) - (log_prob - old_log_prob), mask)
  return -masked_mean(surrogate, mask) - entropy_coef * entropy, (entropy, approx_kl)


def critic_loss(critic, critic_params, obs: jax.Array, returns: jax.Array,
                mask: jax.Array | None = None) -> jax.Array:
  """Mean squared error of the critic's values on obs [N, obs] to the returns [N]: []."""
  return masked_mean((critic.apply({"params": critic_params}, obs) - returns) ** 2, mask)
