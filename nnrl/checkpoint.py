"""Checkpoints of a whole training state, for runs that survive interruption.

A method's checkpoints live in ``runs/<name>/checkpoints/<method>/<step>/``,
written by orbax's ``CheckpointManager`` (each step is written to a temporary
folder and renamed when complete, so a killed process never leaves a
half-written step behind). The step is the number of chunks done. The state is
the vmapped :class:`nnrl.ppo.TrainState`: parameters, optimiser states, env
states, keys, counters and the episode log, so a resumed run continues
bit-for-bit where it stopped.

orbax refuses zero-size arrays, which MJX's ``Data`` has (e.g. ``act`` for a
model without activations), so the tree is stored as a flat ``{path: leaf}``
dict of its non-empty leaves and rebuilt against the structure of a fresh state.
"""

import os
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp


class CheckpointError(ValueError):
  """A checkpoint folder that cannot be read back."""


def _flat(tree: Any) -> dict[str, Any]:
  leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
  return {jax.tree_util.keystr(path): leaf for path, leaf in leaves if leaf.size}


def _unflat(flat: dict[str, Any], like: Any) -> Any:
  leaves, treedef = jax.tree_util.tree_flatten_with_path(like)
  rebuilt = [flat[jax.tree_util.keystr(path)] if leaf.size else jnp.zeros(leaf.shape, leaf.dtype)
             for path, leaf in leaves]
  return jax.tree_util.tree_unflatten(treedef, rebuilt)


class Checkpointer:
  """Saves and restores the training state of one method.

  Args:
    directory: ``runs/<name>/checkpoints/<method>``.
    max_to_keep: how many recent checkpoints stay on disk.
  """

  def __init__(self, directory: str, max_to_keep: int = 2):
    self.directory = os.path.abspath(directory)
    self._manager = ocp.CheckpointManager(
        self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=False))

  def latest_step(self) -> int | None:
    return self._manager.latest_step() if os.path.isdir(self.directory) else None

  def save(self, step: int, state: Any) -> None:
    """Writes ``state`` as checkpoint ``step`` and waits until it is committed."""
    os.makedirs(self.directory, exist_ok=True)
    # Host copies: a checkpoint of a sharded run resumes on any device layout.
    self._manager.save(step, args=ocp.args.StandardSave(jax.device_get(_flat(state))), force=True)
    self._manager.wait_until_finished()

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
    target = {k: jax.ShapeDtypeStruct(v.shape, v.dtype) for k, v in _flat(like).items()}
    try:
      flat = self._manager.restore(step, args=ocp.args.StandardRestore(target))
    except Exception as error:  # orbax raises many kinds; all mean "unreadable"
      summary = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
      raise CheckpointError(f"checkpoint {step} in {self.directory} is corrupt or incompatible: {summary}") from None
    return step, _unflat(flat, like)

  def close(self) -> None:
    self._manager.close()
