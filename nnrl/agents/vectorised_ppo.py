"""Vectorised PPO: many envs per run, an update after every fixed-length rollout.

The ``vectorised`` and ``tuned`` presets. Each update collects ``num_envs`` x
``rollout_length`` steps from batched, auto-resetting envs (``nnrl.envs.wrap_for_training``),
computes GAE, and runs epochs of shuffled minibatches, PureJaxRL-style, all in ``lax.scan``s.
It is a fast stand-in for the paper's protocol, not the protocol itself (that is
``nnrl.agents.episodic_ppo``: one env, an update after every episode).

``VectorisedPPO`` is an agent (``nnrl.agents.base.Agent``) with pure functions of one run's
:class:`TrainState`:

- ``init(key, hparams) -> TrainState``;
- ``run_chunk(state) -> (state, PPOMetrics)``: ``config.updates_per_chunk`` PPO updates
  (rollout, GAE, epochs of shuffled minibatches) in one ``lax.scan``;
- ``train(key, hparams) -> (state, PPOMetrics)``: the whole run (every chunk).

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
import functools
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from nnrl.agents.base import HParams, all_finite, initial_status, keep_where, whole_run
from nnrl.agents.configs import Distillation, VectorisedPPOConfig
from nnrl.agents.distillation import Teacher, behaviour_params, distillation_scale, student_actor_loss
from nnrl.agents.optimizers import anneal_learning_rates, make_optimizer
from nnrl.agents.ppo import actor_loss, critic_loss, gae, init_actor_critic
from nnrl.agents.shuffle import shuffle_indices
from nnrl.episode_log import log_episodes, log_rows
from nnrl.methods import Method
from nnrl.networks import Actor, Critic


@flax.struct.dataclass
class TrainState:
  """Everything one seed's run carries from update to update.

  Attributes:
    actor_params, critic_params: network parameters.
    actor_opt_state, critic_opt_state: optax states.
    env_state: the batched, auto-resetting env state [num_envs].
    episode_prob_sum: running sum, per env, of the probability of the chosen
      action in the current episode [num_envs].
    key: PRNG key.
    update: updates done so far.
    episodes: training episodes completed so far.
    env_steps: control steps taken so far.
    nonfinite_update: index of the update whose loss or parameters went
      non-finite (the run then stops changing), or -1.
    hparams: this run's traced hyperparameters (the base learning rates).
    episode_log: the first ``config.episodes`` training episodes, in the order
      they ended: [episodes, 4] rows of (return, length, mean probability of the
      chosen action, update index); rows not yet reached are 0. Kept on device
      so that the whole run, metrics included, is one checkpointable pytree.
    teacher: the run's teacher (``nnrl.agents.distillation.Teacher``), or None without one.
  """

  actor_params: Any
  critic_params: Any
  actor_opt_state: Any
  critic_opt_state: Any
  env_state: Any
  episode_prob_sum: jax.Array
  key: jax.Array
  update: jax.Array
  episodes: jax.Array
  env_steps: jax.Array
  nonfinite_update: jax.Array
  hparams: HParams
  episode_log: jax.Array
  teacher: Teacher | None = None

  @property
  def active(self) -> jax.Array:
    return self.nonfinite_update < 0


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


class PPOMetrics(NamedTuple):
  """What one chunk reports: leaves [U] for its U updates."""

  actor_loss: jax.Array  # [U]
  critic_loss: jax.Array  # [U]
  entropy: jax.Array  # [U]
  approx_kl: jax.Array  # [U]
  applied: jax.Array  # [U] whether the update changed the parameters
  # With a teacher (nnrl.agents.distillation), the unweighted distillation terms [U]; None without.
  output_kl: jax.Array | None = None
  pkt: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class VectorisedPPO:
  """The pure functions of one method's vectorised PPO (see the module docstring).

  Attributes:
    config: the static settings.
    method: how the actor starts and which projection keeps it non-negative.
    env: the batched, time-limited, auto-resetting training env.
    network: the actor (logits out); ``critic`` the value network.
    distillation: the static settings of distillation from a teacher, or None (plain PPO).
  """

  config: VectorisedPPOConfig
  method: Method
  env: Any
  network: Actor
  critic: Critic
  distillation: Distillation | None = None

  # -- set-up ---------------------------------------------------------------
  @property
  def actor_tx(self) -> optax.GradientTransformation:
    return make_optimizer(self.config.actor_optimizer, self.config.max_grad_norm, self.method.projection)

  @property
  def critic_tx(self) -> optax.GradientTransformation:
    return make_optimizer(self.config.critic_optimizer, self.config.max_grad_norm)

  def init(self, key: jax.Array, hparams: HParams, teacher: Teacher | None = None) -> TrainState:
    actor_key, critic_key, env_key, key = jax.random.split(key, 4)
    env_state = self.env.reset(jax.random.split(env_key, self.config.num_envs))
    return TrainState(
        **init_actor_critic(self, actor_key, critic_key, hparams)._asdict(),
        env_state=env_state,
        episode_prob_sum=jnp.zeros((self.config.num_envs,)),
        key=key,
        **initial_status(hparams, self.config.episodes),
        teacher=teacher,
    )

  def acting_params(self, state: TrainState):
    return state.actor_params

  def saved_params(self, state: TrainState) -> dict[str, Any]:
    return {"actor": state.actor_params, "critic": state.critic_params}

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
    loss = actor_loss
    if self.distillation is not None:
      loss = functools.partial(student_actor_loss, setup=self.distillation, teacher=state.teacher,
                               scale=distillation_scale(self.distillation.schedule, episodes_before, cfg.episodes))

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
    carry = (state.actor_params, state.critic_params, actor_opt, critic_opt,
             (jnp.float32(0),) * (4 if self.distillation is None else 6))
    *new, sums = jax.lax.scan(epoch, carry, jax.random.split(epoch_key, cfg.update_epochs))[0]
    a_loss, c_loss, entropy, kl, *distilled = (x / (cfg.update_epochs * cfg.num_minibatches) for x in sums)

    finite = jnp.isfinite(a_loss) & jnp.isfinite(c_loss) & all_finite(*new[:2])
    applied = state.active & (episodes_before < cfg.episodes) & finite
    old = [state.actor_params, state.critic_params, state.actor_opt_state, state.critic_opt_state]
    actor_params, critic_params, actor_opt, critic_opt = keep_where(applied, new, old)
    went_bad = state.active & ~finite
    state = state.replace(
        actor_params=actor_params, critic_params=critic_params, actor_opt_state=actor_opt,
        critic_opt_state=critic_opt, key=key, update=state.update + 1,
        nonfinite_update=jnp.where(went_bad, state.update, state.nonfinite_update))
    return state, PPOMetrics(a_loss, c_loss, entropy, kl, applied, *distilled)

  # -- chunks and the whole run ----------------------------------------------------
  def run_chunk(self, state: TrainState) -> tuple[TrainState, PPOMetrics]:
    """``config.updates_per_chunk`` updates (learning rates live in the optimiser states)."""
    return jax.lax.scan(self.update, state, length=self.config.updates_per_chunk)

  def train(self, key: jax.Array, hparams: HParams, teacher: Teacher | None = None) -> tuple[TrainState, PPOMetrics]:
    """The whole run as one program: ``config.max_chunks`` chunks (leaves [C, U, ...])."""
    return whole_run(self, key, hparams, teacher)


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
  from nnrl.envs import wrap_for_training  # the env package loads MuJoCo: only when building
  config.validate()
  return VectorisedPPO(config, method, wrap_for_training(env, config.episode_length),
                       Actor(num_actions=env.action_size), Critic(), distillation)
