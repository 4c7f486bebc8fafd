"""Non-negative DQN: the paper's future work, a part-based Q-network on the batched cart-pole.

The ``dqn`` preset and the methods of family "dqn" (``nnrl.methods``). Each update takes one
epsilon-greedy step in every one of ``num_envs`` batched, auto-resetting envs
(``nnrl.envs.wrap_for_training``), writes those transitions into a replay ring buffer kept in
the state, and (once the buffer holds ``learning_starts`` transitions) takes
``gradient_steps`` Adam or SGD steps on the Huber loss of uniformly sampled minibatches
against double-DQN targets. The target network is a copy of the online one, refreshed every
``target_update_period`` updates. A time-limit end is bootstrapped from the state the step
reached (``info['last_obs']``), a failure is not.

The method's network is nnrl's :class:`~nnrl.networks.Actor` itself (4 -> 10 -> 10 -> 2,
ReLU2), and its projection (ASGA for ``dqn-asga``, CSGA for the ``dqn-csga-*`` methods, none
for ``dqn``) keeps every weight and bias non-negative after every step, whatever the inner
optimiser. Its argmax is the greedy action (``nnrl.policy``), and it is what is explained.

Why the preset's Q-network is dueling. The reward is +1 per step, so every Q-value is
positive and a non-negative network can reach it; but a network with non-negative weights
and biases and non-decreasing activations is non-decreasing in every input, so its
Q-values can only grow with each observation (all in [0, 1], 0.5 centred). The true value
of the cart-pole falls off on both sides of upright: it cannot be represented, and the
squared TD error is dominated by that misfit rather than by the small differences between
the actions. Measured: the best non-negative least-squares fit (ASGA, Adam) of a trained
unconstrained DQN's Q-values on the states it visits picks a constant action (greedy return
18.5 of 195, the teacher's 195), and plain non-negative DQN (``dueling=False``) did not
learn in any setting tried (return about 27, a random policy's 19). With ``dueling=True``
the Q-values are ``V(s) + A(s, a) - mean_a A(s, a)``: the method's non-negative network is
the advantage stream A, whose level is free as a policy's logits are, and an unconstrained
:class:`~nnrl.networks.Critic` is the value stream V, kept apart as the paper keeps PPO's
critic unconstrained. A then only has to order the actions, and a difference of two
non-decreasing functions can order them any way.

Reading the outputs. They are values, not probabilities: the greedy action is the one
with the larger output, and no softmax normalises them against each other. In the
non-negative network every hidden unit's contribution to an output is ``w * h >= 0``: each
part found in the observation can only add evidence to an action's value (its advantage,
with dueling), never subtract from it, so an action is preferred because its parts add up to
more, not because the other action's were cancelled. An explanation (``nnrl.explain``) of a
greedy decision reads "these parts made forward worth more than backward"; what the state
is worth as a whole is the value stream's, not the parts'.

``DQN`` is an agent (``nnrl.agents.base.Agent``) with pure functions of one run's
:class:`DQNState`: ``init(key, hparams)`` and ``update(state) -> (state, DQNMetrics)``, which
``run_chunk`` and ``train`` scan (``nnrl.agents.base.AgentCore``). A run that has its ``config.episodes`` or whose update went non-finite stops
changing (parameters, buffer, envs and counters are masked, not branched) and logs nothing
more, so seeds that finish at different times stay one program and a chunked run equals the
whole run bit for bit.

References:
  Mnih et al., "Human-level control through deep reinforcement learning", Nature 2015.
  Wang et al., "Dueling Network Architectures for Deep Reinforcement Learning", ICML 2016.
  van Hasselt, Guez and Silver, "Deep Reinforcement Learning with Double Q-learning", AAAI 2016.
  Kirtas et al., "Using Part-based Representations for Explainable Deep Reinforcement
  Learning", ECML PKDD 2023, Section 6 (future work).
"""

import dataclasses
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from nnrl.agents.base import AgentCore, HParams, RunStatus, apply_if_finite, initial_status, keep_where
from nnrl.agents.configs import DQNConfig
from nnrl.agents.dqn_losses import dueling_q, q_loss
from nnrl.agents.optimizers import anneal_learning_rates, init_with_rate, make_optimizer
from nnrl.agents.replay import Replay, ReplayBatch
from nnrl.episode_log import log_episodes, log_rows
from nnrl.methods import Method, init_actor
from nnrl.networks import Critic


def epsilon_at(config: DQNConfig, env_steps: jax.Array) -> jax.Array:
  """The exploration rate after ``env_steps`` steps of the run (linear decay, then flat)."""
  progress = jnp.minimum(env_steps / config.epsilon_decay_steps, 1.0)
  return jnp.float32(config.epsilon_start + (config.epsilon_end - config.epsilon_start) * progress)


@flax.struct.dataclass(kw_only=True)
class DQNState(RunStatus):
  """Everything one seed's run carries from update to update (with the fields of ``RunStatus``).

  Attributes:
    q_params, target_params: the online and target parameters of the method's network (the
      Q-network, or the advantage stream of a dueling one).
    opt_state: the online network's optax state (its learning rate inside).
    value_params, target_value_params, value_opt_state: the same for the dueling value
      stream; None without one.
    env_state: the batched, auto-resetting env state [num_envs].
    replay: the replay ring buffer.
    episode_greedy: per env, the steps of the current episode whose action was the
      greedy one [num_envs].
    key: PRNG key.

  Its ``hparams.actor_lr`` is the Q-network's rate, and the rows of its ``episode_log`` are
  (return, length, greedy share, update index). The greedy share is the fraction of the
  episode's steps whose action equals the argmax of the online Q-values at that step (whether
  exploitation chose it or a random draw coincided with it); in expectation
  ``1 - epsilon * (1 - 1 / num_actions)``. It is the DQN column of the log's ``chosen_prob`` field.
  """

  q_params: Any
  target_params: Any
  opt_state: Any
  value_params: Any
  target_value_params: Any
  value_opt_state: Any
  env_state: Any
  replay: Replay
  episode_greedy: jax.Array
  key: jax.Array


class DQNMetrics(NamedTuple):
  """What one chunk reports: leaves [U] for its U updates."""

  loss: jax.Array  # [U] mean Huber loss over the update's gradient steps
  q_mean: jax.Array  # [U] mean online Q-value of the sampled actions
  epsilon: jax.Array  # [U] the exploration rate of the update's env step
  applied: jax.Array  # [U] whether the update changed the parameters


@dataclasses.dataclass(frozen=True)
class DQN(AgentCore):
  """The pure functions of one method's DQN (see the module docstring).

  Attributes (with ``AgentCore``'s):
    config: the static settings (``DQNConfig``).
    method: how the Q-network starts and which projection keeps it non-negative.
    env: the batched, time-limited, auto-resetting training env.
    network: the method's network (an :class:`~nnrl.networks.Actor`): Q-values out, or the
      advantages of a dueling Q-network; its argmax is the greedy action either way.
    critic: the value stream of a dueling Q-network, or None.
  """

  critic: Critic | None = None

  # -- set-up ---------------------------------------------------------------
  @property
  def tx(self) -> optax.GradientTransformation:
    return make_optimizer(self.config.optimizer, self.config.max_grad_norm, self.method.projection)

  @property
  def value_tx(self) -> optax.GradientTransformation:
    return make_optimizer(self.config.optimizer, self.config.max_grad_norm)

  def q_values(self, params: tuple[Any, Any], obs: jax.Array) -> jax.Array:
    """Q-values [..., A] of ``obs`` [..., obs] under ``params`` = (network's, value stream's or None)."""
    outputs = self.network.apply({"params": params[0]}, obs)
    if self.critic is None:
      return outputs
    return dueling_q(outputs, self.critic.apply({"params": params[1]}, obs))

  def init(self, key: jax.Array, hparams: HParams) -> DQNState:
    q_key, value_key, env_key, key = jax.random.split(key, 4)
    observation_size = self.env.observation_size
    q_params = init_actor(self.method, q_key, observation_size, self.env.action_size, hparams.exponential_rate)
    value_params = value_opt_state = None
    if self.critic is not None:
      value_params = self.critic.init(value_key, jnp.zeros((observation_size,)))["params"]
      value_opt_state = init_with_rate(self.value_tx, value_params, hparams.critic_lr)
    return DQNState(
        q_params=q_params,
        target_params=q_params,
        opt_state=init_with_rate(self.tx, q_params, hparams.actor_lr),
        value_params=value_params,
        target_value_params=value_params,
        value_opt_state=value_opt_state,
        env_state=self.env.reset(jax.random.split(env_key, self.config.num_envs)),
        replay=Replay.empty(self.config.buffer_size, observation_size),
        episode_greedy=jnp.zeros((self.config.num_envs,)),
        key=key,
        **initial_status(hparams, self.config.episodes),
    )

  def acting_params(self, state: DQNState):
    return state.q_params

  def saved_params(self, state: DQNState) -> dict[str, Any]:
    saved = {"q": state.q_params, "target": state.target_params}
    if self.critic is not None:
      saved.update(value=state.value_params, target_value=state.target_value_params)
    return saved

  # -- acting -------------------------------------------------------------------
  def _env_step(self, state: DQNState, running: jax.Array, key: jax.Array) -> tuple[DQNState, jax.Array]:
    """One epsilon-greedy step of every env, stored and logged; returns (state, epsilon).

    Where ``running`` is False the envs, buffer and counters are kept as they were.
    """
    explore_key, random_key = jax.random.split(key)
    epsilon = epsilon_at(self.config, state.env_steps)
    obs = state.env_state.obs
    greedy = jnp.argmax(self.network.apply({"params": state.q_params}, obs), axis=-1).astype(jnp.int32)
    random_action = jax.random.randint(random_key, greedy.shape, 0, self.env.action_size, jnp.int32)
    explore = jax.random.uniform(explore_key, greedy.shape) < epsilon
    action = jnp.where(explore, random_action, greedy)
    next_state = self.env.step(state.env_state, action)

    ended = next_state.done
    failed = ended * (1.0 - next_state.info["truncation"])
    replay = state.replay.add(
        ReplayBatch(obs, action, self.config.reward_scale * next_state.reward, next_state.info["last_obs"], failed),
        running)
    greedy_steps = state.episode_greedy + (action == greedy)
    length = next_state.info["episode_length"]
    rows = log_rows(next_state.info["episode_return"], length, greedy_steps / jnp.maximum(length, 1.0),
                             jnp.full(ended.shape, state.update, jnp.float32))
    episode_log, episodes = log_episodes(state.episode_log, state.episodes, (ended > 0) & running, rows)
    moved = state.replace(
        env_state=next_state, episode_greedy=jnp.where(ended > 0, 0.0, greedy_steps),
        env_steps=state.env_steps + self.config.batch_size)
    # The buffer and log were written under the mask already; the small rest is selected.
    kept = keep_where(running, (moved.env_state, moved.episode_greedy, moved.env_steps),
                      (state.env_state, state.episode_greedy, state.env_steps))
    state = state.replace(env_state=kept[0], episode_greedy=kept[1], env_steps=kept[2], replay=replay,
                          episode_log=episode_log, episodes=episodes)
    return state, epsilon

  # -- one update ---------------------------------------------------------------------
  def update(self, state: DQNState, _=None) -> tuple[DQNState, DQNMetrics]:
    """One env step of every env, then ``gradient_steps`` minibatch steps (once learning starts)."""
    cfg = self.config
    key, act_key, learn_key = jax.random.split(state.key, 3)
    running = state.active & (state.episodes < cfg.episodes)
    episodes_before = state.episodes
    state, epsilon = self._env_step(state, running, act_key)

    opts = (state.opt_state, state.value_opt_state)
    if cfg.anneal_lr:
      opts = anneal_learning_rates(opts, (state.hparams.actor_lr, state.hparams.critic_lr), episodes_before, cfg.episodes)
    target = (state.target_params, state.target_value_params)

    def gradient_step(carry, step_key):
      params, opts, sums = carry
      batch = state.replay.sample(step_key, cfg.minibatch_size)
      (loss, q_mean), grads = jax.value_and_grad(q_loss, argnums=1, has_aux=True)(
          self.q_values, params, target, batch, cfg.gamma, cfg.huber_delta, cfg.double_dqn)
      # The trainer always passes params: the projection needs them.
      updates, opt = self.tx.update(grads[0], opts[0], params[0])
      new_params, new_opts = [optax.apply_updates(params[0], updates), None], [opt, None]
      if self.critic is not None:
        updates, new_opts[1] = self.value_tx.update(grads[1], opts[1], params[1])
        new_params[1] = optax.apply_updates(params[1], updates)
      # Summed step by step, not reduced afterwards: see nnrl.training.devices.
      return (tuple(new_params), tuple(new_opts), jax.tree.map(jnp.add, sums, (loss, q_mean))), None

    online = (state.q_params, state.value_params)
    carry = (online, opts, (jnp.float32(0),) * 2)
    new_online, new_opts, sums = jax.lax.scan(
        gradient_step, carry, jax.random.split(learn_key, cfg.gradient_steps))[0]
    loss, q_mean = (x / cfg.gradient_steps for x in sums)

    learning = running & (state.replay.filled >= cfg.learning_starts)
    old = (online, (state.opt_state, state.value_opt_state))
    (online, opts), applied, nonfinite_update = apply_if_finite(state, learning, loss, (new_online, new_opts), old,
                                                                new_online)
    refresh = applied & ((state.update + 1) % cfg.target_update_period == 0)
    target = keep_where(refresh, online, target)
    state = state.replace(
        q_params=online[0], value_params=online[1], target_params=target[0], target_value_params=target[1],
        opt_state=opts[0], value_opt_state=opts[1],
        key=jnp.where(running, key, state.key), update=state.update + 1, nonfinite_update=nonfinite_update)
    return state, DQNMetrics(loss, q_mean, epsilon, applied)


def make_dqn(config: DQNConfig, env, method: Method) -> DQN:
  """Builds DQN for ``method`` on ``env``.

  Args:
    config: static settings (validated here).
    env: an unbatched env (``nnrl.envs.WheeledCartPole``); the agent batches it
      (``nnrl.envs.wrap_for_training``) with ``config.episode_length`` as the time limit.
    method: one of ``nnrl.methods.METHODS`` (family "dqn").

  Returns:
    A :class:`DQN`; ``jax.jit(jax.vmap(agent.train))(keys, hparams)`` runs every seed in one
    compile.
  """
  return DQN.make(config, env, method, critic=Critic() if config.dueling else None)
