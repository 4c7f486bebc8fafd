"""A training run's folder: its layout, its owner, and how it is written.

A run folder ``runs/<name>/`` holds only what nnrl writes::

  config.json              the settings (nnrl.settings.config.TrainConfig), the plan, and the
                           format marker FORMAT that makes the folder provably nnrl's
  .lock                    the lock of the one process working in the folder (its PID)
  metrics/<method>.csv     one row per training episode and seed
  tensorboard/<method>/run_<k>/   TensorBoard event files, one per checkpoint interval
  table.md, table.csv      the paper's Table 1 for this run, beside the paper's values
  training.png             the paper's Figure 1 for this run
  params/<method>.msgpack  trained parameters (flax msgpack), every leaf with a leading
                           run axis [R, ...]: {"actor", "critic"} for PPO; {"q", "target"}
                           and, when dueling, {"value", "target_value"} for a DQN
  results/<method>.json    per-run scores; written last, so it marks a finished method
  checkpoints/<method>/    the full training state, for --resume (nnrl.training.checkpoint)
  explain/                 figures and numbers written by nnrl.explain
  videos/                  videos written by nnrl.render

``--overwrite`` replaces a folder only if it is provably an nnrl run (:func:`nnrl_run_problem`
finds nothing else in it) and removes only those entries. One process works in a folder at a
time (:class:`RunLock`, an ``fcntl`` lock that the kernel releases when its process dies).
Every file is written through a temporary file and a rename, so a failed write leaves the
previous version, never half a file.
"""

import contextlib
import fcntl
import fnmatch
import io
import json
import os
import shutil
from typing import Any

FORMAT = "nnrl-run/2"  # config.json's "format": the marker of a folder nnrl wrote
CONFIG_FILE = "config.json"
LOCK_FILE = ".lock"
TMP_SUFFIX = ".tmp"
PARAMS_SUFFIX = ".msgpack"

# What nnrl writes: top-level entries, and for each folder the names of its entries.
FILES = (CONFIG_FILE, LOCK_FILE, "table.md", "table.csv", "training.png")
FOLDERS = {
    "metrics": ("*.csv",),
    "results": ("*.json",),
    "explain": ("*.png", "explain.json", "explain.md"),
    "videos": ("*.mp4", "*.gif"),
    # One folder per method; below it, the checkpoints' and TensorBoard's own layouts.
    "params": ("*.msgpack",),
    "checkpoints": ("*/",),
    "tensorboard": ("*/",),
}


class FolderInUse(RuntimeError):
  """Another live process holds the run folder's lock."""


def results_path(run_dir: str, method: str) -> str:
  """``results/<method>.json``: written last, so its presence marks a finished method."""
  return os.path.join(run_dir, "results", f"{method}.json")


def is_nnrl_config(data: Any) -> bool:
  return isinstance(data, dict) and data.get("format") == FORMAT


def nnrl_run_problem(run_dir: str) -> str | None:
  """Why ``run_dir`` is not provably an nnrl run folder (None if it is one).

  It is one when its config.json carries nnrl's format marker and every entry, at the top
  and in nnrl's own folders, is one that nnrl writes (a leftover ``*.tmp`` of an interrupted
  write included).
  """
  try:
    with open(os.path.join(run_dir, CONFIG_FILE)) as f:
      data = json.load(f)
  except FileNotFoundError:
    return f"it has no {CONFIG_FILE}"
  except (OSError, ValueError) as error:
    return f"its {CONFIG_FILE} cannot be read ({type(error).__name__})"
  if not is_nnrl_config(data):
    return f"its {CONFIG_FILE} was not written by nnrl (no format {FORMAT!r})"
  for name in sorted(os.listdir(run_dir)):
    path = os.path.join(run_dir, name)
    if name in FOLDERS and os.path.isdir(path) and not os.path.islink(path):
      for inner in sorted(os.listdir(path)):
        entry = inner + ("/" if os.path.isdir(os.path.join(path, inner)) else "")
        if not any(fnmatch.fnmatch(entry.removesuffix(TMP_SUFFIX), p) for p in FOLDERS[name]):
          return f"it holds {os.path.join(name, entry)!r}, which nnrl does not write"
    elif not (name.removesuffix(TMP_SUFFIX) in FILES and os.path.isfile(path)):
      return f"it holds {name!r}, which nnrl does not write"
  return None


def clear_run(run_dir: str) -> None:
  """Removes an nnrl run's entries (not its lock), for ``--overwrite``; checks first."""
  problem = nnrl_run_problem(run_dir)
  if problem is not None:
    raise ValueError(f"{run_dir!r} is not an nnrl run: {problem}")
  for name in os.listdir(run_dir):
    if name == LOCK_FILE:
      continue
    path = os.path.join(run_dir, name)
    if os.path.isdir(path):
      shutil.rmtree(path)
    else:
      os.remove(path)


def make_folders(path: str) -> list[str]:
  """Creates ``path`` and its missing parents; returns the folders created, outermost first.

  Raises OSError as ``os.makedirs`` does, after removing what it had created.
  """
  missing, head = [], os.path.abspath(path)
  while not os.path.lexists(head):
    missing.append(head)
    head = os.path.dirname(head)
  missing.reverse()
  try:
    for folder in missing:
      os.mkdir(folder)
  except OSError:
    remove_folders(missing)
    raise
  return missing


def remove_folders(folders: list[str]) -> None:
  """Removes folders that :func:`make_folders` created, innermost first, if still empty."""
  for folder in reversed(folders):
    with contextlib.suppress(OSError):
      os.rmdir(folder)


class RunLock:
  """The exclusive lock of a run folder, held from before the first write to the end.

  ``acquire`` takes an ``fcntl.flock`` on ``<folder>/.lock`` without waiting and writes this
  process's PID there. The kernel drops the lock when its process ends, however it ends, so a
  crashed run's folder is taken over by the next process at once.
  """

  def __init__(self, folder: str):
    self.folder = folder
    self.path = os.path.join(folder, LOCK_FILE)
    self._fd: int | None = None

  def acquire(self, command: str) -> "RunLock":
    fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
      fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      holder = os.read(fd, 200)
      os.close(fd)
      raise self._in_use(holder) from None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()} {command}\n".encode())
    self._fd = fd
    return self

  def check_free(self) -> None:
    """Raises FolderInUse if a live process holds the lock; takes nothing and writes nothing."""
    try:
      fd = os.open(self.path, os.O_RDONLY)
    except OSError:
      return  # no lock file (or an unreadable one: acquire will say)
    try:
      fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
      raise self._in_use(os.read(fd, 200)) from None
    finally:
      os.close(fd)  # closing drops a lock taken here

  def _in_use(self, holder: bytes) -> FolderInUse:
    pid, _, what = (holder.decode(errors="replace").strip() or "another process").partition(" ")
    return FolderInUse(f"{self.folder!r} is in use by process {pid}" + (f" ({what})" if what else "")
                       + ": wait for it to end, or choose another folder")

  def release(self) -> None:
    if self._fd is not None:
      fcntl.flock(self._fd, fcntl.LOCK_UN)
      os.close(self._fd)
      self._fd = None


def write_atomic(path: str, data: str | bytes) -> None:
  """Writes ``data`` through a synced temporary file and a rename: never a half-written file.

  Raises:
    OSError: naming ``path``; the temporary file is removed and ``path`` is unchanged.
  """
  tmp = path + TMP_SUFFIX
  try:
    with open(tmp, "wb" if isinstance(data, bytes) else "w") as f:
      f.write(data)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except OSError as error:
    with contextlib.suppress(OSError):
      os.remove(tmp)
    error.filename = error.filename or path  # a failed write() names no file
    raise


def save_figure(figure, path: str, **savefig_kwargs) -> None:
  """Saves a matplotlib figure as PNG through :func:`write_atomic` (a failed write names ``path``)."""
  buffer = io.BytesIO()
  figure.savefig(buffer, format="png", **savefig_kwargs)
  write_atomic(path, buffer.getvalue())


def write_json_atomic(path: str, data: Any) -> None:
  write_atomic(path, json.dumps(data, indent=2))


def params_path(run_dir: str, method: str) -> str:
  return os.path.join(run_dir, "params", f"{method}{PARAMS_SUFFIX}")


def save_params(run_dir: str, method: str, params: dict[str, Any]) -> None:
  """Saves an agent's ``saved_params`` (nested dicts of arrays, leading run axis).

  PPO saves ``{"actor", "critic"}``; a DQN ``{"q", "target"}``, with ``{"value",
  "target_value"}`` when dueling (``nnrl.agents.base.Agent.saved_params``).

  The file is ``flax.serialization`` msgpack of host (numpy) copies, so a run trained
  sharded over several devices loads anywhere, with or without nnrl:
  ``flax.serialization.msgpack_restore(open(path, "rb").read())``.
  """
  import flax.serialization
  import jax
  os.makedirs(os.path.dirname(params_path(run_dir, method)), exist_ok=True)
  write_atomic(params_path(run_dir, method), flax.serialization.msgpack_serialize(jax.device_get(params)))


def load_params(run_dir: str, method: str) -> dict[str, Any]:
  """Loads the trained parameters of one method of a run (numpy leaves, leading run axis)."""
  import flax.serialization
  path = params_path(run_dir, method)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"no trained parameters for method {method!r} in {run_dir!r} (looked in {path})")
  with open(path, "rb") as f:
    return flax.serialization.msgpack_restore(f.read())


def load_config(run_dir: str) -> dict[str, Any]:
  """Reads a run's ``config.json``; raises FileNotFoundError or ValueError (one line)."""
  path = os.path.join(run_dir, CONFIG_FILE)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{run_dir!r} is not an nnrl run folder: {CONFIG_FILE} is missing")
  try:
    with open(path) as f:
      data = json.load(f)
  except (ValueError, UnicodeDecodeError) as error:
    raise ValueError(f"{path!r} is not valid JSON ({error})") from None
  if not is_nnrl_config(data):
    raise ValueError(f"{path!r} was not written by this version of nnrl (no format {FORMAT!r})")
  return data
