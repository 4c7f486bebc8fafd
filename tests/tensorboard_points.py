"""Reads back the TensorBoard event files nnrl writes (a test helper, not part of nnrl)."""

import os
import struct

from tensorboardX.proto import event_pb2


def read_points(folder: str) -> list[tuple[str, int, float]]:
  """Every (tag, step, value) point of the event files in ``folder``, file by file."""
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
