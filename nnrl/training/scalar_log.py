"""TensorBoard scalars, written synchronously, one event file per checkpoint interval.

Deliberately not ``tensorboardX.SummaryWriter``: it writes from a background thread, and when
a write fails (a full disk, a file-size limit) that thread dies and the trainer blocks on its
queue forever, deaf to SIGTERM. Here the main thread writes the records itself with
tensorboardX's own ``RecordWriter`` and event protos, so a write error is an ``OSError`` at
once, where the trainer can report it.

Exactly once, across crashes: the points of a checkpoint interval go into their own file
``events.out.tfevents.<first update, 10 digits>.nnrl``, flushed and closed *before* the
checkpoint that ends the interval is saved. A resume from a checkpoint first removes the
files that begin at or after it (:func:`drop_from`): points of an interval whose checkpoint
was never committed. Nothing written before a checkpoint is lost and nothing is written twice.

:class:`PointBuffer` collects one method's points between checkpoints: every applied update's
metrics (``update/<name>``) and every logged episode's return and CHOSEN column
(``episode/return``, ``episode/chosen_action_probability``: for a DQN the share of greedy
actions, under the PPO name so that TensorBoard draws every method on one chart).
"""

import contextlib
import os
import time
from collections.abc import Iterable

import numpy as np
from tensorboardX.proto import event_pb2
from tensorboardX.record_writer import RecordWriter
from tensorboardX.summary import scalar

from nnrl.episode_log import CHOSEN, RETURN

_PREFIX = "events.out.tfevents."
_SUFFIX = ".nnrl"


def file_name(first_update: int) -> str:
  return f"{_PREFIX}{first_update:010d}{_SUFFIX}"


def write_points(folder: str, first_update: int, points: Iterable[tuple[str, int, float]]) -> None:
  """Writes (tag, step, value) points as one event file in ``folder`` and syncs it to disk.

  Raises:
    OSError: the folder or the file cannot be written (the partial file is removed).
  """
  os.makedirs(folder, exist_ok=True)
  path = os.path.join(folder, file_name(first_update))
  writer = RecordWriter(path)
  try:
    now = time.time()
    writer.write(event_pb2.Event(wall_time=now, file_version="brain.Event:2").SerializeToString())
    for tag, step, value in points:
      writer.write(event_pb2.Event(wall_time=now, step=int(step),
                                   summary=scalar(tag, float(value))).SerializeToString())
    writer.flush()
  except OSError as error:
    with contextlib.suppress(OSError):
      writer.close()
      os.remove(path)
    error.filename = error.filename or path
    raise
  writer.close()


def drop_from(folder: str, update: int) -> None:
  """Removes the event files of intervals that begin at ``update`` or later (module docstring)."""
  if not os.path.isdir(folder):
    return
  for name in os.listdir(folder):
    if name.startswith(_PREFIX) and name.endswith(_SUFFIX):
      first = name[len(_PREFIX):-len(_SUFFIX)]
      if first.isdigit() and int(first) >= update:
        os.remove(os.path.join(folder, name))


class PointBuffer:
  """TensorBoard points of one method's runs, written at each checkpoint (module docstring).

  Args:
    folders: one folder per run (``tensorboard/<method>/run_<k>/``).
    enabled: whether this process writes (only the first process of a several-process run).
    update, episodes: [R] the runs' update and episode counters when training starts or
      resumes; points from there on belong to the next checkpoint.
    max_episodes: the log's length (``config.episodes``).
  """

  def __init__(self, folders: list[str], enabled: bool, update: np.ndarray, episodes: np.ndarray,
               max_episodes: int):
    self.folders, self.enabled = folders, enabled
    self.first_update = update.copy()
    self.logged_episodes = np.minimum(episodes, max_episodes)
    self.points: list[list] = [[] for _ in self.folders]
    if self.enabled:  # points past the checkpoint being resumed belong to no checkpoint
      for folder, first in zip(self.folders, self.first_update):
        drop_from(folder, int(first))

  def add_updates(self, last_update: np.ndarray, metrics) -> None:
    """A chunk's applied updates (metrics leaves [R, U]; ``last_update`` [R] after the chunk)."""
    # A metric an agent leaves None (the distillation terms without a teacher) is not logged.
    names = [n for n in metrics._fields if n != "applied" and getattr(metrics, n) is not None]
    for i, points in enumerate(self.points):
      count = len(metrics.applied[i])
      for j, update in enumerate(last_update[i] - count + np.arange(count)):
        if metrics.applied[i, j]:
          points.extend((f"update/{n}", int(update), float(getattr(metrics, n)[i, j])) for n in names)

  def flush(self, update: np.ndarray, episodes: np.ndarray, episode_log: np.ndarray) -> None:
    """Writes the points since the last flush, the new episodes' too; call before a checkpoint.

    Args:
      update, episodes: [R] the counters now; episode_log: [R, E, F] the logs now.
    """
    if not self.enabled:
      return
    episodes = np.minimum(episodes, episode_log.shape[1])
    for i, folder in enumerate(self.folders):
      log = episode_log[i]
      for episode in range(self.logged_episodes[i], episodes[i]):
        self.points[i].append(("episode/return", episode, log[episode, RETURN]))
        self.points[i].append(("episode/chosen_action_probability", episode, log[episode, CHOSEN]))
      write_points(folder, int(self.first_update[i]), self.points[i])
    self.first_update, self.logged_episodes = update.copy(), episodes
    self.points = [[] for _ in self.folders]
