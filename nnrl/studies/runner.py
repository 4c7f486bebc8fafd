"""A study's folder and its cell loop: every cell an ordinary run of ``python -m nnrl.train``.

A study folder holds only what ``nnrl.study`` writes::

  study.json          nnrl's study marker (FORMAT) and the normalised spec
  .lock               the lock of the one study process working in the folder
  study.md, study.csv the statistics (nnrl.studies.report); variances.csv: claim (b) like for like
  *.png               the figures
  cells/<cell>/       one nnrl run folder per cell (nnrl.runs.run_folder's layout)
  hypotheses.json     the declared hypotheses, recorded when the confirmatory stage started
  confirmatory.csv    their tests (nnrl.studies.hypotheses)
  slurm/              with --executor slurm: the cells' job ids (jobs.json), submitit's scripts and logs

A study in stages holds study.json, .lock, study.md, hypotheses.json and confirmatory.csv, and
one folder per stage, ``<stage>/``, laid out as a study folder of its own (without
hypotheses.json): the stage's spec, cells, statistics and figures.

Each cell runs in a subprocess, ``python -m nnrl.train ... --out cells/<cell>``, or
``--resume cells/<cell>`` where an earlier start left it unfinished; a finished cell (every
method's ``results/<method>.json`` and its ``table.md``) is never run again. So the cells
have nnrl's lock, resume and refusal of foreign folders, and a study stopped anywhere
(Ctrl-C, SIGTERM, a kill) continues where it stopped when started again.

A spec may grow between two starts: new factors, levels or cells are added to the folder's
study and the cells it has are kept, as long as each is still a cell of the spec with the
same settings (a changed seed count, say, changes every cell, and is refused). study.json
then records the grown spec.

A first SIGINT/SIGTERM is passed on to the cell in progress, which saves a checkpoint and
stops; a second one is passed on too (the cell stops at once). A cell runs in its own
session, so a terminal's Ctrl-C reaches it once, through the study; on Linux it is killed
when the study process dies (``PR_SET_PDEATHSIG``, :data:`CELL_PROCESS`), so a killed study
leaves no orphan holding a cell's lock.

That is the local executor. On Ray or Slurm (``nnrl.studies.executors``) each cell is a
:class:`CellTask`, the same ``python -m nnrl.train`` in a subprocess of the task or job.
"""

import fnmatch
import json
import os
import shlex
import signal
import subprocess
import sys
import time

from nnrl.runs import run_folder
from nnrl.runs.exit_codes import EXIT_BUSY, EXIT_FAILED, EXIT_IO, EXIT_USAGE
from nnrl.settings.config import INVOCATION_SETTINGS, TrainConfig, UsageError, config_to_json, json_settings
from nnrl.studies.spec import Cell, Spec, Stage, cell_dir, train_command, train_config

FORMAT = "nnrl-study/1"  # study.json's "format": the marker of a folder nnrl.study wrote
STUDY_FILE = "study.json"
CELLS = "cells"
FILES = (STUDY_FILE, run_folder.LOCK_FILE, "study.md", "study.csv", "variances.csv", "hypotheses.json",
         "confirmatory.csv")
STAGED_FILES = (STUDY_FILE, run_folder.LOCK_FILE, "study.md", "hypotheses.json", "confirmatory.csv")
FILE_PATTERNS = ("*.png",)
JOBS = "slurm"  # the folder of the Slurm executor's records (nnrl.studies.slurm_cells)
PR_SET_PDEATHSIG = 1


def say(message: str) -> None:
  print(f"nnrl.study: {message}", file=sys.stderr, flush=True)


def cell_state(path: str, methods) -> str:
  """``"new"`` (no run yet), ``"started"`` (a run to resume) or ``"finished"``."""
  if not os.path.isfile(os.path.join(path, run_folder.CONFIG_FILE)):
    return "new"
  done = all(os.path.isfile(run_folder.results_path(path, m)) for m in methods)
  return "finished" if done and os.path.isfile(os.path.join(path, "table.md")) else "started"


def check_study_folder(study_dir: str, spec: Spec, cells: list[Cell], locked: bool = False) -> bool:
  """Raises UsageError unless ``study_dir`` may hold this study; returns whether it already does.

  It may when it does not exist, is empty (but for nnrl's lock), or is this study's folder:
  nnrl's marker in its ``study.json`` and nothing that nnrl did not write, each cell folder
  empty or the run of a cell of ``spec`` with that cell's settings (so a grown spec keeps the
  cells it shares with the old one; module docstring). Reads only; raises FolderInUse if a
  live study process holds it (unless ``locked``: this process holds the lock).
  """
  where = f"--out {study_dir!r}"
  if not _is_study(study_dir, where, locked):
    return False
  entries = set(os.listdir(study_dir)) - {run_folder.LOCK_FILE}
  by_name = {cell.name: cell for cell in cells}
  for name in sorted(entries):
    path = os.path.join(study_dir, name)
    if name == CELLS and os.path.isdir(path) and not os.path.islink(path):
      for inner in sorted(os.listdir(path)):
        _check_cell_folder(where, os.path.join(path, inner), inner, spec, by_name)
    elif name == JOBS and os.path.isdir(path) and not os.path.islink(path):
      continue
    elif not (os.path.isfile(path) and (name.removesuffix(run_folder.TMP_SUFFIX) in FILES
                                        or any(fnmatch.fnmatch(name.removesuffix(run_folder.TMP_SUFFIX), p) for p in FILE_PATTERNS))):
      raise UsageError(f"{where} holds {name!r}, which nnrl.study does not write: choose another --out")
  return True


def _is_study(study_dir: str, where: str, locked: bool) -> bool:
  """Whether ``study_dir`` holds a study (False: absent or empty); UsageError if it holds something else."""
  if os.path.lexists(study_dir) and not os.path.isdir(study_dir):
    raise UsageError(f"{where} exists and is not a folder")
  if not os.path.isdir(study_dir):
    return False
  if not locked:
    run_folder.RunLock(study_dir).check_free()
  entries = set(os.listdir(study_dir)) - {run_folder.LOCK_FILE}
  if not entries:
    return False
  if STUDY_FILE not in entries:
    raise UsageError(f"{where} is a non-empty folder that is not an nnrl study (no {STUDY_FILE}): nnrl will not "
                     "write into it; choose another --out")
  try:
    with open(os.path.join(study_dir, STUDY_FILE)) as f:
      record = json.load(f)
  except (OSError, ValueError) as error:
    raise UsageError(f"{where}: its {STUDY_FILE} cannot be read ({type(error).__name__}): it is not an nnrl study; "
                     "choose another --out") from None
  if not isinstance(record, dict) or record.get("format") != FORMAT:
    raise UsageError(f"{where}: its {STUDY_FILE} was not written by nnrl (no format {FORMAT!r}): choose another --out")
  return True


def check_staged_folder(study_dir: str, spec: Spec, stages: list[tuple[Stage, list[Cell]]],
                        locked: bool = False) -> bool:
  """:func:`check_study_folder` for a study in stages: its own files, and each stage's folder."""
  where = f"--out {study_dir!r}"
  if not _is_study(study_dir, where, locked):
    return False
  by_name = {stage.name: (stage, cells) for stage, cells in stages}
  for name in sorted(set(os.listdir(study_dir)) - {run_folder.LOCK_FILE}):
    path = os.path.join(study_dir, name)
    if name in by_name and os.path.isdir(path) and not os.path.islink(path):
      stage, cells = by_name[name]
      check_study_folder(path, spec.stage_spec(stage), cells)
    elif not (os.path.isfile(path) and name.removesuffix(run_folder.TMP_SUFFIX) in STAGED_FILES):
      raise UsageError(f"{where} holds {name!r}, which is neither a stage of this spec nor a file nnrl.study writes: "
                       "choose another --out")
  return True


def stage_started(study_dir: str, cells: list[Cell]) -> bool:
  """Whether any cell of a stage (in its folder ``study_dir``) has begun: a run folder with a config.json."""
  return any(cell_state(cell_dir(study_dir, cell), ()) != "new" for cell in cells)


def _check_cell_folder(where: str, path: str, name: str, spec: Spec, cells: dict[str, Cell]) -> None:
  shown = os.path.join(CELLS, name)
  if name not in cells or not os.path.isdir(path) or os.path.islink(path):
    raise UsageError(f"{where} holds {shown!r}, which is not a cell of this spec: choose another --out")
  entries = set(os.listdir(path)) - {run_folder.LOCK_FILE}
  if not entries:
    return
  problem = run_folder.nnrl_run_problem(path)
  if problem is not None:
    raise UsageError(f"{where}: {shown!r} is not an nnrl run ({problem}): nnrl will not write into it; "
                     "choose another --out")
  # The run in it must be the cell's: --resume would otherwise continue another run in its place.
  # A setting added since the run started is absent from its config.json: it ran with the default.
  source = os.path.join(path, run_folder.CONFIG_FILE)
  saved = config_to_json(TrainConfig(**json_settings(run_folder.load_config(path), source, require_all=False)))
  wanted = config_to_json(train_config(spec, cells[name].settings, path, f"{spec.path}: cell {name!r}"))
  for key, value in wanted.items():
    if key not in INVOCATION_SETTINGS + ("overwrite",) and saved.get(key) != value:
      raise UsageError(f"{where}: {shown!r} holds a run whose {key} is {json.dumps(saved.get(key))}, but the cell's "
                       f"is {json.dumps(value)}: it is not this cell's run; choose another --out")


def check_physics(spec: Spec, cells: list[Cell], study_dir: str) -> None:
  """The checks of ``python -m nnrl.train`` that need the physics and the machine, for every cell.

  ``nnrl.training.runner.Runner`` checks the MJCF (``env_model``, ``mjcf``) and that the run fits this
  machine's memory when it is built, and writes nothing; building one per cell here (a
  fraction of a second each) lets a bad cell be refused before the study writes anything.
  """
  from nnrl.settings.config import make_plan
  from nnrl.training.runner import Runner  # loads JAX and the physics: only for a spec that passed every other check
  from nnrl.studies.spec import train_config
  for cell in cells:
    where = f"{spec.path}: cell {cell.name!r}"
    try:
      Runner(make_plan(train_config(spec, cell.settings, cell_dir(study_dir, cell), where)), resuming=False)
    except UsageError as error:
      raise UsageError(f"{where}: {error}") from None


def start_study_folder(study_dir: str, spec: Spec, cells_folder: bool = True) -> tuple[run_folder.RunLock, list[str]]:
  """Creates the folder if needed, takes its lock, writes study.json; returns the lock, folders made.

  ``cells_folder``: make ``cells/`` too (a study in stages has none of its own: its stages do).
  """
  try:
    made = run_folder.make_folders(study_dir)
  except OSError as error:
    raise UsageError(f"--out {study_dir!r} cannot be created: {error.strerror or error}") from None
  lock = run_folder.RunLock(study_dir)
  try:
    lock.acquire("nnrl.study")
  except OSError as error:
    run_folder.remove_folders(made)
    error.filename = error.filename or lock.path  # a failed write() names no file
    raise
  except BaseException:
    run_folder.remove_folders(made)
    raise
  try:
    record = {"format": FORMAT, "spec": spec.normalised()}
    path = os.path.join(study_dir, STUDY_FILE)
    if not os.path.isfile(path):
      run_folder.write_json_atomic(path, record)
    else:
      with open(path) as f:
        if json.load(f) != record:  # a grown spec (check_study_folder kept only what still fits)
          run_folder.write_json_atomic(path, record)
          say(f"the spec changed since this study started: its cells that still fit are kept")
    if cells_folder:
      os.makedirs(os.path.join(study_dir, CELLS), exist_ok=True)
  except BaseException:
    lock.release()
    raise
  return lock, made


# The cell's process: `python -m nnrl.train ARGS` (runpy, as -m does), after asking the kernel
# for SIGKILL when the study process dies. Done in the child itself rather than in a
# preexec_fn: the study process has JAX's threads running (check_physics), and Python code
# between fork and exec in a multi-threaded process can deadlock.
# SIGINT and SIGTERM are unblocked first: a Ray worker, the parent of a cell on Ray, blocks SIGINT,
# and a child inherits its parent's mask. SIGUSR2 is ignored: Slurm sends it to every process of
# a job before its time limit (submitit's --signal), and its default would kill the cell on the
# spot; the job's handler passes it on as SIGINT instead (CellTask).
CELL_PROCESS = f"""\
import ctypes, os, runpy, signal, sys
signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGINT, signal.SIGTERM))
signal.signal(signal.SIGUSR2, signal.SIG_IGN)
if sys.platform.startswith("linux"):
  ctypes.CDLL(None, use_errno=True).prctl({PR_SET_PDEATHSIG}, {int(signal.SIGKILL)})
  if os.getppid() != int(sys.argv[1]):  # the study died before the request
    os._exit({128 + int(signal.SIGKILL)})
del sys.argv[1]
runpy.run_module("nnrl.train", run_name="__main__", alter_sys=True)
"""


class CellLoop:
  """Runs a study's cells one after another (module docstring)."""

  def __init__(self, spec: Spec, cells: list[Cell], study_dir: str, label: str = "", signum: int | None = None):
    """``label``: what the cells belong to, before "cell i/n" ("stage 'screen' "); ``signum``: a
    signal an earlier loop of the same study received (this one then runs nothing)."""
    self.spec, self.cells, self.study_dir, self.label = spec, cells, study_dir, label
    self.signal: int | None = signum
    self.finishing = False  # set while the report is written: a signal then stops at once
    self._child: subprocess.Popen | None = None

  def install(self) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
      signal.signal(sig, self._handle)

  def _handle(self, signum, frame) -> None:
    del frame
    first = self.signal is None
    self.signal = self.signal or signum
    if self._child is not None and self._child.poll() is None:
      self._child.send_signal(signum)
      if first:
        say(f"{signal.Signals(signum).name} received: the cell in progress saves a checkpoint and stops "
            "(send it again to stop it at once)")
    elif self.finishing:
      raise KeyboardInterrupt  # the report's files are written whole or not at all

  def run(self) -> int:
    """Every cell not yet finished; returns an exit code (0: every cell finished)."""
    total = len(self.cells)
    for index, cell in enumerate(self.cells, 1):
      if self.signal is not None:
        return self._interrupted(cell)
      path = cell_dir(self.study_dir, cell)
      state = cell_state(path, self.spec.methods)
      head = f"{self.label}cell {index}/{total} {cell.name!r}"
      if state == "finished":
        say(f"{head}: finished earlier, kept")
        continue
      args = train_command(self.spec, cell, self.study_dir, resume=state == "started")
      say(f"{head}: {'resuming' if state == 'started' else 'training'}: python -m nnrl.train {shlex.join(args)}")
      start = time.monotonic()
      code = self._train(args)
      if code == 0 or (code == EXIT_FAILED and cell_state(path, self.spec.methods) == "finished"):
        if code:
          say(f"{head}: trained, but its explanation failed (above); its scores are complete")
        say(f"{head}: finished in {time.monotonic() - start:.0f} s")
        continue
      return self._failed(head, cell, code)
    return 0

  def _train(self, args: list[str]) -> int:
    self._child = subprocess.Popen([sys.executable, "-c", CELL_PROCESS, str(os.getpid()), *args],
                                   start_new_session=True)
    if self.signal is not None:  # it came while the cell was starting: pass it on too
      self._child.send_signal(self.signal)
    try:
      return self._child.wait()
    finally:
      self._child = None

  def _interrupted(self, cell: Cell) -> int:
    say(f"interrupted (cell {cell.name!r} is not finished); run the same command again to continue")
    return 128 + self.signal

  def _failed(self, head: str, cell: Cell, code: int) -> int:
    if self.signal is not None:
      return self._interrupted(cell)
    study_code, message = cell_failure(head, code)
    say(message)
    return study_code


def cell_failure(head: str, code: int) -> tuple[int, str]:
  """The study's exit code and its line for a cell whose ``python -m nnrl.train`` exited with ``code``."""
  if code == EXIT_USAGE:
    return EXIT_USAGE, f"error: {head}: python -m nnrl.train refused its settings (the line above)"
  if code == EXIT_IO:
    return EXIT_IO, (f"error: {head}: a write failed (above); run the same command again to continue from its last "
                     "checkpoint")
  if code == EXIT_BUSY:
    return EXIT_BUSY, f"error: {head}: its folder is in use by another process (above)"
  if resumable(code):
    number = -code if code < 0 else code - 128
    return 128 + number, (f"{head}: stopped by {signal.Signals(number).name}; run the same command again to continue "
                          "from its last checkpoint")
  return EXIT_FAILED, f"error: {head}: python -m nnrl.train failed with exit code {code} (above)"


def resumable(code: int) -> bool:
  """Whether a cell that exited with ``code`` stopped rather than failed: a signal, or a failed write
  (a full disk, a lost mount); it continues from its last checkpoint when run again."""
  return code == EXIT_IO or code < 0 or code > 128


class CellTask:
  """One cell's ``python -m nnrl.train`` on whichever node runs it: the body of a Ray task or a Slurm job.

  Picklable (Ray and submitit send it to the node). What it runs is decided when it starts, from
  the cell's folder as it is then: a new cell trains, a started one resumes and a finished one is
  left alone (exit 0), so a task retried, requeued or submitted twice never starts a cell afresh
  over its checkpoints. The cell is :data:`CELL_PROCESS`, a child of the task's process (killed
  when that dies), in ``cwd``: the study's working folder, the same path on every node. An
  exception raised in the task while the cell runs (Ray's cancel raises KeyboardInterrupt,
  submitit's handlers of a time limit or a preemption raise too) is passed on as SIGINT first:
  the cell saves a checkpoint and stops, then the exception goes on.
  """

  def __init__(self, spec: Spec, cell: Cell, study_dir: str, cwd: str):
    self.path, self.methods, self.cwd = cell_dir(study_dir, cell), spec.methods, cwd
    self.fresh = train_command(spec, cell, study_dir, resume=False)
    self.resume = train_command(spec, cell, study_dir, resume=True)

  def __call__(self) -> int:
    """Runs the cell; returns nnrl.train's exit code."""
    state = cell_state(os.path.join(self.cwd, self.path), self.methods)
    if state == "finished":
      return 0
    args = self.resume if state == "started" else self.fresh
    child = subprocess.Popen([sys.executable, "-c", CELL_PROCESS, str(os.getpid()), *args], cwd=self.cwd,
                             start_new_session=True)
    try:
      return _wait(child)
    except BaseException:
      if child.poll() is None:
        child.send_signal(signal.SIGINT)
        _wait(child)
      raise


def _wait(child: subprocess.Popen) -> int:
  """``child.wait()`` that lets this thread's pending exceptions in (Ray's cancel sets one; a blocking wait never
  returns to Python to see it)."""
  while (code := child.poll()) is None:
    time.sleep(0.2)
  return code
