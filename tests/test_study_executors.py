"""A study's cells on Ray or on Slurm (``nnrl.studies.executors``), tested without a cluster.

* Every bad ``[executor]`` value or executor flag is one line, exit 2, nothing written; so is an
  executor whose package is missing (through the real command line, the package hidden).
* The failure semantics, on a made-up scheduler whose cells finish, die or are refused: a cell
  whose job died is retried from its last checkpoint (``--retries``) or resumed by the next
  start; a cell refused with exit 2 is not retried; the report waits for every cell.
* Slurm without Slurm: ``sbatch``, ``sacct`` and ``srun`` stand-ins on PATH record the #SBATCH
  parameters the executor submits; the job ids are recorded in the study folder; the study
  stops waiting on SIGINT (the jobs go on), and a second start collects the job still running
  and submits again the cell whose job ended; meanwhile a second study process is refused.
* End to end through ``python -m nnrl.study``: submitit's local executor runs a cell of a tiny
  study (1 method, 2 seeds, 40 episodes: one compile). Slow, on the tiny study's 2 cells at 300
  episodes, against an uninterrupted local run of it: submitit's local executor runs it to the same
  study.csv; a local Ray cluster runs it while the worker of a cell is killed mid-cell (the cell is
  retried from its checkpoint) to the same study.csv; a Ray study stopped by SIGINT saves its
  cells' checkpoints and is finished by the local executor, to the same study.csv.
"""

import importlib.util
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from types import SimpleNamespace

import pytest
from cli_helpers import snapshot
from test_study_cli import SPEC, _results, _wait_for_checkpoint, _wait_until_unlocked
from test_study_spec import _expect_refusal
from test_study_stages import _fake_train

from nnrl import study
from nnrl.studies import executors, report, runner, slurm_cells
from nnrl.studies.spec import design_cells, load_spec

# test_study_cli's tiny study, shorter, with a checkpoint after every chunk.
TINY = SPEC.replace("episodes = 2000", "episodes = 40").replace("checkpoint_every = 2", "checkpoint_every = 1")
assert "episodes = 40" in TINY and "checkpoint_every = 1" in TINY

needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                               reason="ray is not installed (pip install 'nnrl[ray]'): the Ray executor is untested")


def _spec(tmp_path, text=TINY, top=""):
  path = tmp_path / "spec.toml"
  path.write_text(textwrap.dedent(top) + textwrap.dedent(text))
  return str(path)


def _study(tmp_path, *args, env=None, **kwargs):
  return subprocess.Popen([sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study", *args], cwd=tmp_path,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kwargs)


# -- bad input ------------------------------------------------------------------------------------

@pytest.mark.parametrize("top, table, argv, message", [
    ("", "[executor]\ncpus = 0\n", [], "spec.toml: [executor]: 'cpus' must be an integer in 1..4096, got 0"),
    ("", "[executor]\nnodes = 2\n", [],
     "[executor]: unknown key 'nodes': an [executor] table has cpus, gpus, retries, partition, time, cluster"),
    ("", '[executor]\ntime = "an hour"\n', ["--executor", "slurm"],
     "[executor]: 'time' must be a time limit of 1 minute to 366 days, in minutes or as Slurm's [D-]HH:MM:SS, "
     "got 'an hour'"),
    ("", "[executor]\npartition = 3\n", [], "'partition' must be a Slurm partition name"),
    ("", '[executor]\ncluster = "pbs"\n', [], "'cluster' must be one of slurm, local, got 'pbs'"),
    ("", "[executor]\nretries = true\n", [], "'retries' must be an integer in 0..100, got a boolean true"),
    ("executor = 3\n", "", [], "'executor' must be a table ([executor]"),
    ("", "", ["--executor", "slurm"], "--executor slurm needs each job's time limit: give --time"),
    ("", "", ["--executor", "pbs"], "--executor 'pbs' is not one of local, ray, slurm"),
    ("", "", ["--ray-address", "head:6379"], "--ray-address is a setting of --executor ray, not of --executor local"),
    ("", "", ["--executor", "ray", "--partition", "gpu"],
     "--partition is a setting of --executor slurm, not of --executor ray"),
    ("", "", ["--executor", "slurm", "--time", "10", "--retries", "-1"], "--retries must be an integer in 0..100"),
    ("", "", ["--executor", "slurm", "--time", "10", "--cpus", "x"], "Error parsing --cpus: must be a whole number, got 'x'"),
    ("", "", ["--executor", "slurm", "--time", "1:2:3:4"], "--time must be a time limit of 1 minute to 366 days"),
    ("", "", ["--executor", "slurm", "--time", "10", "--cluster", "pbs"], "--cluster 'pbs' is not one of slurm, local"),
    ("", "", ["--executor", "slurm", "--time", "10"], "--executor slurm: no sbatch on this machine's PATH"),
], ids=["cpus-0", "unknown-key", "bad-time", "partition-number", "bad-cluster", "retries-boolean", "not-a-table",
        "slurm-without-time", "unknown-executor", "ray-flag-on-local", "slurm-flag-on-ray", "negative-retries",
        "cpus-not-a-number", "time-too-many-fields", "flag-bad-cluster", "no-sbatch"])
def test_a_bad_executor_setting_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch, top, table, argv,
                                                              message):
  monkeypatch.setattr(slurm_cells.shutil, "which", lambda name: None)  # this machine has no Slurm
  monkeypatch.setattr(runner, "check_physics", lambda *args: pytest.fail("a bad input reached the physics"))
  argv = [_spec(tmp_path, TINY + table, top), "--out", str(tmp_path / "study"), *argv]
  _expect_refusal(capsys, tmp_path, argv, message, monkeypatch)


@needs_ray
def test_a_ray_address_where_nothing_answers_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
  monkeypatch.setattr(runner, "check_physics", lambda *args: pytest.fail("a bad input reached the physics"))
  argv = [_spec(tmp_path), "--out", str(tmp_path / "study"), "--executor", "ray", "--ray-address", "127.0.0.1:1"]
  _expect_refusal(capsys, tmp_path, argv, "--ray-address '127.0.0.1:1': no Ray cluster answers there within 10 s "
                  "(Connection refused)", monkeypatch)


@pytest.mark.parametrize("text, minutes", [(90, 90), ("90", 90), ("1:30:00", 90), ("45:30", 46), ("0:0:30", 1),
                                           ("2-0", 2880), ("1-2:30", 1590), ("1-0:0:1", 1441)])
def test_a_time_limit_reads_as_slurm_reads_it(text, minutes):
  assert executors._minutes("--time", text) == minutes


@pytest.mark.parametrize("kind, module", [("ray", "ray"), ("slurm", "submitit")])
def test_an_executor_without_its_extra_is_refused_in_one_line(tmp_path, kind, module):
  # The stand-in package lives outside the study's folder: importing it writes its __pycache__.
  hidden = tmp_path / "hidden" / module
  hidden.mkdir(parents=True)
  (hidden / "__init__.py").write_text(f'raise ImportError("No module named {module!r}")\n')
  where = tmp_path / "work"
  where.mkdir()
  _spec(where)
  env = {**os.environ, "PYTHONPATH": str(tmp_path / "hidden")}
  before = snapshot(where)
  flags = ["--executor", kind] + (["--time", "10"] if kind == "slurm" else [])
  done = subprocess.run([sys.executable, "-m", "nnrl.study", "spec.toml", *flags], cwd=where, capture_output=True,
                        text=True, timeout=120, env=env)
  assert done.returncode == 2, done.stderr
  assert done.stderr == (f"nnrl.study: error: --executor {kind} needs {module}, which is not installed here: "
                         f"pip install 'nnrl[{kind}]'\n")
  assert snapshot(where) == before


# -- failure semantics, on a made-up scheduler ------------------------------------------------------

class FakeCells:
  """A scheduler (``executors.Cells``) whose every attempt at a cell finishes, dies (after its first
  checkpoint: a started run folder) or is refused by nnrl.train (exit 2), as ``plan`` says."""

  what, detaches = "fake job", False
  plan: dict = {}
  log: list = []

  def __init__(self, options, spec, study_dir):
    del options, study_dir
    self.spec = spec

  def submit(self, cell, task, cpus):
    assert cpus == 1  # the cell's cpu_devices
    how = (self.plan.get(cell.name) or ["finish"]).pop(0)
    args = task.resume if runner.cell_state(task.path, task.methods) == "started" else task.fresh
    self.log.append((cell.name, args[0], how))
    if how == "refuse":
      return [2, ""]
    _fake_train(SimpleNamespace(cells=[cell], spec=self.spec), args)
    if how == "die":
      os.remove(os.path.join(task.path, "table.md"))
      for name in os.listdir(os.path.join(task.path, "results")):
        os.remove(os.path.join(task.path, "results", name))
      return [None, "NODE_FAIL"]
    return [0, ""]

  def attach(self, cell):
    return None

  def finished(self, jobs):
    return list(range(len(jobs)))

  def outcome(self, job):
    return tuple(job)

  def interrupt(self, jobs, force):
    pass

  def describe(self, job):
    return "a fake job"


@pytest.fixture
def fake_scheduler(monkeypatch):
  FakeCells.plan, FakeCells.log = {}, []
  monkeypatch.setattr(slurm_cells, "SlurmCells", FakeCells)
  monkeypatch.setattr(slurm_cells, "check", lambda options: None)
  monkeypatch.setattr(runner, "check_physics", lambda *args: None)
  for figure in ("plot_profiles", "plot_curves", "plot_differences"):  # drawn and tested in test_study_cli
    monkeypatch.setattr(report, figure, lambda path, *args: open(path, "w").close())
  return FakeCells


def _main(tmp_path, *flags):
  return study.main([_spec(tmp_path), "--out", str(tmp_path / "study"), "--executor", "slurm", "--time", "10",
                     *flags])


def test_a_cell_whose_job_died_is_retried_from_its_checkpoint(tmp_path, capsys, fake_scheduler):
  fake_scheduler.plan = {"again": ["die", "finish"]}
  assert _main(tmp_path, "--retries", "1") == 0
  assert fake_scheduler.log == [("base", "--preset", "finish"), ("again", "--preset", "die"),
                                ("again", "--resume", "finish")]
  err = capsys.readouterr().err
  assert "cell 2/2 'again': its fake job died (NODE_FAIL); retry 1/1, from its last checkpoint" in err
  assert "cell 2/2 'again': resuming as a fake job: python -m nnrl.train --resume " in err
  assert (tmp_path / "study" / "study.md").is_file()


def test_without_retries_a_dead_cell_is_resumed_by_the_next_start_and_the_report_waits(tmp_path, capsys,
                                                                                        fake_scheduler):
  fake_scheduler.plan = {"again": ["die"]}
  assert _main(tmp_path) == 1
  err = capsys.readouterr().err
  assert ("error: cell 2/2 'again': its fake job died (NODE_FAIL); run the same command again to continue from its "
          "last checkpoint") in err
  assert not (tmp_path / "study" / "study.md").exists() and not (tmp_path / "study" / "study.csv").exists()
  assert _main(tmp_path) == 0
  assert fake_scheduler.log[2:] == [("again", "--resume", "finish")]  # base was kept
  assert "cell 1/2 'base': finished earlier, kept" in capsys.readouterr().err
  assert (tmp_path / "study" / "study.md").is_file()


def test_a_cell_refused_with_exit_2_is_not_retried(tmp_path, capsys, fake_scheduler):
  fake_scheduler.plan = {"base": ["refuse", "finish"]}
  assert _main(tmp_path, "--retries", "3") == 2
  assert fake_scheduler.log == [("base", "--preset", "refuse"), ("again", "--preset", "finish")]
  assert "error: cell 1/2 'base': python -m nnrl.train refused its settings" in capsys.readouterr().err
  assert not (tmp_path / "study" / "study.md").exists()


def test_a_cell_on_one_device_per_core_asks_slurm_for_a_node(tmp_path):
  spec = load_spec(_spec(tmp_path))
  cell = design_cells(spec)[0]
  options = executors.ExecutorOptions(kind="slurm", time_min=90, partition="cpu")
  assert slurm_cells.job_parameters(options, spec, cell, 0) == {
      "name": "nnrl-tiny-base", "timeout_min": 90, "gpus_per_node": 0, "slurm_signal_delay_s": 120,
      "slurm_exclusive": True, "slurm_partition": "cpu"}
  assert executors.cell_cpus(options, spec, cell, "study") == 1  # its cpu_devices


# -- Slurm without Slurm: what would be submitted, recorded and collected -----------------------------

FAKE_SBATCH = """#!/bin/bash
n=$(( $(cat "$FAKE_SLURM/next" 2>/dev/null || echo 4241) + 1 ))
echo $n > "$FAKE_SLURM/next"
cp "$1" "$FAKE_SLURM/sbatch-$n.sh"
echo "Submitted batch job $n"
"""
FAKE_SACCT = """#!/bin/bash
echo "JobID|State|NodeList"
cat "$FAKE_SLURM/states" 2>/dev/null
true
"""


def _jobs(tmp_path, count, process):
  path = tmp_path / "study" / "slurm" / "jobs.json"
  deadline = time.monotonic() + 120
  while time.monotonic() < deadline:
    assert process.poll() is None, process.communicate()
    if path.is_file() and len(json.loads(path.read_text())["cells"]) == count:
      return json.loads(path.read_text())["cells"]
    time.sleep(0.1)
  raise AssertionError(f"{count} jobs not recorded within 120 s")


def test_slurm_jobs_are_submitted_with_their_parameters_recorded_and_collected(tmp_path):
  bin_dir, fake = tmp_path / "bin", tmp_path / "slurm-state"
  bin_dir.mkdir()
  fake.mkdir()
  for name, text in (("sbatch", FAKE_SBATCH), ("sacct", FAKE_SACCT), ("srun", "#!/bin/bash\n")):
    (bin_dir / name).write_text(text)
    (bin_dir / name).chmod(0o755)
  env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "FAKE_SLURM": str(fake)}
  _spec(tmp_path, TINY + '[executor]\ntime = "1:30:00"\npartition = "cpu"\n')
  flags = ["--executor", "slurm", "--partition", "gpu", "--cpus", "2", "--gpus", "1"]  # flags over the table

  first = _study(tmp_path, *flags, env=env)
  jobs = _jobs(tmp_path, 2, first)
  assert {cell: entry["job_id"] for cell, entry in jobs.items()} == {"base": "4242", "again": "4243"}
  second = _study(tmp_path, *flags, env=env)  # the study folder is locked by the first
  _, err = second.communicate(timeout=120)
  assert second.returncode == 75 and err.count("\n") == 1 and "is in use by process" in err, err
  first.send_signal(signal.SIGINT)
  _, err = first.communicate(timeout=60)
  assert first.returncode == 130, err
  assert "interrupted: the jobs go on (base (Slurm job 4242 (its output: " in err
  assert "run the same command again to collect them" in err
  assert not (tmp_path / "study" / "study.md").exists()

  script = (fake / "sbatch-4242.sh").read_text()
  for line in ("#SBATCH --partition=gpu", "#SBATCH --time=90", "#SBATCH --cpus-per-task=2", "#SBATCH --gpus-per-node=1",
               "#SBATCH --job-name=nnrl-tiny-base", "#SBATCH --signal=USR2@120",
               f"#SBATCH --output={tmp_path / 'study' / 'slurm'}/%j_0_log.out"):
    assert line in script.splitlines(), script
  assert "--exclusive" not in script
  assert f"{sys.executable} -u -m submitit.core._submit {tmp_path / 'study' / 'slurm'}" in script
  assert "#SBATCH --job-name=nnrl-tiny-again" in (fake / "sbatch-4243.sh").read_text()

  # Started again: base's job still runs and is collected; again's node failed: it is submitted again.
  (fake / "states").write_text("4242|RUNNING|node1\n4243|NODE_FAIL|node2\n")
  restarted = _study(tmp_path, *flags, env=env)
  deadline = time.monotonic() + 120
  while not (fake / "sbatch-4244.sh").exists():
    assert time.monotonic() < deadline and restarted.poll() is None, restarted.communicate()
    time.sleep(0.1)
  restarted.send_signal(signal.SIGINT)
  _, err = restarted.communicate(timeout=60)
  assert restarted.returncode == 130, err
  assert "cell 1/2 'base': collecting Slurm job 4242 (its output: " in err
  assert "cell 2/2 'again': training as Slurm job 4244" in err
  assert sorted(p.name for p in fake.glob("sbatch-*.sh")) == ["sbatch-4242.sh", "sbatch-4243.sh", "sbatch-4244.sh"]
  jobs = json.loads((tmp_path / "study" / "slurm" / "jobs.json").read_text())["cells"]
  assert {cell: entry["job_id"] for cell, entry in jobs.items()} == {"base": "4242", "again": "4244"}


# -- end to end --------------------------------------------------------------------------------------

def _rows_by_cell(study_dir):
  rows = {}
  for line in (study_dir / "study.csv").read_text().splitlines()[1:]:
    cell, rest = line.split(",", 1)
    rows.setdefault(cell, []).append(rest)
  return rows


@pytest.mark.slow
def test_submitits_local_executor_runs_a_cell_end_to_end(tmp_path):
  # One cell of the tiny study (one compile: the test stays short); both cells, against a local run: slow, below.
  _spec(tmp_path)
  done = _study(tmp_path, "--executor", "slurm", "--cluster", "local", "--time", "20", "--cells", "base")
  _, err = done.communicate(timeout=600)
  assert done.returncode == 0, err
  assert "cell 1/1 'base': training as local submitit job " in err and "cell 1/1 'base': finished in" in err
  study_dir = tmp_path / "study"
  assert set(_rows_by_cell(study_dir)) == {"base"} and (study_dir / "study.md").is_file()
  jobs = json.loads((study_dir / "slurm" / "jobs.json").read_text())["cells"]
  assert list(jobs) == ["base"] and jobs["base"]["cluster"] == "local"
  assert "outputs in study/cells/base/" in (study_dir / "slurm" / f"{jobs['base']['job_id']}_0_log.err").read_text()


# -- slow: Ray, against an uninterrupted local run --------------------------------------------------

LONGER = TINY.replace("episodes = 40", "episodes = 300")  # chunks enough to be killed between two checkpoints


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
  """The study folder of the tiny study (300 episodes) run by the local executor, uninterrupted."""
  root = tmp_path_factory.mktemp("local")
  _spec(root, LONGER)
  done = subprocess.run([sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study"], cwd=root,
                        capture_output=True, text=True, timeout=900)
  assert done.returncode == 0, done.stderr
  return root / "study"


def _parent(pid: int) -> int:
  with open(f"/proc/{pid}/stat") as f:
    return int(f.read().rsplit(")", 1)[1].split()[1])  # the field after the state


@pytest.mark.slow
@needs_ray
def test_a_ray_worker_killed_mid_cell_is_retried_from_its_checkpoint_and_ends_as_a_local_run(tmp_path, uninterrupted):
  _spec(tmp_path, LONGER)
  again = tmp_path / "study" / "cells" / "again"
  process = _study(tmp_path, "--executor", "ray", "--retries", "1")
  _wait_for_checkpoint(process, str(again))
  cell = int((again / ".lock").read_text().split()[0])  # nnrl.train's PID, written when it took the lock
  os.kill(_parent(cell), signal.SIGKILL)  # the Ray worker running the cell; the cell dies with it
  _, err = process.communicate(timeout=600)
  assert process.returncode == 0, err
  assert "cell 2/2 'again': its Ray task died (WorkerCrashedError: " in err
  assert "retry 1/1, from its last checkpoint" in err and "cell 2/2 'again': resuming as a Ray task" in err
  resumed = [line for line in err.splitlines() if "asga: resuming from checkpoint" in line]  # nnrl.train's, via Ray
  assert resumed and not resumed[0].endswith("checkpoint 0"), err
  assert (tmp_path / "study" / "study.csv").read_text() == (uninterrupted / "study.csv").read_text()
  assert _results(str(again)) == _results(str(uninterrupted / "cells" / "again"))


@pytest.mark.slow
@needs_ray
def test_a_ray_study_stopped_by_sigint_checkpoints_and_continues_on_the_local_executor(tmp_path, uninterrupted):
  _spec(tmp_path, LONGER)
  again = tmp_path / "study" / "cells" / "again"
  process = _study(tmp_path, "--executor", "ray")
  _wait_for_checkpoint(process, str(again))
  process.send_signal(signal.SIGINT)
  _, err = process.communicate(timeout=300)
  assert process.returncode == 130, err
  assert "SIGINT received: the cells in progress save a checkpoint and stop" in err
  assert "run the same command again to continue" in err
  _wait_until_unlocked(str(again / ".lock"))  # no cell process outlived its task
  local = subprocess.run([sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=600)
  assert local.returncode == 0, local.stderr
  assert "cell 2/2 'again': resuming" in local.stderr, local.stderr  # from the checkpoint its SIGINT saved
  assert (tmp_path / "study" / "study.csv").read_text() == (uninterrupted / "study.csv").read_text()


@pytest.mark.slow
def test_submitits_local_executor_runs_the_tiny_study_as_a_local_run_does(tmp_path, uninterrupted):
  _spec(tmp_path, LONGER)
  command = [sys.executable, "-m", "nnrl.study", "spec.toml", "--out", "study", "--executor", "slurm", "--cluster",
             "local", "--time", "20"]
  done = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=900)
  assert done.returncode == 0, done.stderr
  assert (tmp_path / "study" / "study.csv").read_text() == (uninterrupted / "study.csv").read_text()
  jobs = (tmp_path / "study" / "slurm" / "jobs.json").read_text()
  again = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
  assert again.returncode == 0 and again.stderr.count("finished earlier, kept") == 2, again.stderr
  assert (tmp_path / "study" / "slurm" / "jobs.json").read_text() == jobs  # nothing submitted
