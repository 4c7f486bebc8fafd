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
"""

import contextlib
import os
import struct
import time
from collections.abc import Iterable

from tensorboardX.proto import event_pb2
from tensorboardX.record_writer import RecordWriter
from tensorboardX.summary import scalar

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


def read_points(folder: str) -> list[tuple[str, int, float]]:
  """Every (tag, step, value) point of the event files in ``folder``, file by file (for tests)."""
  points = []
  for name in sorted(os.listdir(folder)):
    with open(os.path.join(folder, name), "rb") as f:
      data = f.read()
    offset = 0
    while offset < len(data):
      length = struct.unpack("Q", data[offset:offset + 8])[0]
      event = event_pb2.Event.FromString(data[offset + 12:offset + 12 + length])
      offset += 12 + length + 4
      for value in event.summary.value:
        points.append((value.tag, event.step, value.simple_value))
  return points
