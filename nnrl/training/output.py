"""Which folder a run may take, and taking it: a new run, a resumed one, an overwritten one.

:func:`resolve` turns a command line into a plan and checks its folder before anything is
written; :func:`open_folder` checks again under the folder's lock (another process may have
written there meanwhile), then writes ``config.json``. What config.json records, and the check
that a resumed run still matches it, are the run folder's (``nnrl.runs.record``). ``--overwrite``
replaces only a folder that is provably an nnrl run (``nnrl.runs.run_folder.nnrl_run_problem``).
"""

import contextlib
import dataclasses
import os

from nnrl.runs import record, run_folder
from nnrl.settings.config import INVOCATION_SETTINGS, Plan, TrainConfig, UsageError, config_from_json, make_plan


def resolve(config: TrainConfig) -> tuple[Plan, bool]:
  """The plan of a command line, and whether it resumes a run; checks the folder first.

  With ``--resume`` the run's own config.json wins, except for what belongs to this
  invocation (progress bar, processes). A run folder that holds no checkpoint yet (a run
  that died while compiling) resumes from the beginning. Without ``--resume`` the output
  folder must be new, empty, or (with ``--overwrite``) provably an nnrl run. The same checks
  run again under the folder's lock before anything is written (nnrl.training.runner).
  """
  if config.resume is not None:
    run_dir = config.resume
    run_folder.RunLock(run_dir).check_free()  # another process's folder: refuse at once
    try:
      saved = run_folder.load_config(run_dir)
    except (OSError, ValueError) as error:
      raise UsageError(f"--resume {run_dir!r}: {error}") from None
    source = os.path.join(run_dir, run_folder.CONFIG_FILE)
    invocation = {k: getattr(config, k) for k in INVOCATION_SETTINGS if k not in ("out", "resume")}
    resumed = dataclasses.replace(config_from_json(saved, source), out=run_dir, resume=run_dir, **invocation)
    try:
      plan = make_plan(resumed)
    except UsageError as error:
      raise UsageError(f"{source}: {error}") from None
    record.check_agrees_with_record(plan, saved.get("plan"), source)
    return plan, True
  plan = make_plan(config)
  if config.process_id > 0:
    return plan, False  # the folder is process 0's to check and write
  if not os.path.lexists(plan.out):
    _check_creatable(plan.out)
  elif not os.path.isdir(plan.out):
    raise UsageError(f"--out {plan.out!r} exists and is not a folder")
  else:
    run_folder.RunLock(plan.out).check_free()
    check_output_folder(plan.out, config.overwrite)
  return plan, False


def check_output_folder(out: str, overwrite: bool) -> bool:
  """Raises UsageError unless the existing folder ``out`` may take a new run.

  It may when it is empty (but for nnrl's lock), or when it is provably an nnrl run and
  ``overwrite`` is set. Returns whether it holds a run, to be replaced.
  """
  entries = set(os.listdir(out)) - {run_folder.LOCK_FILE}
  if run_folder.CONFIG_FILE not in entries:
    if entries:
      raise UsageError(f"--out {out!r} is a non-empty folder that is not an nnrl run: choose another --out")
    return False
  problem = run_folder.nnrl_run_problem(out)
  if problem is not None:
    raise UsageError(f"--out {out!r} is not an nnrl run ({problem}): nnrl will not replace it; choose another --out")
  if not overwrite:
    raise UsageError(f"--out {out!r} already holds a run: pass --resume {out} to continue it, "
                     "--overwrite to replace it, or another --out")
  return True


def open_folder(plan: Plan, resuming: bool, summary: dict) -> run_folder.RunLock:
  """Creates (or checks) the run folder and takes its lock; writes config.json for a new run.

  Args:
    plan: the run's plan.
    resuming: whether the folder holds the run being resumed.
    summary: the derived plan to record in config.json under "plan".

  Returns:
    The lock, held; the caller releases it. On failure nothing this call created is left.
  """
  created = [] if resuming else _make_folders(plan.out)
  lock = run_folder.RunLock(plan.out)
  try:
    lock.acquire("nnrl.train")
  except run_folder.FolderInUse:
    run_folder.remove_folders(created)
    raise
  except OSError as error:
    run_folder.remove_folders(created)
    raise UsageError(f"--out {plan.out!r}: cannot write there ({error.strerror})") from None
  try:
    if not resuming:
      # Checked again under the lock: another process may have written it meanwhile.
      if check_output_folder(plan.out, plan.config.overwrite):
        run_folder.clear_run(plan.out)
      record.write_config(plan.out, plan.config, summary)
  except BaseException:
    lock.release()
    if not os.path.exists(os.path.join(plan.out, run_folder.CONFIG_FILE)):
      with contextlib.suppress(OSError):
        os.remove(lock.path)
      run_folder.remove_folders(created)
    raise
  return lock


def _check_creatable(path: str) -> None:
  """Raises UsageError if the missing folder ``path`` cannot be made, as far as the path tells.

  ``os.stat`` gives the kernel's verdict on the path without creating anything: a component
  that is a file (Not a directory), a name over the file system's limit (File name too long),
  a parent that cannot be searched. The folder is made later, under its lock
  (:func:`open_folder`), and what only trying can tell (an immutable parent) surfaces there, in
  the same words. Here it costs nothing: the command line has not loaded JAX yet.
  """
  try:
    os.stat(path)
  except FileNotFoundError:
    pass
  except OSError as error:
    raise UsageError(f"--out {path!r} cannot be created: {error.strerror}") from None


def _make_folders(path: str) -> list[str]:
  try:
    return run_folder.make_folders(path)
  except OSError as error:
    raise UsageError(f"--out {path!r} cannot be created: {error.strerror}"
                     + (f" ({error.filename})" if error.filename and error.filename != path else "")) from None
