"""Checkpoints of a whole training state, for runs that survive interruption and failing disks.

A method's checkpoints are files ``runs/<name>/checkpoints/<method>/<step>.msgpack``, the
step being the number of chunks done. Each holds the vmapped state of an agent
(``nnrl.agents``): parameters, optimiser states, env states, keys, counters and the episode
log, so a resumed run continues bit for bit where it stopped. The tree is stored as a flat
``{path: array}`` dict (``jax.tree_util.keystr`` paths) and rebuilt against the structure of
a fresh state, so any pytree JAX knows is covered.

Deliberately not orbax: on a failing disk its writes fail in writer threads and in
TensorStore, which log tracebacks, raise ``ValueError`` rather than ``OSError``, and print
asyncio errors after the fact; the promise here is one line and a clean stop. A state of a few
MB of host arrays needs no more than ``flax.serialization``'s msgpack and an atomic rename:
a save is written to a temporary file, synced, and renamed, so a killed process or a full disk
never leaves half a checkpoint, and the ones already written stay as they were.
"""

import os
from typing import Any

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from nnrl.runs.run_folder import write_atomic

SUFFIX = ".msgpack"


class CheckpointError(ValueError):
  """A checkpoint folder that cannot be read back."""


def _flat(tree: Any) -> dict[str, np.ndarray]:
  leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
  return {jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def _unflat(flat: dict[str, Any], like: Any) -> Any:
  leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
  rebuilt = []
  for path, leaf in leaves:
    value = np.asarray(flat[jax.tree_util.keystr(path)])
    if value.shape != tuple(leaf.shape) or value.dtype != leaf.dtype:
      raise ValueError(f"{jax.tree_util.keystr(path)} is {value.dtype}{list(value.shape)}, "
                       f"expected {leaf.dtype}{list(leaf.shape)}")
    rebuilt.append(jnp.asarray(value))
  return jax.tree_util.tree_unflatten(treedef, rebuilt)


def save_tree(path: str, tree: Any) -> None:
  """Saves a pytree of arrays (host copies) to one msgpack file, atomically."""
  write_atomic(path, flax.serialization.msgpack_serialize(_flat(jax.device_get(tree))))


def load_flat(path: str) -> dict[str, np.ndarray]:
  """The ``{path: array}`` dict of a file written by :func:`save_tree`; ValueError if unreadable."""
  with open(path, "rb") as f:
    data = f.read()
  try:
    flat = flax.serialization.msgpack_restore(data)
  except Exception as error:  # msgpack raises several kinds; all mean "unreadable"
    raise ValueError(f"not a readable msgpack file ({type(error).__name__})") from None
  if not isinstance(flat, dict):
    raise ValueError("not a checkpoint")
  return flat


class Checkpointer:
  """Saves and restores the training state of one method.

  Args:
    directory: ``runs/<name>/checkpoints/<method>``.
    max_to_keep: how many recent checkpoints stay on disk.
  """

  def __init__(self, directory: str, max_to_keep: int = 2):
    self.directory = os.path.abspath(directory)
    self.max_to_keep = max_to_keep

  def steps(self) -> list[int]:
    """The committed checkpoints, oldest first."""
    if not os.path.isdir(self.directory):
      return []
    names = (n[:-len(SUFFIX)] for n in os.listdir(self.directory) if n.endswith(SUFFIX))
    return sorted(int(n) for n in names if n.isdigit())

  def latest_step(self) -> int | None:
    steps = self.steps()
    return steps[-1] if steps else None

  def _path(self, step: int) -> str:
    return os.path.join(self.directory, f"{step:08d}{SUFFIX}")

  def save(self, step: int, state: Any) -> None:
    """Writes ``state`` (host copies: it resumes on any device layout) as checkpoint ``step``.

    Raises:
      OSError: the write failed; the checkpoints already committed are untouched.
    """
    os.makedirs(self.directory, exist_ok=True)
    save_tree(self._path(step), state)
    for old in self.steps()[:-self.max_to_keep]:
      os.remove(self._path(old))

  def restore(self, like: Any, step: int | None = None) -> tuple[int, Any]:
    """Restores the latest (or given) checkpoint into the structure of ``like``.

    Args:
      like: a state (or ``jax.eval_shape`` of one) with the right structure.
      step: which checkpoint; the latest by default.

    Returns:
      (step, state).

    Raises:
      CheckpointError: no checkpoint, or one that cannot be read.
    """
    step = self.latest_step() if step is None else step
    if step is None:
      raise CheckpointError(f"no checkpoint in {self.directory}")
    try:
      return step, _unflat(load_flat(self._path(step)), like)
    except (OSError, ValueError, KeyError) as error:
      summary = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
      raise CheckpointError(f"checkpoint {step} in {self.directory} is corrupt or incompatible: {summary}") from None
