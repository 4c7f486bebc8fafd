"""What a training run is asked to do, checked: the settings, the resolved plan, bad input.

``TrainConfig`` is every setting of ``python -m nnrl.train`` (the command line is generated
from it); :func:`make_plan` validates one and resolves its preset into a :class:`Plan`,
raising :class:`UsageError` (one line, naming the bad value and what is allowed) for any
input the run cannot take. Everything here is checked before anything is written; which
folder a run may take is ``nnrl.training.output``'s to say, and the checks that need the
physics or the machine's memory are made when the runner is built (``nnrl.training.runner``,
``nnrl.training.memory``).

It imports nothing heavy: the methods, the presets and the agents' settings it checks against
are plain data (``nnrl.methods``, ``nnrl.settings.presets``, ``nnrl.agents.configs``), so a bad
command line is refused before JAX, optax, flax or MuJoCo load (issue 29;
tests/test_light_imports.py).

This module is the one home of ``UsageError``: the command line, the runner and the run
folder all raise and catch this class, so ``python -m nnrl.train`` (which loads the
command-line module twice, as ``__main__`` and as ``nnrl.train``) never misses one.
"""

import dataclasses
import json
import math
import os
import typing
from typing import Any, Literal

from nnrl.agents.configs import ADVANTAGES, OPTIMIZERS, SCHEDULES, STATES, Distillation
from nnrl.architecture import HIDDEN_LAYERS
from nnrl.methods import METHODS
from nnrl.settings.envs import DEFAULT_ENV, ENV_SETTINGS, ENVS, WHEELED_CARTPOLE, EnvConfig
from nnrl.settings.presets import PRESETS

DEFAULT_METHODS = ("asga", "csga-kaiming", "csga-xavier")
# The shipped cart-pole's choices, which the command line lists (nnrl.settings.envs).
OBSERVATION_RANGE_CHOICES = WHEELED_CARTPOLE.choices["observation_range"]
ENV_MODELS = WHEELED_CARTPOLE.choices["model"]
# The command line's flag for each env setting (nnrl.settings.envs.ENV_SETTINGS).
ENV_FLAGS = {"model": "env_model", "xml_path": "mjcf", "reset_noise": "reset_noise",
             "observation_range": "observation_range"}
INT32_MAX = 2**31 - 1
TEACHER_SEEDS = ("best", "same")
CHECKS = ("positive", "finite")
# The help's groups (nnrl.train.HELP_GROUPS describes each); a setting in none is a common one.
GROUPS = ("PPO", "DQN", "distillation", "devices and processes", "outputs")
_RECORDED_FROM_THE_FIRST = object()  # ``Declared.before`` of a setting every config.json records


class UsageError(ValueError):
  """Bad user input: reported as one line and exit code 2, before anything is written."""


@dataclasses.dataclass(frozen=True)
class Declared:
  """What a setting of :class:`TrainConfig` declares beside its type, default and help text.

  A setting is declared once, as a field of TrainConfig: its type and default, its help (the
  docstring under it) and this. The command line, make_plan's checks, config.json's schema, the
  resume comparison and a study spec's validation are derived from the fields (issue 29).

  Attributes:
    agent: it overrides the agent config's setting of the same name (the preset's value); a
      preset whose agent has no such setting refuses it.
    check: what make_plan asks of a number: "positive" (finite and > 0) or "finite" (its range
      is then the agent's or the env's to check, in their words).
    limit: the most it may be (the int32 counters of the training state; finite loops).
    before: the value that run folders written before the setting existed trained with: their
      config.json lacks it and is read with it. Unset for a setting recorded from the first.
    invocation: it belongs to one invocation, not to the run: ``--resume`` takes it from its own
      command line, and a config.json may lack it.
    group: the help group it is listed in (:data:`GROUPS`); None: the common settings.
  """

  agent: bool = False
  check: str | None = None
  limit: int | None = None
  before: Any = _RECORDED_FROM_THE_FIRST
  invocation: bool = False
  group: str | None = None

  @property
  def added(self) -> bool:
    return self.before is not _RECORDED_FROM_THE_FIRST


def setting(default, **declared) -> Any:
  """A TrainConfig field with its default and its :class:`Declared` properties (``nnrl`` in its metadata)."""
  info = Declared(**declared)
  if info.check not in (None, *CHECKS) or info.group not in (None, *GROUPS):
    raise ValueError(f"bad declaration {info}: check is one of {CHECKS}, group one of {GROUPS}")
  return dataclasses.field(default=default, metadata={"nnrl": info})


def declared(field: dataclasses.Field) -> Declared:
  """A TrainConfig field's declaration (a field declared without one declares nothing more)."""
  return field.metadata.get("nnrl", Declared())


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """Train non-negative agents on the MJX wheeled cart-pole (Kirtas et al. 2023)."""

  methods: tuple[Literal[tuple(METHODS)], ...] = DEFAULT_METHODS
  """Methods to train, in order: asga, csga-kaiming, csga-xavier, unconstrained (PPO presets);
  dqn-asga, dqn-csga-kaiming, dqn-csga-xavier, dqn (the dqn preset)."""
  preset: Literal[tuple(PRESETS)] = "paper"
  """Training recipe: paper (Algorithm 1, the default), deepbots (the Deepbots agent's code that
  the paper ran on), vectorised (fast stand-in), tuned (every method balances), dqn (the
  non-negative DQN)."""
  seeds: int = setting(5, check="positive", limit=100_000)
  """Independent runs per method (vmapped: one compile for all); seeds are first-seed..first-seed+N-1."""
  first_seed: int = setting(0, before=0)
  """The first run's seed: the runs are seeds K..K+N-1, seed k trained from PRNGKey(k), so seed 40 of a
  run started at 32 is seed 40 of a run started at 0 (fresh seeds for a confirmatory run)."""
  episodes: int | None = setting(None, agent=True, check="positive", limit=10_000_000)
  """Training episodes per seed (default: the preset's: 10^4, or 3000 for dqn)."""
  out: str | None = setting(None, invocation=True, group="outputs")
  """Run folder (default: runs/<preset>)."""
  resume: str | None = setting(None, invocation=True, group="outputs")
  """Continue the run in this folder from its last checkpoint (its config.json wins)."""
  overwrite: bool = setting(False, group="outputs")
  """Replace an earlier nnrl run in the output folder (never a folder nnrl did not write)."""
  checkpoint_every: int = setting(10, check="positive", limit=INT32_MAX, group="outputs")
  """Save the full training state every this many chunks (and always at the end)."""
  eval_episodes: int = setting(100, check="positive", limit=1_000_000)
  """Greedy evaluation episodes per seed, from random starts."""
  env: str = setting(DEFAULT_ENV, before=DEFAULT_ENV)
  """The environment: wheeled-cartpole (the Deepbots cart-pole the paper trained on, in MJX), or
  one registered with nnrl.settings.envs.register_env."""
  env_model: Literal[ENV_MODELS] = "rolling"
  """Cart-pole physics: rolling (contact-free wheels, fast) or contact (wheel-floor friction)."""
  mjcf: str | None = None
  """An MJCF file to use instead of the shipped model."""
  reset_noise: float | None = setting(None, check="finite")
  """Half-width of the uniform start-state perturbation (m, m/s, rad, rad/s), for training and
  evaluation; 0: every episode starts at the upright rest state (Deepbots). Default: the
  preset's, else the env's (0.05; deepbots 0)."""
  observation_range: Literal[OBSERVATION_RANGE_CHOICES] | None = setting(None, before=None)
  """What the observations are mapped to: unit ([0, 1], clipped: the paper) or symmetric
  ([-1, 1], the cart position not clipped: the Deepbots supervisor). Default: the preset's, else
  the env's (unit; deepbots symmetric)."""
  num_envs: int | None = setting(None, agent=True, check="positive", limit=1_000_000)
  """Override the preset (vectorised agents): parallel environments per seed."""
  rollout_length: int | None = setting(None, agent=True, check="positive", limit=1_000_000, group="PPO")
  """Override the preset (vectorised agents): steps per environment between updates."""
  minibatch_size: int | None = setting(None, agent=True, check="positive", limit=INT32_MAX)
  """Override the preset: transitions per gradient step."""
  update_epochs: int | None = setting(None, agent=True, check="positive", limit=10_000, group="PPO")
  """Override the preset: epochs over each rollout (or episode)."""
  advantage: Literal[ADVANTAGES] | None = setting(None, agent=True, before=None, group="PPO")
  """Override the preset (episodic-ppo): gae (the paper's Algorithm 1) or mc (the Deepbots
  agent: the discounted return G_t minus the critic's value, no bootstrap)."""
  max_grad_norm: float | None = setting(None, agent=True, check="finite", before=None)
  """Override the preset: global-norm gradient clipping of each network (0: none)."""
  actor_bias_init: float | None = setting(None, agent=True, check="finite", before=None, group="PPO")
  """Override the preset (PPO): start every actor bias at this constant (>= 0; 0 gives zero
  biases) instead of the method's own (asga: Exp(rate), like the weights; the others: 0)."""
  entropy_coef: float | None = setting(None, agent=True, check="finite", before=None, group="PPO")
  """Override the preset (PPO): weight of the entropy bonus in the actor's loss (>= 0; every preset's
  is 0, as the paper has none)."""
  updates_per_chunk: int | None = setting(None, agent=True, check="positive", limit=INT32_MAX)
  """Override the preset: updates per jitted chunk (progress and checkpoint granularity;
  for the paper preset an update is one episode's). Left unset, the preset's shrinks to fit a
  short run."""
  buffer_size: int | None = setting(None, agent=True, check="positive", limit=100_000_000, group="DQN")
  """Override the preset (dqn): transitions the replay buffer holds."""
  learning_starts: int | None = setting(None, agent=True, check="finite", limit=INT32_MAX, group="DQN")
  """Override the preset (dqn): transitions in the buffer before the first gradient step."""
  target_update_period: int | None = setting(None, agent=True, check="positive", limit=INT32_MAX, group="DQN")
  """Override the preset (dqn): updates between two refreshes of the target network."""
  epsilon_start: float | None = setting(None, agent=True, check="finite", group="DQN")
  """Override the preset (dqn): exploration rate at the start, in [0, 1]."""
  epsilon_end: float | None = setting(None, agent=True, check="finite", group="DQN")
  """Override the preset (dqn): exploration rate after the decay, in [0, 1]."""
  epsilon_decay_steps: int | None = setting(None, agent=True, check="positive", limit=INT32_MAX, group="DQN")
  """Override the preset (dqn): env steps over which epsilon falls linearly."""
  actor_optimizer: Literal[OPTIMIZERS] | None = setting(None, agent=True, group="PPO")
  """Override the preset: the actor's inner optimiser, sgd or adam (the projection stays last)."""
  critic_optimizer: Literal[OPTIMIZERS] | None = setting(None, agent=True, group="PPO")
  """Override the preset: the critic's optimiser, sgd or adam."""
  actor_lr: float | None = setting(None, check="positive")
  """Override the preset: actor learning rate."""
  critic_lr: float | None = setting(None, check="positive")
  """Override the preset: critic learning rate."""
  exponential_rate: float | None = setting(None, check="positive")
  """Override the preset: rate of the actor's exponential initialiser (asga)."""
  teacher: str | None = setting(None, before=None, group="distillation")
  """Distil from this run folder's trained unconstrained actor (PPO presets; docs/distillation.md):
  give --distill-kl and/or --distill-pkt."""
  teacher_seed: Literal[TEACHER_SEEDS] = setting("best", before="best", group="distillation")
  """Which of the teacher's runs teaches: best (its best evaluation, for every student run) or same
  (student seed k learns from the teacher's seed k, which it must have)."""
  distill_kl: float = setting(0.0, before=0.0, group="distillation")
  """Weight of the output distillation term: KL from the teacher's policy to the student's on the
  states trained on (Rusu et al. 2016)."""
  distill_pkt: float = setting(0.0, before=0.0, group="distillation")
  """Weight of probabilistic knowledge transfer on --pkt-layer (Passalis and Tefas 2018)."""
  pkt_layer: Literal[HIDDEN_LAYERS] = setting("hidden_1", before="hidden_1", group="distillation")
  """The hidden layer PKT matches: hidden_0 or hidden_1 (its ReLU2 response)."""
  distill_schedule: Literal[SCHEDULES] = setting("constant", before="constant", group="distillation")
  """The distillation weights over the run: constant, or linear (falling to 0 at the last episode)."""
  distill_only: bool = setting(False, before=False, group="distillation")
  """Train the actor by distillation alone, without the PPO surrogate (the critic still learns)."""
  distill_states: Literal[STATES] = setting("student", before="student", group="distillation")
  """Whose episodes give the states distilled on: student (its own) or, with --distill-only,
  teacher (the teacher acts; the training log then records the teacher's episodes)."""
  sweep: bool = False
  """Also vmap over a grid of actor learning rates (--sweep-actor-lrs), one compile per method."""
  sweep_actor_lrs: tuple[float, ...] = (0.03, 0.1, 0.3)
  """The actor learning rates of --sweep."""
  cpu_devices: int = setting(0, group="devices and processes")
  """JAX CPU devices to shard the runs over (0: one per CPU core). Each runs its share of the
  seeds on its own thread; the results are bit for bit those of a 1-device run. Only the CPU
  backend is affected."""
  coordinator: str | None = setting(None, invocation=True, group="devices and processes")
  """host:port of process 0, to share one run's devices across several processes or hosts
  (jax.distributed.initialize): start the same command in every process, each with its own
  --process-id. Process 0 writes the run folder."""
  num_processes: int = setting(1, invocation=True, group="devices and processes")
  """Processes taking part in a --coordinator run."""
  process_id: int = setting(0, invocation=True, group="devices and processes")
  """This process's index, 0 .. num-processes - 1, in a --coordinator run."""
  coordinator_timeout: int = setting(120, invocation=True, group="devices and processes")
  """Seconds a --coordinator run waits for every process to join before it gives up."""
  explain: bool = setting(True, group="outputs")
  """Run nnrl.explain on the trained actors at the end."""
  render: bool = setting(True, group="outputs")
  """Render one video per method at the end (nnrl.render: its best seed, with the explanation)."""
  progress: bool = setting(True, invocation=True, group="outputs")
  """Show a progress bar per method."""


# What the declarations say, by setting (each derived from TrainConfig's fields, in their order).
DECLARED = {f.name: declared(f) for f in dataclasses.fields(TrainConfig)}
# Settings of the agents' configs that the command line may override (a preset's agent may lack one).
AGENT_OVERRIDES = tuple(name for name, d in DECLARED.items() if d.agent)
# Upper bounds that keep every count inside the int32 counters of the training state and
# every loop finite; memory is checked separately, against the machine (nnrl.training.runner).
COUNT_LIMITS = {name: d.limit for name, d in DECLARED.items() if d.limit is not None}
# The settings of distillation (docs/distillation.md); they need --teacher.
DISTILLATION_SETTINGS = tuple(name for name, d in DECLARED.items() if d.group == "distillation")


@dataclasses.dataclass(frozen=True)
class Plan:
  """What a run will do, derived from a TrainConfig (never written back into it).

  Attributes:
    config: the settings as given.
    out: the run folder.
    agent: the agent's name (``nnrl.agents.AGENTS``).
    agent_config: the agent's static settings: the preset's, with the overrides applied.
    actor_lrs: one actor learning rate per grid point (one point without --sweep).
    critic_lr, exponential_rate: the resolved hyperparameters.
    env: the env and its resolved settings (``nnrl.settings.envs.make_env`` builds it).
    distillation: the static settings of distillation from ``config.teacher``, or None.
  """

  config: TrainConfig
  out: str
  agent: str
  agent_config: Any
  actor_lrs: tuple[float, ...]
  critic_lr: float
  exponential_rate: float
  env: EnvConfig
  distillation: Distillation | None = None

  @property
  def num_runs(self) -> int:
    return len(self.actor_lrs) * self.config.seeds

  @property
  def seeds(self) -> range:
    """The seeds of the runs: ``first_seed .. first_seed + seeds - 1``."""
    return range(self.config.first_seed, self.config.first_seed + self.config.seeds)

  def run_labels(self) -> list[tuple[float, int]]:
    """(actor lr, seed) of each run along the vmapped axis; run k's PRNG key is PRNGKey(seed)."""
    return [(lr, seed) for lr in self.actor_lrs for seed in self.seeds]

  def run_label(self, index: int) -> str:
    """A person's name for run ``index``: "seed 3", or "seed 3 (actor lr 0.1)" in a sweep."""
    lr, seed = self.run_labels()[index]
    return f"seed {seed}" + (f" (actor lr {lr:g})" if self.config.sweep else "")


def _flag(name: str) -> str:
  return "--" + name.replace("_", "-")


def _check_number(name: str, value, positive: bool = True) -> None:
  if value is None:
    return
  if isinstance(value, float) and not math.isfinite(value):
    raise UsageError(f"{_flag(name)} must be a finite number, got {value}")
  if positive and not value > 0:
    raise UsageError(f"{_flag(name)} must be > 0, got {value}")
  if name in COUNT_LIMITS and value > COUNT_LIMITS[name]:
    raise UsageError(f"{_flag(name)} must be at most {COUNT_LIMITS[name]:,}, got {value:,}")


def _check_address(address: str) -> None:
  """``host:port`` with a port in 1..65535 (``[::1]:port`` for an IPv6 host)."""
  host, colon, port = address.rpartition(":")
  if not colon or not host.strip("[]") or not port.isdigit() or not 1 <= int(port) <= 65535:
    raise UsageError(f"--coordinator {address!r} is not host:port with a port in 1..65535")


def make_plan(config: TrainConfig) -> Plan:
  """Validates ``config`` and resolves its preset; raises UsageError naming the bad value."""
  if config.preset not in PRESETS:
    raise UsageError(f"unknown preset {config.preset!r}: choose from {', '.join(PRESETS)}")
  if not config.methods:
    raise UsageError("--methods is empty: choose from " + ", ".join(METHODS))
  for method in config.methods:
    if method not in METHODS:
      raise UsageError(f"unknown method {method!r}: choose from {', '.join(METHODS)}")
  if len(set(config.methods)) != len(config.methods):
    raise UsageError(f"--methods lists a method twice: {' '.join(config.methods)}")
  for name, d in DECLARED.items():
    if d.check is not None:
      _check_number(name, getattr(config, name), positive=d.check == "positive")
  if config.first_seed < 0:
    raise UsageError(f"--first-seed must be >= 0, got {config.first_seed}")
  if config.first_seed > INT32_MAX - config.seeds + 1:  # a PRNG key's seed is an int32
    raise UsageError(f"--first-seed {config.first_seed:,} with --seeds {config.seeds:,} goes past seed "
                     f"{INT32_MAX:,}: the last seed must be at most {INT32_MAX:,}")
  _check_env_settings(config)
  if config.reset_noise is not None and config.reset_noise < 0:
    raise UsageError(f"--reset-noise must be >= 0, got {config.reset_noise}")
  if config.cpu_devices < 0 or config.cpu_devices > 4096:
    raise UsageError(f"--cpu-devices must be in 0..4096 (0: one per core), got {config.cpu_devices}")
  if config.coordinator is None and (config.num_processes, config.process_id) != (1, 0):
    raise UsageError("--num-processes and --process-id need --coordinator (the address of process 0)")
  if config.coordinator is not None:
    _check_address(config.coordinator)
    if config.num_processes == 1:
      raise UsageError(f"--coordinator {config.coordinator} joins several processes: give --num-processes (2 or "
                       "more) and each process its --process-id, or leave --coordinator out for one process")
  if not 1 <= config.coordinator_timeout <= 86_400:
    raise UsageError(f"--coordinator-timeout must be in 1..86400 seconds, got {config.coordinator_timeout}")
  if config.num_processes < 1 or not 0 <= config.process_id < config.num_processes:
    raise UsageError(f"--process-id must be in 0..{config.num_processes - 1} and --num-processes >= 1, "
                     f"got {config.process_id} and {config.num_processes}")
  if config.sweep:
    if config.actor_lr is not None:
      raise UsageError(f"--actor-lr {config.actor_lr:g} with --sweep: the sweep trains the rates of "
                       "--sweep-actor-lrs instead; give the rate there (--sweep-actor-lrs ...), or drop --sweep")
    if not config.sweep_actor_lrs:
      raise UsageError("--sweep-actor-lrs is empty")
    for lr in config.sweep_actor_lrs:
      _check_number("sweep_actor_lrs", lr)
  if config.out is not None and not config.out.strip():
    raise UsageError("--out is empty: give a folder")
  distillation = _check_distillation(config)

  preset = PRESETS[config.preset]
  for method in config.methods:
    if METHODS[method].family != preset.family:
      fitting = [p.name for p in PRESETS.values() if p.family == METHODS[method].family]
      raise UsageError(f"method {method!r} trains a {METHODS[method].family.upper()} agent, preset "
                       f"{preset.name!r} a {preset.family.upper()} one: use it with --preset "
                       f"{' or '.join(fitting) or '(none yet)'}")
  known = {f.name for f in dataclasses.fields(preset.config)}
  overrides = {k: getattr(config, k) for k in AGENT_OVERRIDES if getattr(config, k) is not None}
  for name in overrides:
    if name not in known:
      raise UsageError(f"{_flag(name)} does not apply to preset {preset.name!r} (agent {preset.agent}): "
                       f"its settings are {', '.join(_flag(k) for k in AGENT_OVERRIDES if k in known)}")
  env = _resolve_env(config, preset)
  agent_config = dataclasses.replace(preset.config, **overrides)
  if agent_config.episode_length is None:  # the env's time limit (a preset leaves it to the env)
    agent_config = dataclasses.replace(agent_config, episode_length=env.episode_length)
  try:
    agent_config.validate()
  except ValueError as error:
    raise UsageError(str(error)) from None
  max_updates = agent_config.max_updates
  if config.updates_per_chunk is None and agent_config.updates_per_chunk > max_updates:
    # The preset's chunk is a progress granularity: a short run takes all its updates in one.
    agent_config = dataclasses.replace(agent_config, updates_per_chunk=max_updates)
  if agent_config.updates_per_chunk > max_updates:
    raise UsageError(f"--updates-per-chunk {agent_config.updates_per_chunk:,} is more than the "
                     f"{max_updates:,} updates the run can take at most")
  steps = getattr(agent_config, "batch_size", 1) * max_updates
  if max(steps, agent_config.episodes * agent_config.episode_length) > INT32_MAX:
    raise UsageError(f"the run would count more than {INT32_MAX:,} env steps per seed (--episodes "
                     f"{agent_config.episodes:,}): fewer episodes, please")
  actor_lr = config.actor_lr or preset.actor_lr
  return Plan(
      config=config,
      out=config.out or os.path.join("runs", config.preset),
      agent=preset.agent,
      agent_config=agent_config,
      actor_lrs=tuple(config.sweep_actor_lrs) if config.sweep else (actor_lr,),
      critic_lr=config.critic_lr or preset.critic_lr,
      exponential_rate=config.exponential_rate or preset.exponential_rate,
      env=env,
      distillation=distillation,
  )


def _given_env_settings(config: TrainConfig) -> dict[str, Any]:
  """The env settings (``nnrl.settings.envs.ENV_SETTINGS``) that ``config`` gives, by name: None where it gives none.

  ``--env-model`` has a default of its own, the cart-pole's "rolling" (run folders have recorded
  it since the first; a study compares a cell's recorded settings with its spec's): left at it,
  it is given only to an env that takes a model.
  """
  takes = ENVS[config.env].settings if config.env in ENVS else ENV_SETTINGS
  defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
  given = {}
  for name, flag in ENV_FLAGS.items():
    value = getattr(config, flag)
    given[name] = None if name not in takes and value == defaults[flag] else value
  return given


def _check_env_settings(config: TrainConfig) -> None:
  """UsageError for an unknown --env, or a setting it does not take or a value it does not allow."""
  if config.env not in ENVS:
    raise UsageError(f"unknown env {config.env!r}: choose from {', '.join(ENVS)}")
  spec = ENVS[config.env]
  for name, value in _given_env_settings(config).items():
    if value is None:
      continue
    if name not in spec.settings:
      takes = ", ".join(_flag(ENV_FLAGS[k]) for k in spec.settings) or "none"
      raise UsageError(f"{_flag(ENV_FLAGS[name])} does not apply to env {spec.name!r} (its settings: {takes})")
    choices = spec.choices.get(name)
    if choices is not None and value not in choices:
      raise UsageError(f"{_flag(ENV_FLAGS[name])} {value!r} is not one of {', '.join(choices)}")


def _resolve_env(config: TrainConfig, preset) -> EnvConfig:
  """The env of the run: each setting the command line's, else the preset's, else the env's default.

  A preset's env settings (deepbots' rest starts and [-1, 1] observations) apply to an env that
  takes them; the time limit is the env's.
  """
  spec = ENVS[config.env]
  given = _given_env_settings(config)
  recipe = {"reset_noise": preset.reset_noise, "observation_range": preset.observation_range}
  values = {}
  for name in spec.settings:
    for value in (given[name], recipe.get(name), getattr(spec.defaults, name)):
      if value is not None:
        values[name] = value
        break
  return dataclasses.replace(spec.defaults, **{name: values.get(name) for name in ENV_SETTINGS})


def _check_distillation(config: TrainConfig) -> Distillation | None:
  """The static distillation settings of ``config`` (None without --teacher); UsageError if bad.

  Only the settings themselves: the teacher's folder is read, and checked against the student,
  when the run is built (nnrl.training.teacher).
  """
  defaults = TrainConfig()
  if config.teacher is None:
    for name in DISTILLATION_SETTINGS:
      if getattr(config, name) != getattr(defaults, name):
        raise UsageError(f"{_flag(name)} needs --teacher (the run folder of a trained unconstrained actor)")
    return None
  if not config.teacher.strip():
    raise UsageError("--teacher is empty: give the run folder of a trained unconstrained actor")
  family = PRESETS[config.preset].family
  if family != "ppo":
    raise UsageError(f"--teacher distils into a PPO actor; preset {config.preset!r} trains a {family.upper()} "
                     "agent (docs/distillation.md says why not yet)")
  for name, choices in (("teacher_seed", TEACHER_SEEDS), ("pkt_layer", HIDDEN_LAYERS),
                        ("distill_schedule", SCHEDULES), ("distill_states", STATES)):
    if getattr(config, name) not in choices:
      raise UsageError(f"{_flag(name)} {getattr(config, name)!r} is not one of {', '.join(choices)}")
  for name in ("distill_kl", "distill_pkt"):
    value = getattr(config, name)
    if not (math.isfinite(value) and value >= 0):
      raise UsageError(f"{_flag(name)} must be a finite number >= 0, got {value}")
  if config.distill_kl == 0 and config.distill_pkt == 0:
    raise UsageError("--teacher with --distill-kl 0 and --distill-pkt 0 distils nothing: give either a weight > 0")
  if config.distill_states == "teacher" and not config.distill_only:
    raise UsageError("--distill-states teacher needs --distill-only: PPO learns only from the student's own episodes")
  if config.distill_only and config.distill_schedule != "constant":
    raise UsageError(f"--distill-schedule {config.distill_schedule} with --distill-only leaves nothing to learn "
                     "from by the end of the run: use constant")
  minibatch = config.minibatch_size or PRESETS[config.preset].config.minibatch_size
  if config.distill_pkt > 0 and minibatch < 3:
    raise UsageError(f"--distill-pkt compares each sample's similarities to the others' in its minibatch: "
                     f"--minibatch-size {minibatch} must be at least 3")
  return Distillation(layer=config.pkt_layer, schedule=config.distill_schedule, pure=config.distill_only,
                      states=config.distill_states)


def config_to_json(config: TrainConfig) -> dict:
  """config.json's settings. Without a teacher the distillation settings (all at their defaults:
  make_plan refuses others) are left out, so such a run records what it recorded before they existed."""
  data = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}
  if config.teacher is None:
    for name in DISTILLATION_SETTINGS:
      del data[name]
  return data


# Settings that belong to one invocation, not to the run: --resume takes them from its own
# command line, so a config.json may lack them (one written before they existed, say).
INVOCATION_SETTINGS = tuple(name for name, d in DECLARED.items() if d.invocation)
# Settings added after runs were first recorded: a config.json without one is a run from
# before it existed, which trained with its declared ``before`` value (the old behaviour).
ADDED_SETTINGS = tuple(name for name, d in DECLARED.items() if d.added)
# What config.json holds besides the settings: nnrl's marker and the derived plan.
RECORD_KEYS = ("format", "plan")


def _value_type(annotation):
  """A ``Literal`` choice's value type (str), any other annotation itself.

  Which of the choices a config.json or a study spec names is :func:`make_plan`'s to check (the
  command line's tyro checks it on parsing): one message for a bad value wherever it was written.
  """
  if typing.get_origin(annotation) is Literal:
    return type(typing.get_args(annotation)[0])
  return annotation


def _describe(annotation) -> str:
  """A person's name for the JSON values a field of this type takes."""
  annotation = _value_type(annotation)
  args = typing.get_args(annotation)
  if type(None) in args:
    return "null or " + _describe(next(a for a in args if a is not type(None)))
  if typing.get_origin(annotation) is tuple:
    return "a list of " + {str: "strings", int: "integers", float: "numbers"}[_value_type(args[0])]
  return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}[annotation]


def _json_value(value, annotation):
  """``value`` (parsed JSON) as a value of the field type ``annotation``; TypeError if it is not one.

  JSON knows no tuples and no difference between 3 and 3.0 for a float field, so lists become
  tuples and integers become floats where a float is asked for; nothing else is converted
  (``true`` is no integer, ``"3"`` no number, ``"asga"`` no list of methods).
  """
  annotation = _value_type(annotation)
  args = typing.get_args(annotation)
  if type(None) in args:
    return None if value is None else _json_value(value, next(a for a in args if a is not type(None)))
  if typing.get_origin(annotation) is tuple:
    if not isinstance(value, list):
      raise TypeError
    return tuple(_json_value(item, args[0]) for item in value)
  if annotation is bool and isinstance(value, bool):
    return value
  if annotation is int and isinstance(value, int) and not isinstance(value, bool):
    return value
  if annotation is float and isinstance(value, (int, float)) and not isinstance(value, bool):
    return float(value)
  if annotation is str and isinstance(value, str):
    return value
  raise TypeError


def config_from_json(data, source: str = "config.json") -> TrainConfig:
  """The TrainConfig a run's config.json records, checked as strictly as the command line.

  Checks every key's JSON type against ``TrainConfig``'s annotations (the same types tyro
  builds the command line from), unknown and missing keys, and ``null`` where a value is
  required; the values' ranges are then checked by :func:`make_plan`, as for a command line.
  Raises UsageError: one line naming ``source``, the key, the bad value and what is allowed.

  Deliberately a few lines over the dataclass's own annotations rather than a validation
  library (pydantic, typeguard): the types are five, and the messages name what a person wrote.
  """
  return TrainConfig(**json_settings(data, source))


def json_settings(data, source: str = "config.json", require_all: bool = True) -> dict[str, Any]:
  """The settings of a config.json object, each as its TrainConfig type (see config_from_json).

  With ``require_all`` False a missing key is no error (a reader of a finished run, which
  defaults what it does not find); a wrong type or an unknown key still is.
  """
  if not isinstance(data, dict):
    raise UsageError(f"{source}: holds {type(data).__name__}, expected an object of settings")
  hints = typing.get_type_hints(TrainConfig)
  unknown = sorted(set(data) - set(hints) - set(RECORD_KEYS))
  if unknown:
    raise UsageError(f"{source}: unknown key {unknown[0]!r}: the keys are the settings of "
                     "python -m nnrl.train --help, with _ for -")
  missing = [k for k in hints if k not in data and k not in INVOCATION_SETTINGS + ADDED_SETTINGS]
  if missing and require_all:
    raise UsageError(f"{source}: key {missing[0]!r} is missing")
  values = {}
  for key, annotation in hints.items():
    if key not in data:
      if key in ADDED_SETTINGS:
        values[key] = DECLARED[key].before  # a run from before the setting existed trained with it
      continue
    try:
      values[key] = _json_value(data[key], annotation)
    except TypeError:
      shown = json.dumps(data[key], ensure_ascii=False)
      shown = shown if len(shown) <= 60 else shown[:57] + "..."
      raise UsageError(f"{source}: {key!r} is {shown}, expected {_describe(annotation)}") from None
  return values
