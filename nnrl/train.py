"""``python -m nnrl.train``: the paper's experiment, end to end, in minutes on a CPU.

By default it trains ``asga``, ``csga-kaiming`` and ``csga-xavier`` on 5 seeds
with the ``paper`` preset, and writes under ``runs/<preset>/`` the per-episode
metrics (CSV and TensorBoard), the paper's Table 1 (``table.md``/``table.csv``)
and Figure 1 (``training.png``), the trained parameters (orbax), checkpoints,
and the explainability analysis (``explain/``). See ``--help``.

Each method is one jitted program, vmapped over seeds (and sweep points),
compiled once; the Python loop here only runs it chunk by chunk, reporting
progress, writing checkpoints and catching Ctrl-C between chunks.
"""

import contextlib
import dataclasses
import io
import json
import os
import signal
import sys
from typing import Any

import tyro

from nnrl import artifacts
from nnrl.methods import METHODS
from nnrl.presets import PRESETS

DEFAULT_METHODS = ("asga", "csga-kaiming", "csga-xavier")
EXIT_USAGE = 2


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """Train non-negative PPO agents on the MJX wheeled cart-pole (Kirtas et al. 2023)."""

  methods: tuple[str, ...] = DEFAULT_METHODS
  """Methods to train, in order: asga, csga-kaiming, csga-xavier, unconstrained."""
  preset: str = "paper"
  """Training recipe from nnrl.presets (paper, tuned)."""
  seeds: int = 5
  """Independent runs per method (vmapped: one compile for all); seeds are 0..N-1."""
  episodes: int | None = None
  """Training episodes per seed (default: the preset's, 10^4 for paper)."""
  out: str | None = None
  """Run folder (default: runs/<preset>)."""
  resume: str | None = None
  """Continue the run in this folder from its last checkpoint (its config.json wins)."""
  overwrite: bool = False
  """Replace a different run already in the output folder."""
  checkpoint_every: int = 10
  """Save the full training state every this many chunks (and always at the end)."""
  eval_episodes: int = 100
  """Greedy evaluation episodes per seed, from random starts."""
  env_model: str = "rolling"
  """Cart-pole physics: rolling (contact-free wheels, fast) or contact (wheel-floor friction)."""
  mjcf: str | None = None
  """An MJCF file to use instead of the shipped model."""
  reset_noise: float = 0.05
  """Half-width of the uniform start-state perturbation (m, m/s, rad, rad/s)."""
  num_envs: int | None = None
  """Override the preset: parallel environments per seed."""
  rollout_length: int | None = None
  """Override the preset: steps per environment between updates."""
  minibatch_size: int | None = None
  """Override the preset: transitions per gradient step."""
  update_epochs: int | None = None
  """Override the preset: epochs over each rollout."""
  updates_per_chunk: int | None = None
  """Override the preset: PPO updates per jitted chunk (progress and checkpoint granularity)."""
  actor_lr: float | None = None
  """Override the preset: actor learning rate."""
  critic_lr: float | None = None
  """Override the preset: critic learning rate."""
  exponential_rate: float | None = None
  """Override the preset: rate of the actor's exponential initialiser (asga)."""
  sweep: bool = False
  """Also vmap over a grid of actor learning rates (--sweep-actor-lrs), one compile per method."""
  sweep_actor_lrs: tuple[float, ...] = (0.03, 0.1, 0.3)
  """The actor learning rates of --sweep."""
  cpu_devices: int = 0
  """JAX CPU devices to shard the runs over (0: one per CPU core). Each runs its share of the
  seeds on its own thread; the results are bit for bit those of a 1-device run. Only the CPU
  backend is affected."""
  coordinator: str | None = None
  """host:port of process 0, to share one run's devices across several processes or hosts
  (jax.distributed.initialize): start the same command in every process, each with its own
  --process-id. Process 0 writes the run folder."""
  num_processes: int = 1
  """Processes taking part in a --coordinator run."""
  process_id: int = 0
  """This process's index, 0 .. num-processes - 1, in a --coordinator run."""
  explain: bool = True
  """Run nnrl.explain on the trained actors at the end."""
  progress: bool = True
  """Show a progress bar per method."""


class UsageError(ValueError):
  """Bad user input: reported as one line and exit code 2, before any work."""


# -- the plan: a validated, resolved configuration ------------------------------------


@dataclasses.dataclass(frozen=True)
class Plan:
  """What a run will do, derived from a TrainConfig (never written back into it)."""

  config: TrainConfig
  out: str
  ppo: Any  # nnrl.ppo.PPOConfig
  actor_lrs: tuple[float, ...]  # one per grid point (one point without --sweep)
  critic_lr: float
  exponential_rate: float

  @property
  def num_runs(self) -> int:
    return len(self.actor_lrs) * self.config.seeds

  def run_labels(self) -> list[tuple[float, int]]:
    """(actor lr, seed) of each run along the vmapped axis."""
    return [(lr, seed) for lr in self.actor_lrs for seed in range(self.config.seeds)]


def _positive(name: str, value) -> None:
  if value is not None and not value > 0:
    raise UsageError(f"--{name.replace('_', '-')} must be > 0, got {value}")


def make_plan(config: TrainConfig) -> Plan:
  """Validates ``config`` and resolves the preset; raises UsageError."""
  if config.preset not in PRESETS:
    raise UsageError(f"unknown preset {config.preset!r}: choose from {', '.join(PRESETS)}")
  if not config.methods:
    raise UsageError("--methods is empty: choose from " + ", ".join(METHODS))
  for method in config.methods:
    if method not in METHODS:
      raise UsageError(f"unknown method {method!r}: choose from {', '.join(METHODS)}")
  if len(set(config.methods)) != len(config.methods):
    raise UsageError(f"--methods lists a method twice: {' '.join(config.methods)}")
  for name in ("seeds", "episodes", "checkpoint_every", "eval_episodes", "num_envs", "rollout_length",
               "minibatch_size", "update_epochs", "updates_per_chunk", "actor_lr", "critic_lr", "exponential_rate"):
    _positive(name, getattr(config, name))
  if config.cpu_devices < 0:
    raise UsageError(f"--cpu-devices must be >= 0 (0: one per core), got {config.cpu_devices}")
  if config.reset_noise < 0:
    raise UsageError(f"--reset-noise must be >= 0, got {config.reset_noise}")
  if config.coordinator is None and (config.num_processes, config.process_id) != (1, 0):
    raise UsageError("--num-processes and --process-id need --coordinator (the address of process 0)")
  if config.num_processes < 1 or not 0 <= config.process_id < config.num_processes:
    raise UsageError(f"--process-id must be in 0..{config.num_processes - 1} and --num-processes >= 1, "
                     f"got {config.process_id} and {config.num_processes}")
  if config.sweep:
    if not config.sweep_actor_lrs:
      raise UsageError("--sweep-actor-lrs is empty")
    for lr in config.sweep_actor_lrs:
      _positive("sweep_actor_lrs", lr)
  preset = PRESETS[config.preset]
  overrides = {k: getattr(config, k) for k in ("episodes", "num_envs", "rollout_length", "minibatch_size",
                                               "update_epochs", "updates_per_chunk") if getattr(config, k) is not None}
  ppo = dataclasses.replace(preset.ppo, **overrides)
  try:
    ppo.validate()
  except ValueError as error:
    raise UsageError(str(error)) from None
  actor_lr = config.actor_lr or preset.actor_lr
  return Plan(
      config=config,
      out=config.out or os.path.join("runs", config.preset),
      ppo=ppo,
      actor_lrs=tuple(config.sweep_actor_lrs) if config.sweep else (actor_lr,),
      critic_lr=config.critic_lr or preset.critic_lr,
      exponential_rate=config.exponential_rate or preset.exponential_rate,
  )


def config_to_json(config: TrainConfig) -> dict:
  return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def config_from_json(data: dict) -> TrainConfig:
  fields = {f.name for f in dataclasses.fields(TrainConfig)}
  unknown = set(data) - fields - {"plan"}
  if unknown:
    raise UsageError(f"config.json has unknown settings {sorted(unknown)}")
  return TrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items() if k in fields})


# -- the command ------------------------------------------------------------------


class _StopRequest:
  """Remembers SIGINT/SIGTERM so that the loop stops at the next chunk boundary."""

  def __init__(self):
    self.signal: int | None = None

  def install(self) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
      signal.signal(sig, self._handle)

  def _handle(self, signum, frame) -> None:
    del frame
    if self.signal is not None:  # a second request: stop now, without saving
      raise KeyboardInterrupt
    self.signal = signum
    print(f"\n{signal.Signals(signum).name} received: saving a checkpoint after this chunk "
          "(send it again to stop at once)", file=sys.stderr, flush=True)


def prepare(argv_config: TrainConfig) -> tuple[Plan, bool]:
  """Validates everything before any work; returns (plan, resuming)."""
  resuming = argv_config.resume is not None
  if resuming:
    run_dir = argv_config.resume
    try:
      saved = artifacts.load_config(run_dir)
    except (FileNotFoundError, json.JSONDecodeError) as error:
      raise UsageError(f"--resume {run_dir!r}: {error}") from None
    # What belongs to this invocation rather than to the run comes from the command line.
    config = dataclasses.replace(config_from_json(saved), out=run_dir, resume=run_dir, progress=argv_config.progress,
                                 coordinator=argv_config.coordinator, num_processes=argv_config.num_processes,
                                 process_id=argv_config.process_id)
    plan = make_plan(config)
    done = [m for m in config.methods if os.path.isfile(artifacts.results_path(run_dir, m))]
    started = [m for m in config.methods if os.path.isdir(os.path.join(run_dir, "checkpoints", m))]
    if not done and not started:
      raise UsageError(f"--resume {run_dir!r}: the folder holds no checkpoint to resume from")
    return plan, True
  plan = make_plan(argv_config)
  if argv_config.process_id > 0:
    return plan, False  # the folder is process 0's to check and write
  config_file = os.path.join(plan.out, "config.json")
  if os.path.exists(plan.out) and not os.path.isdir(plan.out):
    raise UsageError(f"--out {plan.out!r} exists and is not a folder")
  if os.path.isfile(config_file) and not argv_config.overwrite:
    raise UsageError(f"--out {plan.out!r} already holds a run: pass --resume {plan.out} to continue it, "
                     "--overwrite to replace it, or another --out")
  if os.path.isdir(plan.out) and os.listdir(plan.out) and not os.path.isfile(config_file):
    # Never --overwrite this: it would delete files that nnrl did not write.
    raise UsageError(f"--out {plan.out!r} is a non-empty folder that is not an nnrl run: choose another --out")
  return plan, False


def _join_processes(config: TrainConfig) -> None:
  """Connects this process to the others of a --coordinator run (before JAX's backend starts).

  Afterwards ``jax.devices()`` lists every process's devices and nnrl.devices
  shards the runs over all of them.
  """
  if config.coordinator is None:
    return
  import jax
  jax.distributed.initialize(config.coordinator, num_processes=config.num_processes, process_id=config.process_id)


def _use_cpu_devices(count: int) -> None:
  """Asks JAX for ``count`` CPU devices (0: one per core) before its backend starts.

  XLA runs a small op on one thread, so one CPU device leaves the other cores
  idle; several devices each run their share of the vmapped runs in parallel.
  """
  import jax
  try:
    jax.config.update("jax_num_cpu_devices", count or len(os.sched_getaffinity(0)))
  except RuntimeError:
    pass  # the backend is already running (main called again in one process): keep its devices


def parse_args(argv: list[str] | None = None) -> TrainConfig:
  """The command line as a TrainConfig; a malformed one raises UsageError (one line).

  tyro reports a bad flag in a multi-line box on stderr; the box is caught and
  its error line kept, so every input error reads the same way.
  """
  box = io.StringIO()
  try:
    with contextlib.redirect_stderr(box):
      return tyro.cli(TrainConfig, args=argv, prog="python -m nnrl.train", description=__doc__.split("\n\n")[0])
  except SystemExit as exit_:
    if exit_.code in (0, None):  # --help
      raise
    # The box: a title line, then the message, then a rule and the help text.
    # (drawn in Unicode on a terminal, in ASCII when stderr is captured).
    lines = [line.strip(" │|╭╮╰╯─-+") for line in box.getvalue().splitlines()]
    content = [line for line in lines if line and not line.startswith("For full helptext")]
    message = content[1] if len(content) > 1 else (content or ["malformed command line"])[0]
    raise UsageError(f"{message} (see python -m nnrl.train --help)") from None


def main(argv: list[str] | None = None) -> int:
  try:
    config = parse_args(argv)
    plan, resuming = prepare(config)
    _join_processes(plan.config)
    _use_cpu_devices(plan.config.cpu_devices)
    from nnrl.runner import Runner  # jax and the physics load only for valid input
    runner = Runner(plan, resuming)  # builds the env, checks checkpoints: may raise UsageError
  except UsageError as error:
    print(f"nnrl.train: error: {error}", file=sys.stderr)
    return EXIT_USAGE
  stop = _StopRequest()
  stop.install()
  return runner.run(stop)


if __name__ == "__main__":
  sys.exit(main())
