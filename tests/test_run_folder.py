"""Tests for the run folder (nnrl.runs.run_folder): whose folder it is, its lock, atomic writes."""

import json
import os
import subprocess
import sys
import time

import pytest

from nnrl.runs import run_folder


def _nnrl_run(path, **extra):
  path.mkdir(parents=True)
  (path / "config.json").write_text(json.dumps({"format": run_folder.FORMAT, "methods": ["asga"], **extra}))
  for folder in ("metrics", "results", "params", "explain"):
    (path / folder).mkdir()
  (path / "metrics" / "asga.csv").write_text("run,seed\n")
  (path / "results" / "asga.json").write_text("{}")
  (path / "params" / "asga.msgpack").write_bytes(b"\x80")
  (path / "explain" / "part_based.png").write_bytes(b"png")
  (path / "checkpoints" / "asga").mkdir(parents=True)
  (path / "checkpoints" / "asga" / "00000001.msgpack").write_bytes(b"\x80")
  (path / "table.md").write_text("|")
  (path / ".lock").write_text("1 nnrl.train\n")
  return path


def test_an_nnrl_run_is_recognised(tmp_path):
  assert run_folder.nnrl_run_problem(str(_nnrl_run(tmp_path / "run"))) is None


@pytest.mark.parametrize("change, problem", [
    (lambda p: (p / "config.json").write_text('{"name": "app"}'), "was not written by nnrl"),
    (lambda p: (p / "config.json").write_text("{oops"), "cannot be read"),
    (lambda p: (p / "config.json").unlink(), "has no config.json"),
    (lambda p: (p / "thesis.tex").write_text("draft"), "'thesis.tex', which nnrl does not write"),
    (lambda p: (p / "src").mkdir(), "'src', which nnrl does not write"),
    (lambda p: (p / "metrics" / "notes.txt").write_text("x"), "'metrics/notes.txt'"),
    (lambda p: (p / "params" / "mine").mkdir(), "'params/mine/'"),
    (lambda p: (p / "table.md").unlink() or (p / "table.md").mkdir(), "'table.md'"),
])
def test_anything_else_makes_it_not_an_nnrl_run(tmp_path, change, problem):
  path = _nnrl_run(tmp_path / "run")
  change(path)
  found = run_folder.nnrl_run_problem(str(path))
  assert found is not None and problem in found, found


def test_clear_run_removes_only_nnrl_entries_and_refuses_otherwise(tmp_path):
  path = _nnrl_run(tmp_path / "run")
  run_folder.clear_run(str(path))
  assert os.listdir(path) == [".lock"]
  other = _nnrl_run(tmp_path / "other")
  (other / "thesis.tex").write_text("draft")
  with pytest.raises(ValueError, match="thesis.tex"):
    run_folder.clear_run(str(other))
  assert (other / "thesis.tex").read_text() == "draft" and (other / "metrics" / "asga.csv").exists()


def test_make_folders_creates_parents_and_removes_them_on_failure(tmp_path):
  created = run_folder.make_folders(str(tmp_path / "a" / "b" / "c"))
  assert created == [str(tmp_path / "a"), str(tmp_path / "a" / "b"), str(tmp_path / "a" / "b" / "c")]
  run_folder.remove_folders(created)
  assert not (tmp_path / "a").exists()
  (tmp_path / "file").write_text("x")
  with pytest.raises(OSError):
    run_folder.make_folders(str(tmp_path / "file" / "y"))  # not under a file
  with pytest.raises(OSError):
    run_folder.make_folders(str(tmp_path / "x" / ("n" * 300)))
  assert not (tmp_path / "x").exists()  # the parent it had created is gone again


def test_write_atomic_keeps_the_old_file_when_the_write_fails(tmp_path):
  path = str(tmp_path / "table.md")
  run_folder.write_atomic(path, "old")
  os.mkdir(path + run_folder.TMP_SUFFIX)  # the temporary file cannot be opened
  with pytest.raises(OSError) as error:
    run_folder.write_atomic(path, "new")
  assert open(path).read() == "old"
  assert error.value.filename


_HOLD = """
import sys, time
from nnrl.runs import run_folder
run_folder.RunLock(sys.argv[1]).acquire("holder")
print("locked", flush=True)
time.sleep(60)
"""


def test_the_lock_refuses_a_second_process_and_is_taken_over_when_it_dies(tmp_path):
  holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True)
  assert holder.stdout.readline().strip() == "locked"
  try:
    with pytest.raises(run_folder.FolderInUse, match=f"in use by process {holder.pid} \\(holder\\)"):
      run_folder.RunLock(str(tmp_path)).acquire("second")
    with pytest.raises(run_folder.FolderInUse, match=str(holder.pid)):
      run_folder.RunLock(str(tmp_path)).check_free()
  finally:
    holder.kill()
    holder.wait()
  lock = run_folder.RunLock(str(tmp_path)).acquire("second")  # the dead holder's lock
  assert open(lock.path).read() == f"{os.getpid()} second\n"
  lock.release()
  run_folder.RunLock(str(tmp_path)).check_free()  # free again: no error


def test_load_config_refuses_what_nnrl_did_not_write(tmp_path):
  (tmp_path / "config.json").write_text('{"name": "app"}')
  with pytest.raises(ValueError, match="was not written by this version of nnrl"):
    run_folder.load_config(str(tmp_path))
  with pytest.raises(FileNotFoundError, match="config.json is missing"):
    run_folder.load_config(str(tmp_path / "nothing"))
