"""The agents' static settings, as plain dataclasses: what a preset holds and a run's plan checks.

One frozen dataclass per agent (``nnrl.agents.AGENTS``) and its ``validate()`` (the values are the
presets' to write, ``nnrl.settings.presets``: a field has no default of its own),
and the static settings of distillation (``nnrl.agents.distillation``). They shape the
compiled program but hold no arrays, so they import nothing heavy: the command line builds
and checks a run's settings from them (``nnrl.settings.config.make_plan``) and refuses a bad
one before JAX, flax or optax load (issue 29). The agents themselves
(``nnrl.agents.episodic_ppo``, ``vectorised_ppo``, ``dqn``) import their config from here.
"""

import dataclasses
import math
from collections.abc import Iterable
from typing import ClassVar

OPTIMIZERS = ("sgd", "adam")  # an agent's inner optimisers (nnrl.agents.optimizers.make_optimizer)
ADVANTAGES = ("gae", "mc")  # EpisodicPPOConfig.advantage
# Distillation.schedule and Distillation.states.
SCHEDULES = ("constant", "linear")
STATES = ("student", "teacher")


def added(before, **field):
  """A field added after run folders began recording the agent's settings (config.json's
  ``plan.agent_config``): ``before`` is what runs from before it trained with, which a resumed
  older run is compared with (``nnrl.runs.record``). Otherwise as ``dataclasses.field(**field)``.

  The configs' other fields have no default: their values are the presets' to write.
  """
  return dataclasses.field(metadata={"before": before}, **field)


def recorded_before(config) -> dict:
  """``{field: its before value}`` of the fields of ``config`` that older run folders lack (:func:`added`)."""
  return {f.name: f.metadata["before"] for f in dataclasses.fields(config) if "before" in f.metadata}


def check_positive(config, names: Iterable[str]) -> None:
  """ValueError naming the first of ``names`` that is not a positive integer (flag spelling)."""
  for name in names:
    value = getattr(config, name)
    if not isinstance(value, int) or value <= 0:
      raise ValueError(f"{name.replace('_', '-')} must be a positive integer, got {value}")


def check_time_limit(config) -> None:
  """ValueError unless ``config.episode_length`` is None (the env's, set when the agent is built) or positive."""
  if config.episode_length is not None:
    check_positive(config, ("episode_length",))


def with_time_limit(config, env):
  """``config`` with its ``episode_length`` set: its own, else the env's time limit (``env.episode_length``).

  The time limit is the env's to say (``nnrl.settings.envs.EnvConfig``); a config may still
  name another, as a short test run does.
  """
  if config.episode_length is not None:
    return config
  limit = getattr(env, "episode_length", None)
  if limit is None:
    raise ValueError(f"episode-length is not set, and the env ({type(env).__name__}) has no episode_length "
                     "to take it from: give the agent's config one")
  return dataclasses.replace(config, episode_length=int(limit))


def check_actor_bias(config) -> None:
  """ValueError unless ``config.actor_bias_init`` is None or a finite number >= 0.

  Non-negative: a non-negative actor (asga, csga) must start non-negative.
  """
  value = config.actor_bias_init
  if value is not None and not (math.isfinite(value) and value >= 0):
    raise ValueError(f"actor-bias-init must be a number >= 0 (every actor bias starts at it), got {value}")


def check_choice(config, names: Iterable[str], choices: Iterable[str]) -> None:
  """ValueError naming the first of ``names`` whose value is not one of ``choices``."""
  choices = tuple(choices)
  for name in names:
    if getattr(config, name) not in choices:
      raise ValueError(f"{name.replace('_', '-')} {getattr(config, name)!r} is not one of {', '.join(choices)}")


def chunks_needed(config) -> int:
  """Chunks of ``config.updates_per_chunk`` updates that hold ``config.max_updates``."""
  return math.ceil(config.max_updates / config.updates_per_chunk)


def recorded_in_order(*names: str):
  """Class decorator: the dataclass's fields listed in this order (``dataclasses.fields``, ``asdict``).

  A dataclass lists a base's fields before its own; each PPO agent's settings were recorded in
  config.json (``agent_config``) in its own order before they shared :class:`PPOConfig`, and a
  run folder keeps reading as it did. Construction is by keyword only, so the order of
  ``__init__``'s parameters does not matter.
  """
  def reorder(cls):
    if sorted(names) != sorted(f.name for f in dataclasses.fields(cls)):
      raise TypeError(f"{cls.__name__}: name each of its fields once, got {names}")
    fields = cls.__dataclass_fields__  # the fields in order, then its ClassVars
    cls.__dataclass_fields__ = {**{name: fields[name] for name in names}, **fields}
    return cls
  return reorder


@dataclasses.dataclass(frozen=True, kw_only=True)
class PPOConfig:
  """The settings both PPO agents have (``EpisodicPPOConfig``, ``VectorisedPPOConfig``), and their checks.

  Attributes:
    minibatch_size: transitions per gradient step.
    update_epochs: passes over each update's data (the paper's T_epochs).
    actor_optimizer: "sgd" (the paper) or "adam" (the Deepbots agent).
    critic_optimizer: "sgd" (the paper) or "adam" (the Deepbots agent).
    gamma: discount.
    gae_lambda: GAE lambda.
    clip_eps: PPO ratio clipping epsilon.
    max_grad_norm: global-norm gradient clipping of each network (Deepbots: 0.5); 0: none.
    entropy_coef: entropy bonus weight (the paper uses none).
    normalize_advantages: standardise each update's advantages.
    episodes: training episodes per run (the paper's T_episodes); the run ends when every
      seed has them.
    episode_length: time limit in control steps (at most this many per episode); None: the
      env's (``with_time_limit``: a run's plan sets its env's, ``nnrl.settings.envs``).
    updates_per_chunk: updates per jitted chunk: progress and checkpoint granularity.
    actor_bias_init: None (the method's own actor biases) or the constant every actor bias
      starts at (``nnrl.methods.init_actor``).
  """

  family: ClassVar[str] = "ppo"  # the methods it trains (nnrl.methods.Method.family): a PPO actor

  minibatch_size: int
  update_epochs: int
  actor_optimizer: str
  critic_optimizer: str
  gamma: float
  gae_lambda: float
  clip_eps: float
  max_grad_norm: float
  entropy_coef: float
  normalize_advantages: bool
  episodes: int
  episode_length: int | None = None  # None: not a value but the env's own (with_time_limit)
  updates_per_chunk: int
  actor_bias_init: float | None = added(before=None, default=None)  # None: not a value but the method's own

  @property
  def max_chunks(self) -> int:
    return chunks_needed(self)

  def validate(self) -> None:
    """Raises ValueError naming the first bad shared setting (an agent's ``validate`` then checks its own)."""
    check_positive(self, ("minibatch_size", "update_epochs", "episodes", "updates_per_chunk"))
    check_time_limit(self)
    check_choice(self, ("actor_optimizer", "critic_optimizer"), OPTIMIZERS)
    check_actor_bias(self)
    if not 0 < self.gamma <= 1 or not 0 <= self.gae_lambda <= 1:
      raise ValueError(f"gamma must be in (0, 1] and gae-lambda in [0, 1], got {self.gamma}, {self.gae_lambda}")
    if self.clip_eps <= 0:
      raise ValueError(f"clip-eps must be > 0, got {self.clip_eps}")
    if not self.max_grad_norm >= 0:
      raise ValueError(f"max-grad-norm must be >= 0 (0: no clipping), got {self.max_grad_norm}")
    if not self.entropy_coef >= 0:
      raise ValueError(f"entropy-coef must be >= 0 (0: no entropy bonus), got {self.entropy_coef}")


@recorded_in_order("minibatch_size", "update_epochs", "actor_optimizer", "critic_optimizer", "gamma", "gae_lambda",
                   "clip_eps", "max_grad_norm", "entropy_coef", "normalize_advantages", "episodes", "episode_length",
                   "updates_per_chunk", "advantage", "actor_bias_init")
@dataclasses.dataclass(frozen=True, kw_only=True)
class EpisodicPPOConfig(PPOConfig):
  """Static settings of Algorithm 1 (baked into the compiled program); the shared ones are :class:`PPOConfig`'s.

  Attributes:
    minibatch_size: as :class:`PPOConfig`; the last minibatch of a pass holds the remainder.
    update_epochs: passes over each episode.
    normalize_advantages: standardise each episode's advantages.
    updates_per_chunk: episodes (one update each) per jitted chunk.
    advantage: "gae" (the paper's Algorithm 1, line 8: GAE with ``gae_lambda``) or "mc" (the
      Deepbots agent: the episode's discounted return G_t minus the critic's value, recomputed
      with the critic of each minibatch step, and G_t the critic's target; no bootstrap).
  """

  advantage: str = added(before="gae")

  @property
  def max_minibatches(self) -> int:
    """Minibatches of the longest episode's pass."""
    return math.ceil(self.episode_length / self.minibatch_size)

  @property
  def max_updates(self) -> int:
    return self.episodes

  def validate(self) -> None:
    """Raises ValueError naming the first bad setting."""
    super().validate()
    if self.episode_length is not None and self.minibatch_size > self.episode_length:
      raise ValueError(f"minibatch-size {self.minibatch_size} is larger than an episode can be "
                       f"(at most {self.episode_length} steps)")
    check_choice(self, ("advantage",), ADVANTAGES)
    if self.advantage == "mc" and self.normalize_advantages:
      raise ValueError("advantage 'mc' is G_t - V(s_t) as it is (the Deepbots agent's): it is not normalised")


@recorded_in_order("num_envs", "rollout_length", "minibatch_size", "update_epochs", "actor_optimizer",
                   "critic_optimizer", "gamma", "gae_lambda", "clip_eps", "max_grad_norm", "entropy_coef",
                   "normalize_advantages", "anneal_lr", "episodes", "episode_length", "updates_per_chunk",
                   "actor_bias_init")
@dataclasses.dataclass(frozen=True, kw_only=True)
class VectorisedPPOConfig(PPOConfig):
  """Static settings of vectorised PPO (baked into the compiled program); the shared ones are :class:`PPOConfig`'s.

  Attributes:
    num_envs: parallel environments per seed.
    rollout_length: control steps per environment between two updates.
    normalize_advantages: standardise advantages over each rollout.
    anneal_lr: decay both learning rates linearly to 0 over the run's episodes
      (as CleanRL's PPO does over its steps); a fixed rate otherwise.
  """

  num_envs: int
  rollout_length: int
  anneal_lr: bool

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

  def validate(self) -> None:
    """Raises ValueError naming the first bad setting."""
    super().validate()
    check_positive(self, ("num_envs", "rollout_length"))
    if self.batch_size % self.minibatch_size:
      raise ValueError(
          f"minibatch-size {self.minibatch_size} does not divide the batch "
          f"num-envs x rollout-length = {self.batch_size}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class DQNConfig:
  """Static settings of DQN (baked into the compiled program).

  Its values are the presets' to write (``nnrl.settings.presets``, the ``dqn`` preset, each choice
  with its reason): a field has no default of its own.

  Attributes:
    num_envs: parallel environments per seed; each update takes one step in each.
    episodes: training episodes per seed; the run ends when every seed has them.
    episode_length: time limit (truncation) in control steps; None: the env's (``with_time_limit``).
    updates_per_chunk: updates per jitted chunk (progress and checkpoint granularity).
    buffer_size: transitions the replay ring buffer holds; the oldest are overwritten.
    minibatch_size: transitions per gradient step, drawn uniformly (with replacement) from
      the filled part of the buffer.
    learning_starts: transitions the buffer must hold before the first gradient step.
    gradient_steps: gradient steps per update (per ``num_envs`` env steps).
    target_update_period: updates between two copies of the online parameters into the
      target network.
    gamma: discount.
    reward_scale: factor on the env's reward (+1 per step) in the TD targets, so that the
      Q-values come out in a range the ReLU2 network reaches easily (the logged returns are
      the env's own).
    epsilon_start, epsilon_end: exploration rate at the start and after the decay.
    epsilon_decay_steps: env steps of the run (all its envs together) over which epsilon
      falls linearly from ``epsilon_start`` to ``epsilon_end``.
    huber_delta: where the Huber loss turns from quadratic to linear in the TD error.
    optimizer: "sgd" or "adam" (the inner optimiser; the projection stays last).
    max_grad_norm: global-norm gradient clipping.
    double_dqn: the target's action is the online network's argmax, valued by the target
      network (double DQN); the target network's own max otherwise.
    anneal_lr: decay the learning rates linearly to 0 over the run's episodes; fixed otherwise.
    dueling: Q-values ``V(s) + A(s, a) - mean_a A(s, a)`` (``nnrl.agents.dqn_losses.dueling_q``), with the
      method's (non-negative) network as the advantage stream A and an unconstrained
      :class:`~nnrl.networks.Critic` as the value stream V, trained at ``hparams.critic_lr``;
      the method's network alone gives the Q-values otherwise (plain DQN, which a
      non-negative network cannot learn here: see ``nnrl.agents.dqn``'s docstring).
  """

  family: ClassVar[str] = "dqn"  # the methods it trains (nnrl.methods.Method.family): a DQN's Q-network

  num_envs: int
  episodes: int
  episode_length: int | None = None
  updates_per_chunk: int
  buffer_size: int
  minibatch_size: int
  learning_starts: int
  gradient_steps: int
  target_update_period: int
  gamma: float
  reward_scale: float
  epsilon_start: float
  epsilon_end: float
  epsilon_decay_steps: int
  huber_delta: float
  optimizer: str
  max_grad_norm: float
  double_dqn: bool
  anneal_lr: bool
  dueling: bool

  @property
  def batch_size(self) -> int:
    """Env steps per update."""
    return self.num_envs

  @property
  def max_updates(self) -> int:
    """Updates that certainly complete ``episodes``.

    Every env ends an episode at least every ``episode_length`` steps, so after
    ``k * episode_length`` updates each has at least ``k``: ``k = ceil(episodes / num_envs)``.
    """
    return math.ceil(self.episodes / self.num_envs) * self.episode_length

  @property
  def max_chunks(self) -> int:
    return chunks_needed(self)

  def validate(self) -> None:
    """Raises ValueError naming the first bad setting, in command-line spelling."""
    flag = lambda name: name.replace("_", "-")
    check_positive(self, ("num_envs", "episodes", "updates_per_chunk", "buffer_size",
                          "minibatch_size", "gradient_steps", "target_update_period", "epsilon_decay_steps"))
    check_time_limit(self)
    if not isinstance(self.learning_starts, int) or self.learning_starts < 0:
      raise ValueError(f"learning-starts must be a non-negative integer, got {self.learning_starts}")
    if self.buffer_size < self.minibatch_size:
      raise ValueError(f"buffer-size {self.buffer_size} is smaller than a minibatch ({self.minibatch_size})")
    if self.buffer_size < self.num_envs:
      # One update writes num_envs slots at once; fewer slots would collide.
      raise ValueError(f"buffer-size {self.buffer_size} is smaller than one update's transitions "
                       f"(num-envs {self.num_envs})")
    if self.learning_starts > self.buffer_size:
      raise ValueError(f"learning-starts {self.learning_starts} exceeds buffer-size {self.buffer_size}: "
                       "learning would never start")
    for name in ("epsilon_start", "epsilon_end"):
      if not 0 <= getattr(self, name) <= 1:
        raise ValueError(f"{flag(name)} must be in [0, 1], got {getattr(self, name)}")
    if not 0 < self.gamma <= 1:
      raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
    check_choice(self, ("optimizer",), OPTIMIZERS)
    for name in ("huber_delta", "reward_scale"):
      if not getattr(self, name) > 0:
        raise ValueError(f"{flag(name)} must be > 0, got {getattr(self, name)}")
    if not self.max_grad_norm >= 0:
      raise ValueError(f"{flag('max_grad_norm')} must be >= 0 (0: no clipping), got {self.max_grad_norm}")


@dataclasses.dataclass(frozen=True)
class Distillation:
  """The static settings of distillation (they shape the compiled program).

  Attributes:
    layer: the hidden layer PKT matches (``nnrl.architecture.HIDDEN_LAYERS``: its ReLU2 response).
    schedule: "constant" weights, or "linear": both weights fall linearly to 0 over the run's
      episodes, so the student ends on its own PPO objective.
    pure: train the actor by distillation alone (no PPO surrogate); the critic still learns.
    states: whose episodes give the states: "student" (its own rollouts; PPO needs them) or,
      with ``pure``, "teacher" (the teacher acts; the episode log is then the teacher's).
  """

  layer: str = "hidden_1"
  schedule: str = "constant"
  pure: bool = False
  states: str = "student"


# Each agent's name (the command line's, config.json's) and the class of its settings.
CONFIGS = {"episodic-ppo": EpisodicPPOConfig, "vectorised-ppo": VectorisedPPOConfig, "dqn": DQNConfig}


def agent_name(config) -> str:
  """The name in ``CONFIGS`` (and ``nnrl.agents.AGENTS``) of the agent that ``config`` configures."""
  for name, config_class in CONFIGS.items():
    if isinstance(config, config_class):
      return name
  raise TypeError(f"{type(config).__name__} is not the configuration of an nnrl agent")
