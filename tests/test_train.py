"""End-to-end tests of ``python -m nnrl.train``: outputs, bad input, interruption, resume."""

import csv
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from nnrl import artifacts
from nnrl.train import TrainConfig, main, prepare

# A run small enough for the test suite: 1 method, 2 seeds, a few seconds of training.
TINY = ["--methods", "asga", "--seeds", "2", "--episodes", "60", "--num-envs", "8", "--rollout-length", "16",
        "--minibatch-size", "32", "--update-epochs", "2", "--updates-per-chunk", "2", "--eval-episodes", "8",
        "--no-progress", "--no-explain", "--cpu-devices", "1"]


def _tree(path):
  """Every file under path (relative) -> size, to tell that nothing was written."""
  if not os.path.exists(path):
    return None
  return {os.path.relpath(os.path.join(d, f), path): os.path.getsize(os.path.join(d, f))
          for d, _, files in os.walk(path) for f in files}


def _same_results(dir_a, dir_b, method="asga"):
  pa, pb = artifacts.load_params(dir_a, method), artifacts.load_params(dir_b, method)
  for a, b in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  with open(os.path.join(dir_a, "metrics", f"{method}.csv")) as fa, open(os.path.join(dir_b, "metrics", f"{method}.csv")) as fb:
    assert fa.read() == fb.read()
  ra, rb = (json.load(open(os.path.join(d, "results", f"{method}.json"))) for d in (dir_a, dir_b))
  assert ra["training"] == rb["training"] and ra["evaluation_returns"] == rb["evaluation_returns"]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
  """One uninterrupted tiny run, the yardstick of the interruption tests."""
  out = str(tmp_path_factory.mktemp("reference") / "run")
  # With the explain step, so that every output of the command is checked.
  assert main([a for a in TINY if a != "--no-explain"] + ["--out", out]) == 0
  return out


def test_writes_every_output(reference_run):
  out = reference_run
  for name in ("config.json", "table.md", "table.csv", "training.png", "metrics/asga.csv", "results/asga.json",
               "explain/part_based.png", "explain/input_optimisation.png", "explain/explain.json",
               "explain/explain.md"):
    assert os.path.getsize(os.path.join(out, name)) > 0, name
  assert os.listdir(os.path.join(out, "tensorboard", "asga", "run_0"))
  config = artifacts.load_config(out)
  assert config["methods"] == ["asga"] and config["seeds"] == 2
  with open(os.path.join(out, "metrics", "asga.csv")) as f:
    rows = list(csv.DictReader(f))
  assert {r["seed"] for r in rows} == {"0", "1"}
  assert sum(r["seed"] == "0" for r in rows) == 60  # exactly the requested episodes
  params = artifacts.load_params(out, "asga")
  assert all(leaf.shape[0] == 2 for leaf in jax.tree.leaves(params))
  assert min(float(np.min(x)) for x in jax.tree.leaves(params["actor"])) >= 0
  table = open(os.path.join(out, "table.md")).read()
  assert "| asga |" in table and "+-" in table
  results = json.load(open(os.path.join(out, "results", "asga.json")))
  assert len(results["evaluation_returns"][0]) == 8
  assert all(1 <= r <= 195 for r in results["evaluation"])
  for seed in (0, 1):  # training = mean return of the last 100 training episodes
    returns = [float(r["return"]) for r in rows if r["seed"] == str(seed)]
    assert results["training"][seed] == pytest.approx(np.mean(returns[-100:]))


def test_same_config_twice_is_bitwise_identical(reference_run, tmp_path):
  out = str(tmp_path / "again")
  assert main(TINY + ["--out", out]) == 0
  _same_results(reference_run, out)


class _StopAfter:
  """Stands in for the signal handler: asks to stop after some chunk boundaries."""

  def __init__(self, chunks, signum=signal.SIGINT):
    self.checks, self.chunks, self.signum = 0, chunks, signum

  @property
  def signal(self):
    self.checks += 1
    return self.signum if self.checks > self.chunks else None


def test_interrupt_then_resume_equals_uninterrupted(reference_run, tmp_path, capsys):
  from nnrl.runner import Runner

  out = str(tmp_path / "interrupted")
  plan, resuming = prepare(_config(TINY + ["--out", out]))
  assert Runner(plan, resuming).run(_StopAfter(chunks=2)) == 130
  assert "python -m nnrl.train --resume" in capsys.readouterr().err
  assert not os.path.exists(os.path.join(out, "results", "asga.json"))
  assert main(["--resume", out, "--no-progress"]) == 0
  _same_results(reference_run, out)


def _config(argv) -> TrainConfig:
  import tyro
  return tyro.cli(TrainConfig, args=argv)


def _latest_checkpoint(out):
  directory = os.path.join(out, "checkpoints", "asga")
  steps = [int(d) for d in os.listdir(directory) if d.isdigit()] if os.path.isdir(directory) else []
  return max(steps, default=-1)


LONGER = [a if a != "60" else "600" for a in TINY]  # long enough to be killed mid-run


@pytest.fixture(scope="module")
def longer_reference(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("longer") / "run")
  assert main(LONGER + ["--out", out]) == 0
  return out


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM])
def test_killed_process_resumes_to_the_same_result(longer_reference, tmp_path, signum):
  out = str(tmp_path / "killed")
  process = subprocess.Popen([sys.executable, "-m", "nnrl.train", *LONGER, "--out", out, "--checkpoint-every", "1"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  deadline = time.time() + 300
  while _latest_checkpoint(out) < 2 and process.poll() is None and time.time() < deadline:
    time.sleep(0.02)
  process.send_signal(signum)
  _, err = process.communicate(timeout=120)
  assert process.returncode == (-9 if signum == signal.SIGKILL else 143), err
  if signum == signal.SIGTERM:
    assert f"python -m nnrl.train --resume {out}" in err
  assert not os.path.exists(os.path.join(out, "results", "asga.json")), "the run ended before it was killed"
  assert main(["--resume", out, "--no-progress"]) == 0
  _same_results(longer_reference, out)


def test_nonfinite_run_is_reported_and_others_complete(tmp_path, capsys):
  out = str(tmp_path / "nan")
  argv = TINY + ["--out", out, "--sweep", "--sweep-actor-lrs", "0.1", "inf", "--seeds", "1"]
  assert main(argv) == 0
  err = capsys.readouterr().err
  assert "asga seed 0 (actor lr inf): non-finite loss or parameters at update 0" in err
  results = json.load(open(os.path.join(out, "results", "asga.json")))
  assert results["failed_seeds"] == [1] and results["nonfinite_update"] == [-1, 0]
  assert results["episodes"][0] == 60
  table = open(os.path.join(out, "table.md")).read()  # one row per sweep point
  assert "| asga (actor lr 0.1) |" in table and "| asga (actor lr inf) |" in table


@pytest.mark.parametrize("extra, message", [
    (["--methods", "foo"], "unknown method 'foo'"),
    (["--preset", "foo"], "unknown preset 'foo'"),
    (["--seeds", "0"], "--seeds must be > 0"),
    (["--episodes=-3"], "--episodes must be > 0"),
    (["--actor-lr", "0"], "--actor-lr must be > 0"),
    (["--critic-lr=-1"], "--critic-lr must be > 0"),
    (["--exponential-rate", "0"], "--exponential-rate must be > 0"),
    (["--minibatch-size", "48"], "minibatch-size 48 does not divide"),
    (["--env-model", "foo"], "foo"),
    (["--mjcf", "/nonexistent/model.xml"], "/nonexistent/model.xml"),
    (["--seeds", "x"], "Error parsing --seeds"),  # malformed for the parser itself
    (["--bogus", "3"], "Unrecognized options: --bogus"),
    (["--process-id", "1"], "--num-processes and --process-id need --coordinator"),
    (["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "2"], "--process-id must be in 0..1"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, extra, message):
  out = str(tmp_path / "out")
  assert main(TINY + ["--out", out] + extra) == 2
  err = capsys.readouterr().err.strip()
  assert message in err and len(err.splitlines()) == 1, err
  assert not os.path.exists(out)


def test_malformed_mjcf(tmp_path, capsys):
  bad = tmp_path / "bad.xml"
  bad.write_text("<mujoco><worldbody><body></mujoco>")
  out = str(tmp_path / "out")
  assert main(TINY + ["--out", out, "--mjcf", str(bad)]) == 2
  err = capsys.readouterr().err.strip()
  assert str(bad) in err and len(err.splitlines()) == 1
  assert not os.path.exists(out)


def test_refuses_a_folder_holding_another_run(reference_run, tmp_path, capsys):
  out = str(tmp_path / "copy")
  shutil.copytree(reference_run, out)
  before = _tree(out)
  assert main(TINY + ["--out", out, "--seeds", "3"]) == 2
  assert "already holds a run" in capsys.readouterr().err
  assert _tree(out) == before


def test_overwrite_replaces_a_run(reference_run, tmp_path):
  out = str(tmp_path / "old")
  shutil.copytree(reference_run, out)
  stale = os.path.join(out, "results", "stale.json")
  open(stale, "w").write("{}")
  assert main(TINY + ["--out", out, "--overwrite"]) == 0
  assert not os.path.exists(stale)  # the old run's files are gone
  _same_results(reference_run, out)


def test_never_overwrites_a_folder_that_is_not_a_run(tmp_path, capsys):
  out = tmp_path / "mine"
  out.mkdir()
  (out / "notes.txt").write_text("precious")
  assert main(TINY + ["--out", str(out), "--overwrite"]) == 2
  assert "not an nnrl run" in capsys.readouterr().err
  assert (out / "notes.txt").read_text() == "precious"


def test_resume_needs_a_checkpoint(tmp_path, capsys):
  missing = str(tmp_path / "missing")
  assert main(["--resume", missing]) == 2
  assert "config.json is missing" in capsys.readouterr().err
  empty = tmp_path / "empty"
  empty.mkdir()
  (empty / "config.json").write_text(json.dumps({"methods": ["asga"]}))
  assert main(["--resume", str(empty)]) == 2
  assert "no checkpoint" in capsys.readouterr().err


def test_corrupt_checkpoint_is_refused(tmp_path, capsys):
  from nnrl.runner import Runner

  out = str(tmp_path / "corrupt")
  plan, resuming = prepare(_config(TINY + ["--out", out]))
  assert Runner(plan, resuming).run(_StopAfter(chunks=1)) == 130
  step_dir = os.path.join(out, "checkpoints", "asga", str(_latest_checkpoint(out)))
  for directory, _, files in os.walk(step_dir):
    for name in files:
      if name != "commit_success.txt" and not name.startswith("_CHECKPOINT"):
        with open(os.path.join(directory, name), "wb") as f:
          f.write(b"garbage")
  capsys.readouterr()
  before = _tree(out)
  assert main(["--resume", out]) == 2
  err = capsys.readouterr().err.strip()
  assert "corrupt" in err and len(err.splitlines()) == 1, err
  assert _tree(out) == before


def test_exit_code_from_the_command_line(tmp_path):
  result = subprocess.run([sys.executable, "-m", "nnrl.train", "--methods", "nope", "--out", str(tmp_path / "x")],
                          capture_output=True, text=True, timeout=120)
  assert result.returncode == 2
  assert result.stderr.strip().splitlines() == [
      "nnrl.train: error: unknown method 'nope': choose from asga, csga-kaiming, csga-xavier, unconstrained"]


def test_two_devices_give_the_one_device_results(reference_run, tmp_path):
  # Five seeds on two (CPU) devices: three runs per device (one of them padding)
  # against the reference's two runs on one device. Seeds 0 and 1 must come out
  # bit for bit the same: every file the run writes about them.
  out = str(tmp_path / "sharded")
  argv = TINY[:-1] + ["2"]  # --cpu-devices 2
  result = subprocess.run([sys.executable, "-m", "nnrl.train", *argv, "--seeds", "5", "--out", out],
                          capture_output=True, text=True, timeout=600)
  assert result.returncode == 0, result.stderr
  assert "sharding 5 runs over 2 devices (+1 padding run)" in result.stderr
  one, two = artifacts.load_params(reference_run, "asga"), artifacts.load_params(out, "asga")
  for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two), strict=True):
    assert b.shape[0] == 5
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:2])
  rows = lambda d: [r for r in csv.reader(open(os.path.join(d, "metrics", "asga.csv"))) if r[0] in ("run", "0", "1")]
  assert rows(reference_run) == rows(out)
  reference, sharded = (json.load(open(os.path.join(d, "results", "asga.json"))) for d in (reference_run, out))
  # (Not env_steps: the envs of a finished seed keep stepping, masked, until
  # every seed of the run has its episodes.)
  for key in ("training", "evaluation_returns", "episodes", "min_actor_param_per_run"):
    assert reference[key] == sharded[key][:2], key


def test_two_processes_give_the_one_process_results(reference_run, tmp_path):
  # The several-host path on one machine: two processes of one CPU device each,
  # joined through jax.distributed (--coordinator), five seeds over both.
  with socket.socket() as probe:  # a free port for the coordinator
    probe.bind(("localhost", 0))
    port = probe.getsockname()[1]
  out = str(tmp_path / "two_processes")
  command = [sys.executable, "-m", "nnrl.train", *TINY, "--seeds", "5", "--out", out,
             "--coordinator", f"localhost:{port}", "--num-processes", "2"]
  processes = [subprocess.Popen(command + ["--process-id", str(i)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True) for i in range(2)]
  outputs = [p.communicate(timeout=600) for p in processes]
  assert [p.returncode for p in processes] == [0, 0], outputs[0][1] + outputs[1][1]
  assert all("sharding 5 runs over 2 devices" in err for _, err in outputs)
  one, two = artifacts.load_params(reference_run, "asga"), artifacts.load_params(out, "asga")
  for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:2])
  reference, joined = (json.load(open(os.path.join(d, "results", "asga.json"))) for d in (reference_run, out))
  assert reference["training"] == joined["training"][:2]
  assert reference["evaluation_returns"] == joined["evaluation_returns"][:2]


@pytest.mark.slow
def test_default_command_end_to_end(tmp_path):
  # The main job as a user runs it (3 methods x 5 seeds, paper preset, explain),
  # shortened to 1000 episodes. `pytest -m slow` runs it.
  out = str(tmp_path / "paper")
  assert main(["--episodes", "1000", "--out", out, "--no-progress"]) == 0
  for method in ("asga", "csga-kaiming", "csga-xavier"):
    results = json.load(open(os.path.join(out, "results", f"{method}.json")))
    assert results["episodes"] == [1000] * 5 and results["min_actor_param"] >= 0
  for name in ("table.md", "training.png", "explain/part_based.png", "explain/input_optimisation.png",
               "explain/explain.json", "explain/explain.md"):
    assert os.path.getsize(os.path.join(out, name)) > 0, name
  explained = json.load(open(os.path.join(out, "explain", "explain.json")))
  for method in ("asga", "csga-kaiming", "csga-xavier"):
    assert explained["methods"][method]["mean"]["cancellation_ratio"] == 0.0
