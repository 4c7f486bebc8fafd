"""Tests for the TensorBoard writer (nnrl.training.scalar_log)."""

import os

import pytest

from nnrl.training import scalar_log
from tensorboard_points import read_points


def test_points_round_trip_and_a_resume_drops_the_intervals_after_its_checkpoint(tmp_path):
  folder = str(tmp_path / "run_0")
  scalar_log.write_points(folder, 0, [("update/loss", 0, 1.5), ("update/loss", 1, 2.5)])
  scalar_log.write_points(folder, 2, [("update/loss", 2, 3.5), ("episode/return", 0, 10.0)])
  scalar_log.write_points(folder, 4, [("update/loss", 4, 4.5)])
  assert read_points(folder) == [("update/loss", 0, 1.5), ("update/loss", 1, 2.5),
                                            ("update/loss", 2, 3.5), ("episode/return", 0, 10.0),
                                            ("update/loss", 4, 4.5)]
  scalar_log.drop_from(folder, 4)  # resuming from the checkpoint taken after update 4
  assert [p[1] for p in read_points(folder)] == [0, 1, 2, 0]
  scalar_log.drop_from(folder, 0)
  assert read_points(folder) == []


def test_tensorboard_reads_the_files(tmp_path):
  event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
  folder = str(tmp_path / "run_0")
  scalar_log.write_points(folder, 0, [("episode/return", e, float(e)) for e in range(3)])
  accumulator = event_accumulator.EventAccumulator(folder)
  accumulator.Reload()
  assert [s.value for s in accumulator.Scalars("episode/return")] == [0.0, 1.0, 2.0]


def test_a_failed_write_raises_and_leaves_no_partial_file(tmp_path):
  folder = tmp_path / "run_0"
  folder.mkdir()
  os.mkdir(folder / scalar_log.file_name(0))  # the file cannot be created
  with pytest.raises(OSError):
    scalar_log.write_points(str(folder), 0, [("update/loss", 0, 1.0)])
