"""Non-negative PPO as one jitted program of ``lax.scan``s.

``make_train(config, env, method)`` returns a :class:`Trainer` whose pieces are
pure functions of a per-seed :class:`TrainState`:

- ``init(key, hparams) -> TrainState``
- ``run_chunk(state, hparams) -> (state, ChunkMetrics)``: ``config.updates_per_chunk``
  PPO updates (rollout, GAE, epochs of shuffled minibatches) in one ``lax.scan``;
- ``train(key, hparams) -> (state, ChunkMetrics)``: the whole run (every chunk).

Seeds (and swept hyperparameters) are a leading axis added with ``jax.vmap``;
``nnrl.train`` jits the vmapped ``run_chunk`` once per method and reports
progress, writes logs and checkpoints between chunks, never inside them.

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
import math
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from nnrl.methods import Method, init_actor
from nnrl.networks import Actor, Critic

OPTIMIZERS = ("sgd", "adam")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """Static PPO settings (baked into the compiled program).

  Attributes:
    num_envs: parallel environments per seed.
    rollout_length: control steps per environment between two updates.
    minibatch_size: transitions per gradient step.
    update_epochs: passes over each rollout.
    actor_optimizer: "sgd" (the paper) or "adam".
    critic_optimizer: "sgd" (the paper) or "adam" (the Deepbots agent).
    gamma: discount.
    gae_lambda: GAE lambda.
    clip_eps: PPO ratio clipping epsilon.
    max_grad_norm: global-norm gradient clipping of each network (Deepbots: 0.5).
    entropy_coef: entropy bonus weight (the paper uses none).
    normalize_advantages: standardise advantages over each rollout.
    anneal_lr: decay both learning rates linearly to 0 over the run's episodes
      (as CleanRL's PPO does over its steps); a fixed rate otherwise.
    episodes: training episodes per seed; the run ends when every seed has them.
    episode_length: time limit (truncation) in control steps.
    updates_per_chunk: PPO updates per jitted chunk (progress granularity).
  """

  num_envs: int = 64
  rollout_length: int = 32
  minibatch_size: int = 8
  update_epochs: int = 5
  actor_optimizer: str = "sgd"
  critic_optimizer: str = "sgd"
  gamma: float = 0.99
  gae_lambda: float = 0.95
  clip_eps: float = 0.2
  max_grad_norm: float = 0.5
  entropy_coef: float = 0.0
  normalize_advantages: bool = True
  anneal_lr: bool = False
  episodes: int = 10_000
  episode_length: int = 195
  updates_per_chunk: int = 10

  @property
  def batch_size(self) -> int:
    return self.num_envs * self.rollout_length

  @property
  def num_minibatches(self) -> int:
    return self.batch_size // self.minibatch_size

  @property
  def max_updates(self) -> int:
    """Updates that certainly complete ``episodes`` (every episode at the limit)."""
    return math.ceil(self.episodes * self.episode_length / self.batch_size) + 1

  @property
  def max_chunks(self) -> int:
    return math.ceil(self.max_updates / self.updates_per_chunk)

  def validate(self) -> None:
    """Raises ValueError naming the first bad setting."""
    for name in ("num_envs", "rollout_length", "minibatch_size", "update_epochs", "episodes",
                 "episode_length", "updates_per_chunk"):
      if getattr(self, name) <= 0:
        raise ValueError(f"{name.replace('_', '-')} must be a positive integer, got {getattr(self, name)}")
    if self.batch_size % self.minibatch_size:
      raise ValueError(
          f"minibatch-size {self.minibatch_size} does not divide the batch "
          f"num-envs x rollout-length = {self.batch_size}")
    for name in ("actor_optimizer", "critic_optimizer"):
      if getattr(self, name) not in OPTIMIZERS:
        raise ValueError(f"{name.replace('_', '-')} {getattr(self, name)!r} is not one of {', '.join(OPTIMIZERS)}")
    if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
      raise ValueError(f"gamma must be in (0, 1] and gae-lambda in [0, 1], got {self.gamma}, {self.gae_lambda}")
    if self.clip_eps <= 0 or self.max_grad_norm <= 0:
      raise ValueError(f"clip-eps and max-grad-norm must be > 0, got {self.clip_eps}, {self.max_grad_norm}")


class HParams(NamedTuple):
  """Traced hyperparameters: a sweep vmaps over them without recompiling."""

  actor_lr: jax.Array
  critic_lr: jax.Array
  exponential_rate: jax.Array

  @classmethod
  def create(cls, actor_lr: float, critic_lr: float, exponential_rate: float = 100.0) -> "HParams":
    return cls(jnp.float32(actor_lr), jnp.float32(critic_lr), jnp.float32(exponential_rate))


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

  @property
  def active(self) -> jax.Array:
    return self.nonfinite_update < 0


class Transition(NamedTuple):
  """One control step of every env, as the update needs it ([num_envs] leaves)."""

  obs: jax.Array  # [B, obs]
  action: jax.Array  # [B]
  log_prob: jax.Array  # [B]
  reward: jax.Array  # [B]
  terminated: jax.Array  # [B] 1 where the episode ended by failure (no bootstrap)
  episode_end: jax.Array  # [B] 1 where the episode ended at all (time limit too)
  next_obs: jax.Array  # [B, obs] the state reached, before auto-reset


EPISODE_FIELDS = ("return", "length", "chosen_prob", "update")


class EpisodeLog(NamedTuple):
  """Per step and env: did an episode end here, and its statistics ([T, B])."""

  ended: jax.Array
  episode_return: jax.Array
  episode_length: jax.Array
  chosen_prob: jax.Array  # mean probability of the chosen action over the episode


class ChunkMetrics(NamedTuple):
  """What one chunk reports: leaves [U] for its U updates."""

  actor_loss: jax.Array  # [U]
  critic_loss: jax.Array  # [U]
  entropy: jax.Array  # [U]
  approx_kl: jax.Array  # [U]
  applied: jax.Array  # [U] whether the update changed the parameters


def clip_by_global_norm(max_norm: float) -> optax.GradientTransformation:
  """``optax.clip_by_global_norm`` with one multiplication per element.

  Deliberately not optax's own, which computes ``(t / norm) * max_norm``: XLA's
  algebraic simplifier rewrites that pair of roundings differently in a
  sharded and in a single-device program, so a run trained on two devices
  would drift from the same run on one (nnrl.devices). Here each element is
  ``t * scale`` with one scale per run, which leaves nothing to reorder. Clips
  when the norm is at least ``max_norm``, as optax does.
  """
  def update_fn(updates, state, params=None):
    del params
    norm = optax.global_norm(updates)
    clip = norm >= max_norm
    scale = jnp.where(clip, max_norm / jnp.where(clip, norm, 1.0), 1.0)  # inner where: no 0/0
    return jax.tree.map(lambda t: t * scale.astype(t.dtype), updates), state

  return optax.GradientTransformation(optax.init_empty_state, update_fn)


def _optimizer(name: str, max_grad_norm: float, projection=None) -> optax.GradientTransformation:
  inner = {"sgd": optax.sgd, "adam": optax.adam}[name]
  # inject_hyperparams keeps the learning rate in the optimiser state as an
  # array, so it can be traced and vmapped by a sweep.
  chain = [clip_by_global_norm(max_grad_norm), optax.inject_hyperparams(inner)(learning_rate=0.0)]
  if projection is not None:
    chain.append(projection())
  return optax.chain(*chain)


def _set_learning_rate(opt_state, lr: jax.Array):
  """Writes ``lr`` into the inject_hyperparams state (element 1 of the chain)."""
  inner = opt_state[1]
  hyperparams = dict(inner.hyperparams, learning_rate=lr)
  return (opt_state[0], inner._replace(hyperparams=hyperparams), *opt_state[2:])


def shuffle_indices(key: jax.Array, n: int) -> jax.Array:
  """A random permutation of ``range(n)`` [n] int32, from one single-operand sort.

  Deliberately not ``jax.random.permutation``: XLA on CPU runs that as two
  key-value sorts, which cost more than a whole epoch of minibatch steps here
  (bench/vs_brax.py measured 0.93 ms of a 12.7 ms update). The index goes in
  the low bits of random uint32 words and the words are sorted; words whose high
  bits tie (about one pair per 2048 items) keep index order, a negligible bias.
  """
  shift = max(1, (n - 1).bit_length())
  words = jax.random.bits(key, (n,), jnp.uint32) >> shift << shift
  return (jax.lax.sort(words | jnp.arange(n, dtype=jnp.uint32)) & ((1 << shift) - 1)).astype(jnp.int32)


def gae(values: jax.Array, next_values: jax.Array, rewards: jax.Array, terminated: jax.Array,
        episode_end: jax.Array, gamma: float, lam: float) -> tuple[jax.Array, jax.Array]:
  """Generalised advantage estimation over a rollout ([T, B] arrays).

  A time-limit end is bootstrapped from the value of the state it reached
  (``next_values``); a failure is not. Advantages never flow across the end of
  an episode.

  Returns:
    (advantages [T, B], returns [T, B]) with returns = advantages + values.
  """
  deltas = rewards + gamma * (1.0 - terminated) * next_values - values

  def backward(advantage, step):
    delta, end = step
    advantage = delta + gamma * lam * (1.0 - end) * advantage
    return advantage, advantage

  _, advantages = jax.lax.scan(backward, jnp.zeros_like(deltas[0]), (deltas, episode_end), reverse=True)
  return advantages, advantages + values


@dataclasses.dataclass(frozen=True)
class Trainer:
  """The pure functions of one method's training (see the module docstring)."""

  config: PPOConfig
  method: Method
  env: Any  # the batched training env (nnrl.envs.wrap_for_training)
  actor: Actor
  critic: Critic

  # -- set-up ---------------------------------------------------------------
  @property
  def actor_tx(self) -> optax.GradientTransformation:
    return _optimizer(self.config.actor_optimizer, self.config.max_grad_norm, self.method.projection)

  @property
  def critic_tx(self) -> optax.GradientTransformation:
    return _optimizer(self.config.critic_optimizer, self.config.max_grad_norm)

  def init(self, key: jax.Array, hparams: HParams) -> TrainState:
    actor_key, critic_key, env_key, key = jax.random.split(key, 4)
    observation_size = self.env.observation_size
    actor_params = init_actor(self.method, actor_key, observation_size, self.env.action_size,
                              hparams.exponential_rate)
    critic_params = self.critic.init(critic_key, jnp.zeros((observation_size,)))["params"]
    env_state = self.env.reset(jax.random.split(env_key, self.config.num_envs))
    return TrainState(
        actor_params=actor_params,
        critic_params=critic_params,
        # asarray(float32) drops a weak type, so the chunk's output state has
        # exactly the input's types and a jitted chunk never retraces.
        actor_opt_state=_set_learning_rate(self.actor_tx.init(actor_params), jnp.asarray(hparams.actor_lr, jnp.float32)),
        critic_opt_state=_set_learning_rate(self.critic_tx.init(critic_params),
                                            jnp.asarray(hparams.critic_lr, jnp.float32)),
        env_state=env_state,
        episode_prob_sum=jnp.zeros((self.config.num_envs,)),
        key=key,
        update=jnp.int32(0),
        episodes=jnp.int32(0),
        env_steps=jnp.int32(0),
        nonfinite_update=jnp.int32(-1),
        hparams=HParams(*(jnp.asarray(h, jnp.float32) for h in hparams)),
        episode_log=jnp.zeros((self.config.episodes, len(EPISODE_FIELDS)), jnp.float32),
    )

  # -- rollout ----------------------------------------------------------------
  def _rollout(self, state: TrainState) -> tuple[TrainState, Transition]:
    def env_step(carry, _):
      env_state, prob_sum, key = carry
      key, action_key = jax.random.split(key)
      obs = env_state.obs
      logits = self.actor.apply({"params": state.actor_params}, obs)
      action = jax.random.categorical(action_key, logits)
      log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=-1)[:, 0]
      next_state = self.env.step(env_state, action)
      ended = next_state.done
      truncated = next_state.info["truncation"]
      prob_sum = prob_sum + jnp.exp(log_prob)
      length = next_state.info["episode_length"]
      log = EpisodeLog(ended, next_state.info["episode_return"], length, prob_sum / jnp.maximum(length, 1.0))
      transition = Transition(obs, action, log_prob, next_state.reward, ended * (1.0 - truncated), ended,
                              next_state.info["last_obs"])
      prob_sum = jnp.where(ended > 0, 0.0, prob_sum)
      return (next_state, prob_sum, key), (transition, log)

    (env_state, prob_sum, key), (transitions, log) = jax.lax.scan(
        env_step, (state.env_state, state.episode_prob_sum, state.key), length=self.config.rollout_length)
    ended = log.ended.reshape(-1) > 0  # in (step, env) order: the order episodes ended
    rows = jnp.stack([log.episode_return.reshape(-1), log.episode_length.reshape(-1),
                      log.chosen_prob.reshape(-1), jnp.full(ended.shape, state.update, jnp.float32)], axis=-1)
    # Row i of the log is the i-th episode; those past the log's end are dropped.
    index = jnp.where(ended, state.episodes + jnp.cumsum(ended) - 1, self.config.episodes)
    state = state.replace(
        env_state=env_state, episode_prob_sum=prob_sum, key=key,
        episodes=state.episodes + jnp.sum(ended).astype(jnp.int32),
        env_steps=state.env_steps + self.config.batch_size,
        episode_log=state.episode_log.at[index].set(rows, mode="drop"))
    return state, transitions

  # -- losses -------------------------------------------------------------------
  def _actor_loss(self, actor_params, batch):
    obs, action, old_log_prob, advantage = batch
    log_probs = jax.nn.log_softmax(self.actor.apply({"params": actor_params}, obs))
    log_prob = jnp.take_along_axis(log_probs, action[:, None], axis=-1)[:, 0]
    ratio = jnp.exp(log_prob - old_log_prob)
    eps = self.config.clip_eps
    # Standard PPO; the paper's printed min(r_clip A, r_clip A) is a typo.
    surrogate = jnp.minimum(ratio * advantage, jnp.clip(ratio, 1.0 - eps, 1.0 + eps) * advantage)
    entropy = -jnp.sum(jnp.exp(log_probs) * log_probs, axis=-1).mean()
    approx_kl = jnp.mean((ratio - 1.0) - (log_prob - old_log_prob))
    return -surrogate.mean() - self.config.entropy_coef * entropy, (entropy, approx_kl)

  def _critic_loss(self, critic_params, batch):
    obs, returns = batch
    return jnp.mean((self.critic.apply({"params": critic_params}, obs) - returns) ** 2)

  # -- one update ------------------------------------------------------------------
  def update(self, state: TrainState, _=None) -> tuple[TrainState, ChunkMetrics]:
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

    def minibatch_step(carry, batch):
      actor_params, critic_params, actor_opt, critic_opt, sums = carry
      obs, action, log_prob, advantage, ret = batch
      (actor_loss, (entropy, kl)), actor_grads = jax.value_and_grad(self._actor_loss, has_aux=True)(
          actor_params, (obs, action, log_prob, advantage))
      critic_loss, critic_grads = jax.value_and_grad(self._critic_loss)(critic_params, (obs, ret))
      # The trainer always passes params: the projections need them.
      actor_updates, actor_opt = self.actor_tx.update(actor_grads, actor_opt, actor_params)
      critic_updates, critic_opt = self.critic_tx.update(critic_grads, critic_opt, critic_params)
      # The metrics are summed here, one addition per step, rather than averaged
      # afterwards by a reduce: XLA:CPU orders a reduce's additions by the shape
      # of the whole vmapped batch, so a run's metrics would depend on the runs
      # beside it (see nnrl.devices).
      sums = jax.tree.map(jnp.add, sums, (actor_loss, critic_loss, entropy, kl))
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
      remaining = jnp.clip(1.0 - episodes_before / cfg.episodes, 0.0, 1.0)
      actor_opt = _set_learning_rate(actor_opt, state.hparams.actor_lr * remaining)
      critic_opt = _set_learning_rate(critic_opt, state.hparams.critic_lr * remaining)
    carry = (state.actor_params, state.critic_params, actor_opt, critic_opt, (jnp.float32(0),) * 4)
    *new, sums = jax.lax.scan(epoch, carry, jax.random.split(epoch_key, cfg.update_epochs))[0]
    actor_loss, critic_loss, entropy, kl = (x / (cfg.update_epochs * cfg.num_minibatches) for x in sums)

    finite = jnp.isfinite(actor_loss) & jnp.isfinite(critic_loss) & jnp.all(
        jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(new[:2])]))
    # Masked rather than branched: under vmap a cond would run both sides anyway.
    applied = state.active & (episodes_before < cfg.episodes) & finite
    keep = lambda new_leaf, old_leaf: jnp.where(applied, new_leaf, old_leaf)
    old = [state.actor_params, state.critic_params, state.actor_opt_state, state.critic_opt_state]
    actor_params, critic_params, actor_opt, critic_opt = jax.tree.map(keep, new, old)
    went_bad = state.active & ~finite
    state = state.replace(
        actor_params=actor_params, critic_params=critic_params, actor_opt_state=actor_opt,
        critic_opt_state=critic_opt, key=key, update=state.update + 1,
        nonfinite_update=jnp.where(went_bad, state.update, state.nonfinite_update))
    return state, ChunkMetrics(actor_loss, critic_loss, entropy, kl, applied)

  # -- chunks and the whole run ----------------------------------------------------
  def run_chunk(self, state: TrainState) -> tuple[TrainState, ChunkMetrics]:
    """``config.updates_per_chunk`` updates (learning rates live in the optimiser states)."""
    return jax.lax.scan(self.update, state, length=self.config.updates_per_chunk)

  def train(self, key: jax.Array, hparams: HParams) -> tuple[TrainState, ChunkMetrics]:
    """The whole run as one program: ``config.max_chunks`` chunks (leaves [C, U, ...])."""
    state = self.init(key, hparams)
    return jax.lax.scan(lambda s, _: self.run_chunk(s), state, length=self.config.max_chunks)


def make_train(config: PPOConfig, env, method: Method) -> Trainer:
  """Builds the trainer of ``method`` on the batched training ``env``.

  Args:
    config: static PPO settings (validated here).
    env: a batched, auto-resetting env from ``nnrl.envs.wrap_for_training`` with
      ``config.episode_length`` as its time limit.
    method: one of ``nnrl.methods.METHODS``.

  Returns:
    A :class:`Trainer`; ``jax.jit(jax.vmap(trainer.train))(keys, hparams)`` runs
    every seed in one compile.
  """
  config.validate()
  return Trainer(config, method, env, Actor(num_actions=env.action_size), Critic())
