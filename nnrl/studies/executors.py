"""Where a study's cells run: one after another here (local), as Ray tasks, or as Slurm jobs.

``python -m nnrl.study SPEC --executor local|ray|slurm``. ``local``, the default, is
``nnrl.studies.runner.CellLoop``: the cells one after another, each a subprocess of the study.
``ray`` and ``slurm`` hand every unfinished cell of a stage at once to a scheduler and wait
for them all (:class:`ClusterLoop`):

* ray (``nnrl.studies.ray_cells``): each cell is a Ray task asking for its cores, ``cpus``
  (default: the cell's ``cpu_devices``; a cell on one device per core, ``cpu_devices = 0``, asks
  for as many as the largest node has, a node to itself) and its ``gpus``. ``ray.init`` connects
  to ``--ray-address`` (or ``RAY_ADDRESS``), else starts a local cluster of this machine's cores
  for the study's lifetime.
* slurm (``nnrl.studies.slurm_cells``): each cell is a job submitted by ``submitit.AutoExecutor``
  with a partition, a time limit, ``cpus`` (default as for Ray; ``cpu_devices = 0``: a whole
  node, ``--exclusive``) and ``gpus``. The job ids are recorded in ``<stage folder>/slurm/jobs.json``
  beside submitit's scripts and logs, so the study process may exit and be started again to
  collect them. ``cluster = "local"`` runs the jobs as processes of this machine (submitit's
  local executor): a rehearsal without Slurm.

Either way a cell is :class:`nnrl.studies.runner.CellTask`: ``python -m nnrl.train`` in a
subprocess of the task, as the local executor runs it, so it keeps nnrl's lock, resume,
refusal of foreign folders and exit codes. The study folder (``--out``) must be on a file system
that every node mounts at the same path, and every node must run the same nnrl.

The settings come from flags or from the spec's ``[executor]`` table; a flag wins::

  [executor]
  cpus = 2              # cores per cell (ray, slurm)
  gpus = 0              # GPUs per cell (ray, slurm)
  retries = 1           # retries of a cell whose task or job died (ray, slurm)
  partition = "cpu"     # slurm
  time = "2:00:00"      # slurm, required: a cell's time limit, minutes or [D-]HH:MM:SS
  cluster = "slurm"     # slurm: or "local"

A flag that the chosen executor does not use is refused; a key of the table that it does not
use is ignored (the table serves every executor). The table is not part of the study: study.json
does not record it, and a study started with one executor continues with another.

Failure semantics:

* A cell whose task or job dies (its worker or its node lost, its job preempted, cancelled or past
  its time limit, its process killed by a signal, or its write failed, exit 74) is resumed from
  its last checkpoint: by a retry in the same start, up to ``--retries N`` times a cell (default
  0), or on the next start of the same command. Its checkpoints and finished methods are on the
  shared file system: nothing finished is lost.
* A cell that fails otherwise is not retried: exit 2 (``nnrl.train`` refused its settings: bad
  input, the same on every node), 75 (its folder is in use by another process), 1 (it failed).
  The other cells run to their end, then the study exits with the first failed cell's code, in
  the spec's order (1 for a cell whose task died).
* The report (study.md, study.csv, the figures) is written only when every cell is finished.
* The study process holds the study folder's lock, whatever the executor: a second one on the
  same folder is refused (exit 75).
* SIGINT or SIGTERM: on Ray the running cells are told to save a checkpoint and stop (their tasks
  are cancelled; a second signal kills them) and the study exits 130 / 143 once they have. On
  Slurm the study stops waiting and exits 130 / 143 at once; the jobs go on (``scancel`` stops
  them). Started again, the study collects the recorded jobs still queued or running instead of
  submitting them again, and submits the cells whose job ended unfinished, resuming them.
"""

import dataclasses
import importlib
import json
import math
import os
import re
import signal
import time
from typing import Any, Protocol

from nnrl.runs.exit_codes import EXIT_FAILED
from nnrl.settings.config import UsageError
from nnrl.studies import runner
from nnrl.studies.spec import Cell, Spec, cell_dir, stage_dir, train_config
from nnrl.studies.toml_checks import check_keys, type_name

KINDS = ("local", "ray", "slurm")
CLUSTERS = ("slurm", "local")
EXTRAS = {"ray": ("ray", "ray"), "slurm": ("submitit", "slurm")}  # kind: (module, nnrl's extra)
TABLE_KEYS = ("cpus", "gpus", "retries", "partition", "time", "cluster")
# The executors each setting is for; a flag given to another one is refused.
USED_BY = {"cpus": ("ray", "slurm"), "gpus": ("ray", "slurm"), "retries": ("ray", "slurm"),
           "partition": ("slurm",), "time": ("slurm",), "cluster": ("slurm",), "ray_address": ("ray",)}
PARTITION = re.compile(r"[A-Za-z0-9_.,-]{1,256}")
SLURM_TIME = re.compile(r"(?:(\d+)-)?(\d+)(?::(\d+))?(?::(\d+))?")


@dataclasses.dataclass(frozen=True)
class ExecutorOptions:
  """Where and how a study's cells run (module docstring).

  Attributes:
    kind: ``local``, ``ray`` or ``slurm``.
    cpus: cores per cell; None: the cell's ``cpu_devices`` (0: a node to itself).
    gpus: GPUs per cell.
    retries: retries of a cell whose task or job died, in one start of the study.
    partition: the Slurm partition (None: the cluster's default).
    time_min: a Slurm job's time limit in minutes.
    cluster: ``slurm``, or ``local`` (submitit's local executor).
    ray_address: the Ray cluster to connect to (None: ``RAY_ADDRESS`` or a local cluster).
  """

  kind: str = "local"
  cpus: int | None = None
  gpus: int = 0
  retries: int = 0
  partition: str | None = None
  time_min: int | None = None
  cluster: str = "slurm"
  ray_address: str | None = None


def _count(label: str, value, low: int, high: int) -> int:
  if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
    raise UsageError(f"{label} must be an integer in {low}..{high}, got {_shown(value)}")
  return value


def _shown(value) -> str:
  return f"{value!r}" if isinstance(value, (int, str)) and not isinstance(value, bool) else (
      f"{type_name(value)} {json.dumps(value, default=str)}")


def _partition(label: str, value) -> str:
  if not isinstance(value, str) or not PARTITION.fullmatch(value):
    raise UsageError(f"{label} must be a Slurm partition name (letters, digits, '_', '-', '.', ',' between "
                     f"several), got {_shown(value)}")
  return value


def _minutes(label: str, value) -> int:
  """A time limit, integer minutes or Slurm's ``M``, ``M:S``, ``H:M:S``, ``D-H``, ``D-H:M``, ``D-H:M:S``; in minutes."""
  match = SLURM_TIME.fullmatch(value.strip()) if isinstance(value, str) else None
  if isinstance(value, int) and not isinstance(value, bool):
    seconds = 60 * value
  elif match:
    days, *rest = match.groups()
    fields = [int(f) for f in rest if f is not None]
    if days is not None:  # D-H, D-H:M, D-H:M:S
      hours, minutes, secs = fields + [0] * (3 - len(fields))
      seconds = ((int(days) * 24 + hours) * 60 + minutes) * 60 + secs
    else:  # M, M:S, H:M:S
      hours, minutes, secs = ([0] + fields + [0] * (2 - len(fields))) if len(fields) < 3 else fields
      seconds = (hours * 60 + minutes) * 60 + secs
  else:
    seconds = -1
  if not 0 < seconds <= 366 * 24 * 3600:
    raise UsageError(f"{label} must be a time limit of 1 minute to 366 days, in minutes or as Slurm's "
                     f"[D-]HH:MM:SS, got {_shown(value)}")
  return math.ceil(seconds / 60)


def _cluster(label: str, value) -> str:
  if value not in CLUSTERS:
    raise UsageError(f"{label} must be one of {', '.join(CLUSTERS)}, got {_shown(value)}")
  return value


CHECKS = {"cpus": lambda label, v: _count(label, v, 1, 4096), "gpus": lambda label, v: _count(label, v, 0, 64),
          "retries": lambda label, v: _count(label, v, 0, 100), "partition": _partition, "time": _minutes,
          "cluster": _cluster}


def executor_options(kind: str, flags: dict[str, Any], spec: Spec) -> ExecutorOptions:
  """The checked options of ``--executor kind``: ``flags`` (None where not given) over the spec's
  [executor] table; raises UsageError (one line) for a bad value, a flag that ``kind`` does not use, a
  missing time limit, or an executor whose package is not installed."""
  if kind not in KINDS:
    raise UsageError(f"--executor must be one of {', '.join(KINDS)}, got {kind!r}")
  where = f"{spec.path}: [executor]"
  check_keys(where, spec.executor, TABLE_KEYS, "an [executor] table")
  values = {key: CHECKS[key](f"{where}: {key!r}", value) for key, value in spec.executor.items()}
  for key, value in flags.items():
    if value is None:
      continue
    flag = "--" + key.replace("_", "-")
    if kind not in USED_BY[key]:
      raise UsageError(f"{flag} is a setting of --executor {' or '.join(USED_BY[key])}, not of --executor {kind}")
    if key == "ray_address" and not value.strip():
      raise UsageError(f"{flag} is empty: give a Ray cluster's address (host:port, or auto)")
    values[key] = value if key == "ray_address" else CHECKS[key](flag, value)
  if kind == "slurm" and "time" not in values:
    raise UsageError(f"--executor slurm needs each job's time limit: give --time (minutes or [D-]HH:MM:SS) or "
                     f"'time' in {spec.path}'s [executor] table")
  if kind in EXTRAS:
    module, extra = EXTRAS[kind]
    try:
      importlib.import_module(module)
    except ImportError:
      raise UsageError(f"--executor {kind} needs {module}, which is not installed here: "
                       f"pip install 'nnrl[{extra}]'") from None
  values["time_min"] = values.pop("time", None)
  return ExecutorOptions(kind=kind, **(values if kind != "local" else {}))


def cell_cpus(options: ExecutorOptions, spec: Spec, cell: Cell, study_dir: str) -> int:
  """The cores a cell asks for: ``options.cpus``, else its ``cpu_devices`` (0: one device per core of its node)."""
  if options.cpus is not None:
    return options.cpus
  return train_config(spec, cell.settings, cell_dir(study_dir, cell), f"cell {cell.name!r}").cpu_devices


class Cells(Protocol):
  """A scheduler's side of :class:`ClusterLoop`: Ray's (``ray_cells.RayCells``) or submitit's
  (``slurm_cells.SlurmCells``). A job is whatever ``submit`` returns."""

  what: str  # what runs a cell, for messages ("Ray task", "Slurm job")
  detaches: bool  # whether its jobs go on when the study process stops (Slurm's do)

  def submit(self, cell: Cell, task: runner.CellTask, cpus: int) -> Any:
    """Submits the cell, asking for ``cpus`` cores (0: a node to itself); returns its job."""

  def attach(self, cell: Cell) -> Any | None:
    """The job an earlier start submitted for the cell, if it is still queued or running."""

  def finished(self, jobs: list) -> list[int]:
    """The indices of those of ``jobs`` that have ended (waits a little, a few seconds at most, when none has)."""

  def outcome(self, job) -> tuple[int | None, str]:
    """An ended job's ``(exit code of nnrl.train, "")``, or ``(None, why it died)``."""

  def interrupt(self, jobs: list, force: bool) -> None:
    """Asks the running cells to save a checkpoint and stop (``force``: to stop at once)."""

  def describe(self, job) -> str: ...


@dataclasses.dataclass
class _Pending:
  cell: Cell
  head: str
  job: Any
  start: float
  retries: int = 0


class ClusterLoop:
  """Runs a stage's unfinished cells at once on Ray or Slurm and waits for them all (module docstring).

  The same surface as ``runner.CellLoop`` (``install``, ``run``, ``signal``, ``finishing``).
  """

  def __init__(self, cells_on: Cells, options: ExecutorOptions, spec: Spec, cells: list[Cell], study_dir: str,
               label: str = "", signum: int | None = None):
    self.cells_on, self.options, self.spec, self.cells = cells_on, options, spec, cells
    self.study_dir, self.label = study_dir, label
    self.signal: int | None = signum
    self.finishing = False
    self._signals = 0  # received while the cells run; acted on by the loop, not by the handler
    self._acted = 0

  def install(self) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
      signal.signal(sig, self._handle)

  def _handle(self, signum, frame) -> None:
    del frame
    self.signal = self.signal or signum
    self._signals += 1
    if self.finishing:
      raise KeyboardInterrupt  # the report's files are written whole or not at all

  def run(self) -> int:
    """Every cell not yet finished; returns an exit code (0: every cell finished)."""
    total, pending, failures = len(self.cells), {}, {}
    for index, cell in enumerate(self.cells, 1):
      head = f"{self.label}cell {index}/{total} {cell.name!r}"
      if self.signal is not None:
        break
      if runner.cell_state(cell_dir(self.study_dir, cell), self.spec.methods) == "finished":
        runner.say(f"{head}: finished earlier, kept")
        continue
      job = self.cells_on.attach(cell)
      if job is not None:
        runner.say(f"{head}: collecting {self.cells_on.describe(job)}, submitted by an earlier start")
        pending[cell.name] = _Pending(cell, head, job, time.monotonic())
      else:
        pending[cell.name] = _Pending(cell, head, self._submit(cell, head), time.monotonic())
    while pending and not (self.signal is not None and self.cells_on.detaches):
      self._pass_signals(pending)
      entries = list(pending.values())
      for index in self.cells_on.finished([entry.job for entry in entries]):
        entry = entries[index]
        code = self._ended(entry, *self.cells_on.outcome(entry.job))
        if code is None:
          continue  # submitted again
        del pending[entry.cell.name]
        if code:
          failures[entry.cell.name] = code
    if self.signal is not None:
      return self._interrupted(pending)
    for cell in self.cells:  # the first failure in the spec's order
      if cell.name in failures:
        return failures[cell.name]
    return 0

  def _submit(self, cell: Cell, head: str) -> Any:
    state = runner.cell_state(cell_dir(self.study_dir, cell), self.spec.methods)
    task = runner.CellTask(self.spec, cell, self.study_dir, os.getcwd())
    job = self.cells_on.submit(cell, task, cell_cpus(self.options, self.spec, cell, self.study_dir))
    args = task.resume if state == "started" else task.fresh
    runner.say(f"{head}: {'resuming' if state == 'started' else 'training'} as {self.cells_on.describe(job)}: "
               f"python -m nnrl.train {' '.join(args)}")
    return job

  def _pass_signals(self, pending: dict) -> None:
    if self._signals == self._acted:
      return
    first, self._acted = self._acted == 0, self._signals
    name = signal.Signals(self.signal).name
    if self.cells_on.detaches:
      return
    self.cells_on.interrupt([p.job for p in pending.values()], force=not first)
    if first:
      runner.say(f"{name} received: the cells in progress save a checkpoint and stop (send it again to stop them "
                 "at once)")

  def _ended(self, entry: _Pending, code: int | None, died: str) -> int | None:
    """The study's code for an ended cell (0: finished), or None where it was submitted again."""
    finished = runner.cell_state(cell_dir(self.study_dir, entry.cell), self.spec.methods) == "finished"
    if finished and code in (0, EXIT_FAILED, None):
      if code:
        runner.say(f"{entry.head}: trained, but its explanation failed (its log); its scores are complete")
      runner.say(f"{entry.head}: finished in {time.monotonic() - entry.start:.0f} s")
      return 0
    if self.signal is not None:
      return EXIT_FAILED  # not reported: the study stops, interrupted
    what = (f"its {self.cells_on.what} died ({died})" if code is None else
            f"python -m nnrl.train exited with code {code}")
    if (code is None or runner.resumable(code)) and entry.retries < self.options.retries:
      entry.retries += 1
      runner.say(f"{entry.head}: {what}; retry {entry.retries}/{self.options.retries}, from its last checkpoint")
      entry.job = self._submit(entry.cell, entry.head)
      return None
    if code is None:
      runner.say(f"error: {entry.head}: {what}; run the same command again to continue from its last checkpoint")
      return EXIT_FAILED
    study_code, message = runner.cell_failure(entry.head, code)
    runner.say(message)
    return study_code

  def _interrupted(self, pending: dict) -> int:
    if pending and self.cells_on.detaches:
      jobs = ", ".join(f"{p.cell.name} ({self.cells_on.describe(p.job)})" for p in pending.values())
      runner.say(f"interrupted: the jobs go on ({jobs}); run the same command again to collect them")
    else:
      runner.say(f"interrupted ({self.label or 'the study'} is not finished); run the same command again to "
                 "continue")
    return 128 + self.signal


class Session:
  """The study's executor from its first stage to its last: ``loop`` makes each stage's cell loop."""

  def __init__(self, options: ExecutorOptions):
    self.options = options
    self._ray = None

  def open(self, spec: Spec, stages: list[tuple[Any, list[Cell]]], study_dir: str) -> None:
    """Connects to the scheduler and checks that it can run every cell (UsageError); before the study writes."""
    if self.options.kind == "ray":
      from nnrl.studies import ray_cells
      self._ray = ray_cells.RayCluster(self.options.ray_address)
      self._ray.check({cell.name: cell_cpus(self.options, spec.stage_spec(stage), cell, stage_dir(study_dir, stage))
                       for stage, cells in stages for cell in cells}, self.options.gpus)
    elif self.options.kind == "slurm":
      from nnrl.studies import slurm_cells
      slurm_cells.check(self.options)

  def loop(self, spec: Spec, cells: list[Cell], study_dir: str, label: str, signum: int | None):
    """The cell loop of one stage (its spec, its cells, its folder)."""
    if self.options.kind == "local":
      return runner.CellLoop(spec, cells, study_dir, label, signum=signum)
    if self.options.kind == "ray":
      from nnrl.studies import ray_cells
      cells_on = ray_cells.RayCells(self.options)
    else:
      from nnrl.studies import slurm_cells
      cells_on = slurm_cells.SlurmCells(self.options, spec, study_dir)
    return ClusterLoop(cells_on, self.options, spec, cells, study_dir, label, signum)

  def close(self) -> None:
    if self._ray is not None:
      self._ray.close()
      self._ray = None
