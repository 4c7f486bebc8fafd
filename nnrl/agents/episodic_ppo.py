"""The paper's Algorithm 1: one env, a PPO update after every episode, as the Deepbots agent.

The ``paper`` preset (the default). Per run and for each of ``config.episodes`` episodes:

1. run the current policy in one env for one episode, sampling actions, from a fresh random
   start, until it fails or reaches ``episode_length`` steps (Algorithm 1, lines 6-7);
2. GAE over that episode (line 8): a time-limit end is bootstrapped from the critic's value
   of the state reached, a failure is not (or, ``advantage="mc"``, the Deepbots agent's
   Monte-Carlo advantage ``G_t - V(s_t)``, V from the critic of each minibatch step);
3. ``update_epochs`` passes over the episode's transitions (lines 9-12), each in a fresh
   random order split into minibatches of ``minibatch_size`` whose last one holds the
   remainder (PyTorch's ``BatchSampler(SubsetRandomSampler(...), drop_last=False)``, as the
   Deepbots agent samples); per minibatch one actor step (clipped surrogate, then the
   method's projection: ASGA, CSGA or none) and then one critic step (MSE to the returns),
   each network's gradient clipped to ``max_grad_norm``.

Fixed shapes, variable work. An episode lives in a buffer of ``episode_length`` steps and
its true length ``n`` decides the work: the rollout is a ``lax.while_loop`` that stops at
the episode's end, and the update a ``lax.while_loop`` over ``update_epochs * ceil(n /
minibatch_size)`` minibatch steps whose samples past ``n`` are masked out of every mean. So a
10-step episode costs 10 env steps and 10 minibatch steps, not 195 and 125. Under ``vmap``
(seeds) a loop runs until the longest run of its device is done, the others masked;
``nnrl.training.devices`` gives every device its own loops. Padding changes nothing: tested against a
plain Python loop over the same minibatches (tests/test_episodic_ppo.py).

References:
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023, Algorithm 1 and Section 4.
  The Deepbots cart-pole PPO agent (deepbots-tutorials, ``PPO_agent.py``).
"""

import dataclasses
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from nnrl.agents.actor_critic import PPOAgent, PPOMetrics, PPOState
from nnrl.agents.base import HParams
from nnrl.agents.configs import Distillation, EpisodicPPOConfig
from nnrl.agents.distillation import Teacher, behaviour_params
from nnrl.agents.ppo import critic_loss, discounted_returns, gae
from nnrl.agents.shuffle import shuffle_indices
from nnrl.episode_log import log_episodes, log_rows
from nnrl.methods import Method
from nnrl.networks import Critic


@flax.struct.dataclass(kw_only=True)
class EpisodicState(PPOState):
  """Everything one run carries from episode to episode: a ``PPOState`` whose ``update`` counts
  the episodes' updates (one each, applied or masked) and whose ``episode_log`` rows are
  (return, length, mean probability of the chosen action, update index)."""


class Episode(NamedTuple):
  """One episode in a buffer of ``episode_length`` steps; entries from ``length`` on are 0."""

  obs: jax.Array  # [T, obs] the observation acted on
  action: jax.Array  # [T] int32
  log_prob: jax.Array  # [T] log-probability of the action when it was taken
  reward: jax.Array  # [T]
  next_obs: jax.Array  # [T, obs] the observation reached
  terminated: jax.Array  # [T] 1 at a failing last step (no bootstrap)
  length: jax.Array  # int32 [] the number of steps n


@dataclasses.dataclass(frozen=True)
class EpisodicPPO(PPOAgent):
  """The pure functions of one method's Algorithm 1 (see the module docstring).

  Attributes (``PPOAgent``'s):
    config: the static settings (``EpisodicPPOConfig``).
    method: how the actor starts and which projection keeps it non-negative.
    env: the unbatched env (``nnrl.envs.WheeledCartPole``); the time limit is the agent's.
    network: the actor (logits out); ``critic`` the value network.
    distillation: the static settings of distillation from a teacher, or None (plain PPO).
  """

  @staticmethod
  def training_env(env, config: EpisodicPPOConfig):
    """The unbatched env itself: one episode at a time, its time limit the rollout's."""
    del config
    return env

  def init(self, key: jax.Array, hparams: HParams, teacher: Teacher | None = None) -> EpisodicState:
    actor_key, critic_key, key = jax.random.split(key, 3)
    return self.fresh_state(EpisodicState, actor_key, critic_key, key, hparams, teacher)

  def loop(self, cond, body, carry, max_trips: int):
    """The loops whose trip count is the episode's (its steps, its minibatch steps).

    A ``lax.while_loop``: a short episode costs only its own steps. ``max_trips`` bounds
    the count; bench/episode_cost.py overrides this with a masked ``lax.scan`` of
    ``max_trips`` trips (the fixed-shape alternative) to measure the difference.
    """
    del max_trips
    return jax.lax.while_loop(cond, body, carry)

  # -- Algorithm 1, lines 6-7: one episode ------------------------------------------
  def rollout(self, actor_params, key: jax.Array, live: jax.Array) -> Episode:
    """One episode of the sampling policy from a fresh random start.

    Args:
      actor_params: the policy's parameters.
      key: PRNG key of the start state and the actions.
      live: bool []; False collects nothing (length 0), e.g. for a run that has stopped.
    """
    steps, obs_size = self.config.episode_length, self.env.observation_size
    reset_key, action_key = jax.random.split(key)
    zeros = jnp.zeros((steps,))
    empty = Episode(jnp.zeros((steps, obs_size)), jnp.zeros((steps,), jnp.int32), zeros, zeros,
                    jnp.zeros((steps, obs_size)), zeros, jnp.int32(0))

    def act(carry):
      env_state, episode, _ = carry
      t = episode.length
      logits = self.network.apply({"params": actor_params}, env_state.obs)
      action = jax.random.categorical(jax.random.fold_in(action_key, t), logits)
      log_prob = jax.nn.log_softmax(logits)[action]
      next_state = self.env.step(env_state, action)
      values = (env_state.obs, action, log_prob, next_state.reward, next_state.obs, next_state.done)
      episode = Episode(*(field.at[t].set(value) for field, value in zip(episode[:-1], values)), t + 1)
      going = (next_state.done == 0) & (t + 1 < steps)
      return next_state, episode, going

    _, episode, _ = self.loop(lambda carry: carry[2], act, (self.env.reset(reset_key), empty, live), steps)
    return episode

  # -- lines 8-12: GAE, then epochs of minibatches ------------------------------------
  def advantages(self, critic_params, episode: Episode) -> tuple[jax.Array, jax.Array]:
    """(advantages [T], returns [T]) of one episode, 0 past its end: GAE, or for ``advantage``
    "mc" the discounted returns and their advantages under ``critic_params``."""
    cfg = self.config
    valid = jnp.arange(cfg.episode_length) < episode.length
    critic = lambda obs: self.critic.apply({"params": critic_params}, obs)
    if cfg.advantage == "mc":
      returns = discounted_returns(episode.reward, cfg.gamma)
      return jnp.where(valid, returns - critic(episode.obs), 0.0), jnp.where(valid, returns, 0.0)
    # Every step from the last one on ends an episode, so nothing flows from the padding.
    last = jnp.arange(cfg.episode_length) >= episode.length - 1
    advantages, returns = gae(critic(episode.obs), critic(episode.next_obs), episode.reward, episode.terminated,
                              last.astype(jnp.float32), cfg.gamma, cfg.gae_lambda)
    if cfg.normalize_advantages:
      n = jnp.maximum(episode.length, 1)
      mean = jnp.sum(jnp.where(valid, advantages, 0.0)) / n
      std = jnp.sqrt(jnp.sum(jnp.where(valid, (advantages - mean) ** 2, 0.0)) / n)
      advantages = (advantages - mean) / (std + 1e-8)
    return jnp.where(valid, advantages, 0.0), jnp.where(valid, returns, 0.0)

  def minibatch_orders(self, key: jax.Array, length: jax.Array) -> jax.Array:
    """Each pass's order of the episode's steps, [update_epochs, max_minibatches * minibatch_size].

    Row e is a random permutation of the ``length`` real steps, then the padding; it is
    extended to whole minibatches (the extension is never a real sample).
    """
    cfg = self.config
    orders = jax.vmap(lambda k: shuffle_indices(k, cfg.episode_length, length))(
        jax.random.split(key, cfg.update_epochs))
    extra = cfg.max_minibatches * cfg.minibatch_size - cfg.episode_length
    return jnp.pad(orders, ((0, 0), (0, extra)))

  def learn(self, state: EpisodicState, episode: Episode, key: jax.Array):
    """The epochs of one episode's update; returns the new (actor, critic, opt states) and mean losses."""
    cfg = self.config
    advantages, returns = self.advantages(state.critic_params, episode)
    orders = self.minibatch_orders(key, episode.length)
    per_pass = (episode.length + cfg.minibatch_size - 1) // cfg.minibatch_size
    steps = cfg.update_epochs * per_pass
    loss = self.actor_objective(state, state.episodes)

    def minibatch_step(carry):
      j, actor_params, critic_params, actor_opt, critic_opt, sums = carry
      start = (j % jnp.maximum(per_pass, 1)) * cfg.minibatch_size
      position = start + jnp.arange(cfg.minibatch_size)
      index = jax.lax.dynamic_slice(orders[j // jnp.maximum(per_pass, 1)], (start,), (cfg.minibatch_size,))
      mask = (position < episode.length).astype(jnp.float32)
      obs, action, log_prob = episode.obs[index], episode.action[index], episode.log_prob[index]
      if cfg.advantage == "mc":
        # The Deepbots agent's G_t - V(s_t): V from the critic as this minibatch step finds it
        # (each step updates it), not from the critic the episode ended with.
        advantage = returns[index] - self.critic.apply({"params": critic_params}, obs)
      else:
        advantage = advantages[index]
      (a_loss, aux), actor_grads = jax.value_and_grad(loss, argnums=1, has_aux=True)(
          self.network, actor_params, obs, action, log_prob, advantage, cfg.clip_eps, cfg.entropy_coef,
          mask)
      actor_updates, actor_opt = self.actor_tx.update(actor_grads, actor_opt, actor_params)
      actor_params = optax.apply_updates(actor_params, actor_updates)
      c_loss, critic_grads = jax.value_and_grad(critic_loss, argnums=1)(
          self.critic, critic_params, obs, returns[index], mask)
      critic_updates, critic_opt = self.critic_tx.update(critic_grads, critic_opt, critic_params)
      critic_params = optax.apply_updates(critic_params, critic_updates)
      # Summed one step at a time, not reduced afterwards (see nnrl.training.devices).
      sums = jax.tree.map(jnp.add, sums, (a_loss, c_loss, *aux))
      return j + 1, actor_params, critic_params, actor_opt, critic_opt, sums

    carry = (jnp.int32(0), state.actor_params, state.critic_params, state.actor_opt_state,
             state.critic_opt_state, self.zero_sums())
    _, *new, sums = self.loop(lambda carry: carry[0] < steps, minibatch_step, carry,
                              cfg.update_epochs * cfg.max_minibatches)
    means = tuple(x / jnp.maximum(steps, 1).astype(jnp.float32) for x in sums)
    return new, means

  def update(self, state: EpisodicState, _=None) -> tuple[EpisodicState, PPOMetrics]:
    """One iteration of Algorithm 1: an episode, then its update."""
    cfg = self.config
    live = state.active & (state.episodes < cfg.episodes)
    key, rollout_key, learn_key = jax.random.split(state.key, 3)
    episode = self.rollout(behaviour_params(self.distillation, state), rollout_key, live)
    new, (a_loss, c_loss, entropy, kl, *distilled) = self.learn(state, episode, learn_key)
    guarded, applied = self.keep_finite(state, live, (a_loss, c_loss), new)

    valid = jnp.arange(cfg.episode_length) < episode.length
    length = episode.length.astype(jnp.float32)
    row = log_rows(jnp.sum(episode.reward), length,
                   jnp.sum(jnp.where(valid, jnp.exp(episode.log_prob), 0.0)) / jnp.maximum(length, 1.0),
                   state.update.astype(jnp.float32))
    episode_log, episodes = log_episodes(state.episode_log, state.episodes, live[None], row[None])
    state = guarded.replace(key=key, update=state.update + 1, episodes=episodes,
                            env_steps=state.env_steps + episode.length, episode_log=episode_log)
    return state, PPOMetrics(a_loss, c_loss, entropy, kl, applied, *distilled)


def make_episodic_ppo(config: EpisodicPPOConfig, env, method: Method,
                      distillation: Distillation | None = None) -> EpisodicPPO:
  """Builds Algorithm 1 for ``method`` on the unbatched ``env`` (``config`` validated here).

  With ``distillation`` the actor also learns from a teacher (``nnrl.agents.distillation``),
  whose parameters ``init`` then takes.
  """
  return EpisodicPPO.make(config, env, method, critic=Critic(), distillation=distillation)
