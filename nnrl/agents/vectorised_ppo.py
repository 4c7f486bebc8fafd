"""Vectorised PPO: many envs per run, an update after every fixed-length rollout.

The ``vectorised`` and ``tuned`` presets. Each update collects ``num_envs`` x
``rollout_length`` steps from batched, auto-resetting envs (``nnrl.envs.wrap_for_training``),
computes GAE, and runs epochs of shuffled minibatches, PureJaxRL-style, all in ``lax.scan``s.
It is a fast stand-in for the paper's protocol, not the protocol itself (that is
``nnrl.agents.episodic_ppo``: one env, an update after every episode).

``VectorisedPPO`` is an agent (``nnrl.agents.base.Agent``) with pure functions of one run's
:class:`TrainState`:

- ``init(key, hparams) -> TrainState``;
- ``update(state) -> (state, PPOMetrics)``: one PPO update (rollout, GAE, epochs of shuffled
  minibatches); ``run_chunk`` and ``train`` scan it (``nnrl.agents.base.AgentCore``).

Run length follows the paper: ``config.episodes`` training episodes per seed.
A seed that has completed them (or whose update went non-finite) stops
changing: its later updates are masked out, so a sweep whose seeds finish at
different times stays one program and a chunked run equals an unchunked one.

References:
  Schulman et al., "Proximal Policy Optimization Algorithms", 2017.
  Kirtas et al., "Using Part-based Representations for Explainable Deep
  Reinforcement Learning", ECML PKDD 2023, Algorithm 1.
"""

import dataclasses
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from nnrl.agents.actor_critic import PPOAgent, PPOMetrics, PPOState
from nnrl.agents.base import HParams
from nnrl.agents.configs import Distillation, VectorisedPPOConfig
from nnrl.agents.distillation import Teacher, behaviour_params
from nnrl.agents.optimizers import anneal_learning_rates
from nnrl.agents.ppo import critic_loss, gae
from nnrl.agents.shuffle import shuffle_indices
from nnrl.episode_log import log_episodes, log_rows
from nnrl.methods import Method
from nnrl.networks import Critic


@flax.struct.dataclass(kw_only=True)
class TrainState(PPOState):
  """Everything one seed's run carries from update to update: a ``PPOState`` and its envs.

  Attributes:
    env_state: the batched, auto-resetting env state [num_envs].
    episode_prob_sum: running sum, per env, of the probability of the chosen
      action in the current episode [num_envs].

  The ``episode_log`` rows are (return, length, mean probability of the chosen action, update
  index); kept on device so that the whole run, metrics included, is one checkpointable pytree.
  """

  env_state: Any
  episode_prob_sum: jax.Array


class RolloutStep(NamedTuple):
  """One control step of every env, as the update needs it ([num_envs] leaves)."""

  obs: jax.Array  # [B, obs]
  action: jax.Array  # [B]
  log_prob: jax.Array  # [B]
  reward: jax.Array  # [B]
  terminated: jax.Array  # [B] 1 where the episode ended by failure (no bootstrap)
  episode_end: jax.Array  # [B] 1 where the episode ended at all (time limit too)
  next_obs: jax.Array  # [B, obs] the state reached, before auto-reset


class EpisodeLog(NamedTuple):
  """Per step and env: did an episode end here, and its statistics ([T, B])."""

  ended: jax.Array
  episode_return: jax.Array
  episode_length: jax.Array
  chosen_prob: jax.Array  # mean probability of the chosen action over the episode


@dataclasses.dataclass(frozen=True)
class VectorisedPPO(PPOAgent):
  """The pure functions of one method's vectorised PPO (see the module docstring).

  Attributes (``PPOAgent``'s):
    config: the static settings (``VectorisedPPOConfig``).
    method: how the actor starts and which projection keeps it non-negative.
    env: the batched, time-limited, auto-resetting training env.
    network: the actor (logits out); ``critic`` the value network.
    distillation: the static settings of distillation from a teacher, or None (plain PPO).
  """

  def init(self, key: jax.Array, hparams: HParams, teacher: Teacher | None = None) -> TrainState:
    actor_key, critic_key, env_key, key = jax.random.split(key, 4)
    env_state = self.env.reset(jax.random.split(env_key, self.config.num_envs))
    return self.fresh_state(TrainState, actor_key, critic_key, key, hparams, teacher, env_state=env_state,
                            episode_prob_sum=jnp.zeros((self.config.num_envs,)))

  # -- rollout ----------------------------------------------------------------
  def _rollout(self, state: TrainState) -> tuple[TrainState, RolloutStep]:
    acting = behaviour_params(self.distillation, state)

    def env_step(carry, _):
      env_state, prob_sum, key = carry
      key, action_key = jax.random.split(key)
      obs = env_state.obs
      logits = self.network.apply({"params": acting}, obs)
      action = jax.random.categorical(action_key, logits)
      log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=-1)[:, 0]
      next_state = self.env.step(env_state, action)
      ended = next_state.done
      truncated = next_state.info["truncation"]
      prob_sum = prob_sum + jnp.exp(log_prob)
      length = next_state.info["episode_length"]
      log = EpisodeLog(ended, next_state.info["episode_return"], length, prob_sum / jnp.maximum(length, 1.0))
      transition = RolloutStep(obs, action, log_prob, next_state.reward, ended * (1.0 - truncated), ended,
                              next_state.info["last_obs"])
      prob_sum = jnp.where(ended > 0, 0.0, prob_sum)
      return (next_state, prob_sum, key), (transition, log)

    (env_state, prob_sum, key), (transitions, log) = jax.lax.scan(
        env_step, (state.env_state, state.episode_prob_sum, state.key), length=self.config.rollout_length)
    # In (step, env) order: the order episodes ended. A run that went non-finite
    # logs nothing more: its frozen policy's episodes are not training.
    ended = (log.ended.reshape(-1) > 0) & state.active
    rows = log_rows(log.episode_return.reshape(-1), log.episode_length.reshape(-1),
                             log.chosen_prob.reshape(-1), jnp.full(ended.shape, state.update, jnp.float32))
    episode_log, episodes = log_episodes(state.episode_log, state.episodes, ended, rows)
    state = state.replace(
        env_state=env_state, episode_prob_sum=prob_sum, key=key, episodes=episodes,
        env_steps=state.env_steps + self.config.batch_size, episode_log=episode_log)
    return state, transitions

  # -- one update ------------------------------------------------------------------
  def update(self, state: TrainState, _=None) -> tuple[TrainState, PPOMetrics]:
    """One PPO update: a rollout, GAE, then epochs of shuffled minibatches."""
    cfg = self.config
    episodes_before = state.episodes
    state, tr = self._rollout(state)
    critic = lambda obs: self.critic.apply({"params": state.critic_params}, obs)
    advantages, returns = gae(critic(tr.obs), critic(tr.next_obs), tr.reward, tr.terminated,
                              tr.episode_end, cfg.gamma, cfg.gae_lambda)
    if cfg.normalize_advantages:
      advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)

    flat = lambda x: x.reshape((cfg.batch_size,) + x.shape[2:])
    data = (flat(tr.obs), flat(tr.action), flat(tr.log_prob), flat(advantages), flat(returns))
    loss = self.actor_objective(state, episodes_before)

    def minibatch_step(carry, batch):
      actor_params, critic_params, actor_opt, critic_opt, sums = carry
      obs, action, log_prob, advantage, ret = batch
      (a_loss, aux), actor_grads = jax.value_and_grad(loss, argnums=1, has_aux=True)(
          self.network, actor_params, obs, action, log_prob, advantage, cfg.clip_eps, cfg.entropy_coef)
      c_loss, critic_grads = jax.value_and_grad(critic_loss, argnums=1)(self.critic, critic_params, obs, ret)
      # The trainer always passes params: the projections need them.
      actor_updates, actor_opt = self.actor_tx.update(actor_grads, actor_opt, actor_params)
      critic_updates, critic_opt = self.critic_tx.update(critic_grads, critic_opt, critic_params)
      # The metrics are summed here, one addition per step, rather than averaged
      # afterwards by a reduce: XLA:CPU orders a reduce's additions by the shape
      # of the whole vmapped batch, so a run's metrics would depend on the runs
      # beside it (see nnrl.training.devices).
      sums = jax.tree.map(jnp.add, sums, (a_loss, c_loss, *aux))
      return (optax.apply_updates(actor_params, actor_updates), optax.apply_updates(critic_params, critic_updates),
              actor_opt, critic_opt, sums), None

    def epoch(carry, key):
      order = shuffle_indices(key, cfg.batch_size)
      shuffled = jax.tree.map(
          lambda x: x[order].reshape((cfg.num_minibatches, cfg.minibatch_size) + x.shape[1:]), data)
      return jax.lax.scan(minibatch_step, carry, shuffled)

    key, epoch_key = jax.random.split(state.key)
    actor_opt, critic_opt = state.actor_opt_state, state.critic_opt_state
    if cfg.anneal_lr:
      actor_opt, critic_opt = anneal_learning_rates((actor_opt, critic_opt), (state.hparams.actor_lr, state.hparams.critic_lr),
                                                    episodes_before, cfg.episodes)
    carry = (state.actor_params, state.critic_params, actor_opt, critic_opt, self.zero_sums())
    *new, sums = jax.lax.scan(epoch, carry, jax.random.split(epoch_key, cfg.update_epochs))[0]
    a_loss, c_loss, entropy, kl, *distilled = (x / (cfg.update_epochs * cfg.num_minibatches) for x in sums)

    state, applied = self.keep_finite(state, state.active & (episodes_before < cfg.episodes), (a_loss, c_loss), new)
    state = state.replace(key=key, update=state.update + 1)
    return state, PPOMetrics(a_loss, c_loss, entropy, kl, applied, *distilled)


def make_vectorised_ppo(config: VectorisedPPOConfig, env, method: Method,
                        distillation: Distillation | None = None) -> VectorisedPPO:
  """Builds vectorised PPO for ``method`` on ``env``.

  Args:
    config: static settings (validated here).
    env: an unbatched env (``nnrl.envs.WheeledCartPole``); the agent batches it
      (``nnrl.envs.wrap_for_training``) with ``config.episode_length`` as the time limit.
    method: one of ``nnrl.methods.METHODS``.
    distillation: the static settings of distillation from a teacher (whose parameters
      ``init`` then takes), or None.

  Returns:
    A :class:`VectorisedPPO`; ``jax.jit(jax.vmap(agent.train))(keys, hparams)`` runs
    every seed in one compile.
  """
  return VectorisedPPO.make(config, env, method, critic=Critic(), distillation=distillation)
