"""``python -m nnrl.train``: the paper's experiment, end to end, in minutes on a CPU.

By default it trains ``asga``, ``csga-kaiming`` and ``csga-xavier`` on 5 seeds with the
``paper`` preset (the paper's Algorithm 1) and writes under ``runs/<preset>/`` the
per-episode metrics (CSV and TensorBoard), the paper's Table 1 beside the paper's numbers
with confidence intervals (``table.md``/``table.csv``) and Figure 1 (``training.png``), the
trained parameters, checkpoints, and the explainability analysis (``explain/``).
See ``--help``.

This module is only the command line: parsing (tyro, from ``nnrl.settings.config.TrainConfig``,
its flags in the help groups of ``HELP_GROUPS``), signals, and exit codes. Nothing imports it.

Exit codes: 0 done; 1 the explanation or the videos failed after training (the training
outputs are complete); 2 bad input (one line, nothing written); 74 a write failed (disk full, file too
large, read-only, permission; the last checkpoint is intact: ``--resume`` continues);
75 the run folder is in use by another process; 130 / 143 interrupted by SIGINT / SIGTERM
(a checkpoint was saved; ``--resume`` continues).
"""

import ast
import dataclasses
import inspect
import os
import signal
import socket
import sys
import textwrap
import time
import typing
from typing import Annotated

import tyro

from nnrl import command_line
from nnrl.runs.exit_codes import EXIT_BUSY, EXIT_IO, EXIT_USAGE  # and 1, 130 / 143 from nnrl.experiment
from nnrl.settings.config import DECLARED, GROUPS, TrainConfig, UsageError
from nnrl.training import teacher_folder, vector_isa
from nnrl.training.output import resolve



class StopRequest:
  """Remembers SIGINT/SIGTERM so that the loop stops at the next chunk boundary.

  While training, the first signal asks for a checkpoint and a clean stop and a second one
  stops at once. Once ``finishing`` is set (the report and explanations, nothing left to
  checkpoint) the first signal stops at once, and a second one ends the process there and
  then: Python drops an exception raised while a finaliser runs (it only prints it), so the
  first one's may be lost (nnrl.experiment.finish then stops after the step it interrupted).
  """

  def __init__(self):
    self.signal: int | None = None
    self.finishing = False

  def install(self) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
      signal.signal(sig, self._handle)

  def _handle(self, signum, frame) -> None:
    del frame
    first = self.signal is None
    self.signal = self.signal or signum
    if self.finishing and not first:
      print(f"\n{signal.Signals(signum).name} received again: stopping now; the training outputs are kept",
            file=sys.stderr, flush=True)
      os._exit(128 + signum)  # nothing is left half-written: every file is written to *.tmp, then renamed
    if self.finishing or not first:
      raise KeyboardInterrupt
    print(f"\n{signal.Signals(signum).name} received: saving a checkpoint after this chunk "
          "(send it again to stop at once)", file=sys.stderr, flush=True)


def _join_processes(config: TrainConfig) -> None:
  """Connects this process to the others of a --coordinator run (before JAX's backend starts).

  Afterwards ``jax.devices()`` lists every process's devices and nnrl.training.devices
  shards the runs over all of them. XLA's client aborts the whole process (a C++ check
  failure and a stack trace, exit 134) when it cannot reach the coordinator, so the address is
  probed here first: process 0 must be able to listen on the port, the others to connect to it
  within --coordinator-timeout; otherwise one line and exit code 2.
  """
  if config.coordinator is None:
    return
  _probe_coordinator(config)
  import jax
  jax.distributed.initialize(config.coordinator, num_processes=config.num_processes, process_id=config.process_id,
                             initialization_timeout=config.coordinator_timeout)


def _probe_coordinator(config: TrainConfig) -> None:
  host, _, port = config.coordinator.rpartition(":")
  host, port = host.strip("[]"), int(port)
  where = f"--coordinator {config.coordinator}"
  if config.process_id == 0:  # it will serve there: the port must be free
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as server:
      server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
      try:
        server.bind(("", port))
      except OSError as error:
        raise UsageError(f"{where}: process 0 cannot listen on port {port}: {error.strerror}") from None
    return
  deadline = time.monotonic() + config.coordinator_timeout
  while True:
    try:
      socket.create_connection((host, port), timeout=max(0.1, min(5.0, deadline - time.monotonic()))).close()
      return
    except OSError as error:
      if time.monotonic() >= deadline:
        raise UsageError(f"{where}: process {config.process_id} could not reach process 0 within "
                         f"{config.coordinator_timeout} s (--coordinator-timeout): {error.strerror or error}") from None
      time.sleep(0.25)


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


DESCRIPTION = (f"{TrainConfig.__doc__} Writes the run folder: per-episode metrics (CSV, TensorBoard), Table 1 "
               "beside the paper's numbers (table.md), Figure 1 (training.png), the trained parameters, "
               "checkpoints, the explanations (explain/) and a video per method (videos/).")
# The help's groups after the common settings: (title, what the group is). Which settings each
# lists is theirs to declare (nnrl.settings.config.Declared.group); the rest are the common ones.
HELP_GROUPS = (
    ("PPO", "the PPO presets' settings (paper, deepbots: episodic-ppo; vectorised, tuned: vectorised-ppo)"),
    ("DQN", "the dqn preset's settings"),
    ("distillation", "learning from a trained unconstrained teacher (PPO presets; docs/distillation.md)"),
    ("devices and processes", "where the runs are computed (the results do not depend on it)"),
    ("outputs", "what is written, and where"),
)


def _field_docs(cls: type) -> dict[str, str]:
  """The docstring under each field of the dataclass ``cls``, on one line (as tyro reads them)."""
  body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
  return {target.target.id: " ".join(doc.value.value.split())
          for target, doc in zip(body, body[1:])
          if isinstance(target, ast.AnnAssign) and isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant)}


def _hint(field: dataclasses.Field, doc: str) -> str | None:
  """What the help says after a setting's text: tyro's "(default: ...)", or once the text has said it."""
  if field.default is not None:
    return None  # tyro's own "(default: value)"
  if "default" in doc.lower() or doc.startswith("Override the preset"):
    return ""  # the text says what leaving it out gives
  return "(optional)"


def _command_line_type() -> type:
  """TrainConfig's fields, each once, as tyro's help groups: nested dataclasses whose flags keep their names."""
  hints, docs = typing.get_type_hints(TrainConfig, include_extras=True), _field_docs(TrainConfig)
  fields = {f.name: f for f in dataclasses.fields(TrainConfig)}

  def declare(name):
    help_ = tyro.conf.arg(help=docs.get(name), help_behavior_hint=_hint(fields[name], docs.get(name, "")))
    default = dataclasses.field(default=fields[name].default, default_factory=fields[name].default_factory)
    return name, Annotated[hints[name], help_], default

  if [title for title, _ in HELP_GROUPS] != list(GROUPS):
    raise AssertionError(f"HELP_GROUPS describes {[t for t, _ in HELP_GROUPS]}, the settings' groups are {GROUPS}")
  common = [declare(name) for name in fields if DECLARED[name].group is None]
  groups = []
  for title, description in HELP_GROUPS:
    names = [name for name in fields if DECLARED[name].group == title]
    group = dataclasses.make_dataclass(title.title().replace(" ", ""), [declare(name) for name in names], frozen=True)
    marked = Annotated[tyro.conf.OmitArgPrefixes[group], tyro.conf.arg(name=title, help=description)]
    groups.append((title.replace(" ", "_"), marked, dataclasses.field(default_factory=group)))
  return dataclasses.make_dataclass("TrainCommandLine", common + groups, frozen=True)


def parse_args(argv: list[str] | None = None) -> TrainConfig:
  """The command line as a TrainConfig; a malformed one raises UsageError (one line, see nnrl.command_line)."""
  parsed = command_line.parse(_command_line_type(), argv, command_line.prog("train"), description=DESCRIPTION)
  return TrainConfig(**command_line.flatten(parsed))


def _os_error(error: BaseException) -> OSError | None:
  """The OSError behind ``error`` (a library may wrap it), if any."""
  while error is not None:
    if isinstance(error, OSError):
      return error
    error = error.__cause__ or error.__context__
  return None


def _say(message: str) -> None:
  print(f"nnrl.train: error: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
  vector_isa.cap_vector_isa()  # before JAX starts: a run's bits must not depend on its batch
  from nnrl.runs.run_folder import FolderInUse
  stop, plan = StopRequest(), None
  try:
    config = parse_args(argv)
    plan, resuming = resolve(config)
    teacher_folder.open_teacher(plan)  # a --teacher that cannot teach is refused before JAX loads
    _join_processes(plan.config)
    _use_cpu_devices(plan.config.cpu_devices)
    from nnrl.experiment import run_experiment
    from nnrl.training.runner import Runner  # the physics (MuJoCo, MJX) loads only for valid input
    runner = Runner(plan, resuming)  # builds the env, checks the machine: may raise UsageError
    stop.install()
    return run_experiment(runner, stop)  # train, then the report, the explanations, the videos
  except UsageError as error:
    _say(str(error))
    return EXIT_USAGE
  except FolderInUse as error:
    _say(str(error))
    return EXIT_BUSY
  except KeyboardInterrupt:
    print("\nnrl.train: stopped at once (no checkpoint of the current chunk); --resume continues from the last one",
          file=sys.stderr)
    return 128 + (stop.signal or signal.SIGINT)
  except Exception as error:  # a failed write, wherever it surfaced
    os_error = _os_error(error)
    if os_error is None:
      raise
    where = os_error.filename or "the run folder"
    resume = f"; the checkpoints already saved are intact, continue with: python -m nnrl.train --resume {plan.out}" if plan else ""
    _say(f"cannot write {where}: {os_error.strerror or os_error}{resume}")
    return EXIT_IO


if __name__ == "__main__":
  sys.exit(main())
