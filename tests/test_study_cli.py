"""A tiny study end to end through the real ``python -m nnrl.study``, interrupted and resumed.

Two cells of one method x 2 seeds of the ``vectorised`` preset with tiny settings: the base
cell, and an extra cell with the same settings, so that the base cell is the uninterrupted
run the other must equal. The study is stopped with SIGINT while the second cell trains
(it passes the signal on: the cell saves a checkpoint, exit 130), started again and killed
with SIGKILL (its cell dies with it: no orphan keeps the cell's lock), and started a third
time: the finished cell is kept, the other resumes from its last checkpoint, and its
results and per-episode metrics are those of the uninterrupted cell, bit for bit.
"""

import fcntl
import json
import os
import signal
import subprocess
import sys
import time

import pytest

SPEC = """
name = "tiny"
preset = "vectorised"
methods = ["asga"]
seeds = 2
episodes = 2000

[settings]
num_envs = 8
rollout_length = 16
minibatch_size = 32
update_epochs = 2
updates_per_chunk = 2
checkpoint_every = 2
eval_episodes = 8
cpu_devices = 1
explain = false

[cells.again]
"""


def _start(tmp_path):
  return subprocess.Popen([sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study"], cwd=tmp_path,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_checkpoint(process, cell, newer_than=()):
  """Waits until the cell has a checkpoint not in ``newer_than``; returns the checkpoints then."""
  folder = os.path.join(cell, "checkpoints", "asga")
  deadline = time.monotonic() + 240
  while time.monotonic() < deadline:
    assert process.poll() is None, process.communicate()
    found = set(os.listdir(folder)) if os.path.isdir(folder) else set()
    if found - set(newer_than) - {n for n in found if n.endswith(".tmp")}:
      return found
    time.sleep(0.05)
  raise AssertionError("no checkpoint within 240 s")


def _wait_until_unlocked(path, seconds=30):
  fd = os.open(path, os.O_RDONLY)
  try:
    deadline = time.monotonic() + seconds
    while True:
      try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return
      except BlockingIOError:
        assert time.monotonic() < deadline, "the killed study's cell still holds its lock"
        time.sleep(0.05)
  finally:
    os.close(fd)


def _results(cell):
  with open(os.path.join(cell, "results", "asga.json")) as f:
    results = json.load(f)
  with open(os.path.join(cell, "metrics", "asga.csv")) as f:
    metrics = f.read()
  return {k: results[k] for k in ("training", "evaluation", "evaluation_returns", "episodes", "env_steps")}, metrics


@pytest.mark.slow
def test_a_study_interrupted_twice_ends_as_an_uninterrupted_one(tmp_path):
  (tmp_path / "spec.toml").write_text(SPEC)
  base, again = (str(tmp_path / "study" / "cells" / name) for name in ("base", "again"))

  first = _start(tmp_path)
  _wait_for_checkpoint(first, base)
  # A second study process on the same folder refuses at once.
  second = subprocess.run([sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
  assert second.returncode == 75 and "is in use by process" in second.stderr and second.stderr.count("\n") == 1
  _wait_for_checkpoint(first, again)
  first.send_signal(signal.SIGINT)
  _, err = first.communicate(timeout=120)
  assert first.returncode == 130, err
  assert "cell 1/2 'base': finished in" in err and "SIGINT received: the cell in progress saves a checkpoint" in err
  assert "interrupted: checkpoint" in err  # nnrl.train's own message: it saved one
  assert "run the same command again to continue" in err
  base_mtime = os.stat(os.path.join(base, "results", "asga.json")).st_mtime_ns

  restarted = _start(tmp_path)
  seen = _wait_for_checkpoint(restarted, again, newer_than=os.listdir(os.path.join(again, "checkpoints", "asga")))
  restarted.kill()  # SIGKILL: no handler runs; the cell gets SIGKILL from the kernel
  _, err = restarted.communicate(timeout=60)
  assert "cell 1/2 'base': finished earlier, kept" in err and "cell 2/2 'again': resuming" in err, err
  assert "asga: resuming from checkpoint" in err, err
  _wait_until_unlocked(os.path.join(again, ".lock"))  # the cell died with the study

  last = _start(tmp_path)
  _, err = last.communicate(timeout=300)
  assert last.returncode == 0, err
  assert "cell 1/2 'base': finished earlier, kept" in err and "cell 2/2 'again': resuming" in err
  resumed_from = [line for line in err.splitlines() if "asga: resuming from checkpoint" in line]
  assert resumed_from and not resumed_from[0].endswith("checkpoint 0"), err
  assert len(seen) >= 1
  assert os.stat(os.path.join(base, "results", "asga.json")).st_mtime_ns == base_mtime  # never rerun

  assert _results(again) == _results(base)
  study = tmp_path / "study"
  for name in ("study.md", "study.csv", "study.json", "curves.png", "profiles-evaluation.png",
               "differences-training.png"):
    assert (study / name).is_file(), name
  rows = (study / "study.csv").read_text().splitlines()
  assert rows[0].startswith("cell,method,score,runs,iqm,iqm_low,iqm_high,mean")
  by_cell = {}
  for row in rows[1:]:
    cell, rest = row.split(",", 1)
    by_cell.setdefault(cell, []).append(rest)
  assert set(by_cell) == {"base", "again"} and by_cell["base"] == by_cell["again"] and len(by_cell["base"]) == 3
  markdown = (study / "study.md").read_text()
  assert "| again | extra cell: the base settings |" in markdown
  assert "## Training, all episodes" in markdown

  # Started once more: nothing to train, the report is written again.
  done = subprocess.run([sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study"], cwd=tmp_path,
                        capture_output=True, text=True, timeout=120)
  assert done.returncode == 0 and done.stderr.count("finished earlier, kept") == 2, done.stderr


# The golden paper case's run (tests/golden/restructure.py, the run tests/conftest.py's
# golden_paper_run makes): the same chunk and evaluation programs, read from this session's
# compilation cache once that run has compiled them.
STAGED = """
name = "staged"
preset = "paper"
methods = ["asga", "csga-kaiming"]
seeds = 2
episodes = 6

[settings]
updates_per_chunk = 3
eval_episodes = 3
cpu_devices = 1
explain = false

[cells.again]

[[stages]]
name = "screen"
cells = ["base"]

[[stages]]
name = "confirm"
cells = ["base"]
first_seed = 2
confirmatory = true
"""
HYPOTHESIS = """
[[hypotheses]]
cell = "base"
score = "evaluation"
direction = "greater"
methods = ["csga-kaiming", "asga"]
"""


def test_a_study_in_stages_tests_its_hypotheses_on_fresh_seeds_and_keeps_them(tmp_path):
  # (the waiting for hypotheses, the verdicts and every refusal are in tests/test_study_stages.py,
  # on made-up cells; here the real command line trains two tiny stages.)
  spec = tmp_path / "spec.toml"
  spec.write_text(STAGED + HYPOTHESIS)
  command = [sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study"]
  done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=600)
  assert done.returncode == 0, done.stderr
  assert "stage 'screen' cell 1/1 'base': finished in" in done.stderr and "1 hypotheses recorded in" in done.stderr
  study = tmp_path / "study"
  screen = json.load(open(study / "screen" / "cells" / "base" / "results" / "asga.json"))
  confirm = json.load(open(study / "confirm" / "cells" / "base" / "results" / "asga.json"))
  assert [r["seed"] for r in screen["runs"]] == [0, 1] and [r["seed"] for r in confirm["runs"]] == [2, 3]
  assert confirm["evaluation_returns"] != screen["evaluation_returns"]  # other seeds, other runs
  overview = (study / "study.md").read_text()
  assert "## Confirmatory tests" in overview
  assert "| H1 | csga-kaiming > asga | base | evaluation | mean | 2-3" in overview
  assert "| H1 | csga-kaiming > asga | 2-3 | 2 |" in overview
  assert (study / "hypotheses.json").is_file() and (study / "confirmatory.csv").is_file()
  assert "(seeds 2-3)" in (study / "confirm" / "study.md").read_text()
  assert "(seeds 2-3)" in (study / "confirm" / "cells" / "base" / "table.md").read_text()

  # The hypothesis turned round after its seeds ran: one line, exit 2, nothing written.
  spec.write_text(STAGED + HYPOTHESIS.replace('["csga-kaiming", "asga"]', '["asga", "csga-kaiming"]'))
  record = (study / "hypotheses.json").read_text()
  refused = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=120)
  assert refused.returncode == 2 and refused.stderr.count("\n") == 1, refused.stderr
  assert "the [[hypotheses]] changed after stage 'confirm' started (hypothesis 'H1' has methods" in refused.stderr
  assert (study / "hypotheses.json").read_text() == record
