"""End-to-end tests of training runs: outputs, interruption, resume, devices, processes.

Most run the runner in this process (fast); the ones about signals, devices and processes
run ``python -m nnrl.train`` in subprocesses, as a user does. The bad-input table and the
hostile conditions (disk failures, concurrency, the foreign folder) are in test_cli.py.
"""

import collections
import csv
import dataclasses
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
import tyro

from cli_helpers import TINY
from nnrl.runs import run_folder
from nnrl.settings.config import TrainConfig
from nnrl.training.output import resolve
from tensorboard_points import read_points
from nnrl.train import main

# TINY (tests/cli_helpers.py): a run small enough for the test suite, 1 method, 2 seeds, a few
# seconds of training; tests/conftest.py's finished_tiny_run is one, trained once per session.
# The paper's Algorithm 1 (the default preset), shortened: two chunks a method. tests/golden's paper
# case without its explanations and video, so that tests/conftest.py's golden_paper_run, that case
# run once per session, is the yardstick of these runs.
TINY_PAPER = ["--methods", "asga", "csga-kaiming", "--seeds", "2", "--episodes", "6", "--updates-per-chunk", "3",
              "--eval-episodes", "3", "--no-progress", "--no-explain", "--no-render", "--cpu-devices", "1"]
# The DQN preset, shortened: learning starts after 4 updates and the 1000-slot buffer wraps.
TINY_DQN = ["--preset", "dqn", "--methods", "dqn-asga", "dqn", "--seeds", "2", "--episodes", "60",
            "--buffer-size", "1000", "--learning-starts", "64", "--updates-per-chunk", "10", "--eval-episodes", "8",
            "--no-progress", "--no-explain", "--no-render", "--cpu-devices", "1"]


def _tree(path):
  """Every file under path (relative) -> size, to tell that nothing was written (the lock aside)."""
  if not os.path.exists(path):
    return None
  return {os.path.relpath(os.path.join(d, f), path): os.path.getsize(os.path.join(d, f))
          for d, _, files in os.walk(path) for f in files if f != run_folder.LOCK_FILE}


def _same_results(dir_a, dir_b, method="asga"):
  pa, pb = run_folder.load_params(dir_a, method), run_folder.load_params(dir_b, method)
  for a, b in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  with open(os.path.join(dir_a, "metrics", f"{method}.csv")) as fa, \
       open(os.path.join(dir_b, "metrics", f"{method}.csv")) as fb:
    assert fa.read() == fb.read()
  ra, rb = (json.load(open(os.path.join(d, "results", f"{method}.json"))) for d in (dir_a, dir_b))
  assert ra["training"] == rb["training"] and ra["evaluation_returns"] == rb["evaluation_returns"]


def _scalars(run_dir, method="asga", run=0):
  """{(tag, step): [values]} of a run's TensorBoard files: one value each when nothing is doubled."""
  points = collections.defaultdict(list)
  for tag, step, value in read_points(os.path.join(run_dir, "tensorboard", method, f"run_{run}")):
    points[(tag, step)].append(value)
  return points


def _config(argv) -> TrainConfig:
  return tyro.cli(TrainConfig, args=argv)


class _StopAfter:
  """Stands in for the signal handler: asks to stop after some chunk boundaries."""

  def __init__(self, chunks, signum=signal.SIGINT):
    self.checks, self.chunks, self.signum = 0, chunks, signum
    self.finishing = False

  @property
  def signal(self):
    self.checks += 1
    return self.signum if self.checks > self.chunks else None


def _latest_checkpoint(out, method="asga"):
  from nnrl.training.checkpoint import Checkpointer
  step = Checkpointer(os.path.join(out, "checkpoints", method)).latest_step()
  return -1 if step is None else step


@pytest.fixture(scope="module")
def reference_run(finished_tiny_run):
  """One uninterrupted tiny run, the yardstick of the interruption tests (read only)."""
  return finished_tiny_run  # tests/conftest.py: `python -m nnrl.train` of TINY, once per session


def test_writes_every_output(reference_run):
  # Its explanations and videos are off (--no-explain --no-render); the paper run's are checked
  # below (test_paper_preset_writes_its_explanations_and_a_video_per_method).
  out = reference_run
  for name in ("config.json", "table.md", "table.csv", "training.png", "metrics/asga.csv", "results/asga.json"):
    assert os.path.getsize(os.path.join(out, name)) > 0, name
  assert not os.path.exists(os.path.join(out, "explain")) and not os.path.exists(os.path.join(out, "videos"))
  assert run_folder.nnrl_run_problem(out) is None  # provably nnrl's, nothing else in it
  points = _scalars(out)
  assert [step for tag, step in points if tag == "episode/return"] == list(range(60))  # every episode once
  assert {tag for tag, _ in points} >= {"update/actor_loss", "update/critic_loss", "update/approx_kl",
                                        "episode/chosen_action_probability"}
  assert all(len(values) == 1 for values in points.values())
  config = run_folder.load_config(out)
  assert config["methods"] == ["asga"] and config["seeds"] == 2 and config["plan"]["agent"] == "vectorised-ppo"
  with open(os.path.join(out, "metrics", "asga.csv")) as f:
    rows = list(csv.DictReader(f))
  assert {r["seed"] for r in rows} == {"0", "1"}
  assert sum(r["seed"] == "0" for r in rows) == 60  # exactly the requested episodes
  returns = [float(r["return"]) for r in rows if r["seed"] == "0"]
  assert [points[("episode/return", e)][0] for e in range(60)] == pytest.approx(returns)
  params = run_folder.load_params(out, "asga")
  assert all(leaf.shape[0] == 2 for leaf in jax.tree.leaves(params))
  assert min(float(np.min(x)) for x in jax.tree.leaves(params["actor"])) >= 0
  table = open(os.path.join(out, "table.md")).read()
  # mean (std) over seeds; the paper's mean and its variance (its Table 1 prints mean +- variance) beside
  assert "| asga |" in table and "+-" not in table and "| 89.45 | 140.40 |" in table and "| 1.04 |" in table
  results = json.load(open(os.path.join(out, "results", "asga.json")))
  assert len(results["evaluation_returns"][0]) == 8
  assert all(1 <= r <= 195 for r in results["evaluation"])
  for seed in (0, 1):  # training = mean return of the last 100 training episodes
    seed_returns = [float(r["return"]) for r in rows if r["seed"] == str(seed)]
    assert results["training"][seed] == pytest.approx(np.mean(seed_returns[-100:]))


def test_same_config_twice_is_bitwise_identical(reference_run, tmp_path):
  out = str(tmp_path / "again")
  assert main(TINY + ["--out", out]) == 0
  _same_results(reference_run, out)


def test_interrupt_then_resume_equals_uninterrupted(reference_run, tmp_path, capsys):
  from nnrl.experiment import run_experiment
  from nnrl.training.runner import Runner

  out = str(tmp_path / "interrupted")
  plan, resuming = resolve(_config(TINY + ["--out", out]))
  assert run_experiment(Runner(plan, resuming), _StopAfter(chunks=2)) == 130
  assert "python -m nnrl.train --resume" in capsys.readouterr().err
  assert not os.path.exists(os.path.join(out, "results", "asga.json"))
  assert main(["--resume", out, "--no-progress"]) == 0
  _same_results(reference_run, out)
  assert all(len(values) == 1 for values in _scalars(out).values())


LONGER = [a if a != "60" else "600" for a in TINY]  # long enough to be killed mid-run


@pytest.fixture(scope="module")
def longer_reference(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("longer") / "run")
  assert main(LONGER + ["--out", out]) == 0
  return out


@pytest.mark.parametrize("signum", [signal.SIGKILL, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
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
  # TensorBoard: every point of the uninterrupted run, once, with its value.
  for run in (0, 1):
    assert _scalars(out, run=run) == _scalars(longer_reference, run=run)


def test_nonfinite_run_is_reported_and_others_complete(tmp_path, capsys):
  # The command line refuses a non-finite rate; the runner's guard is tested with a plan
  # that has one anyway (an overflow deep in training looks the same to it).
  from nnrl.experiment import run_experiment
  from nnrl.training.runner import Runner
  out = str(tmp_path / "nan")
  plan, _ = resolve(_config(TINY + ["--out", out, "--sweep", "--sweep-actor-lrs", "0.1", "0.2", "--seeds", "1"]))
  plan = dataclasses.replace(plan, actor_lrs=(0.1, float("inf")))
  assert run_experiment(Runner(plan, False), _StopAfter(chunks=10**6)) == 0
  err = capsys.readouterr().err
  assert "asga seed 0 (actor lr inf): non-finite loss or parameters at update 0" in err
  results = json.load(open(os.path.join(out, "results", "asga.json")))
  assert results["failed_runs"] == [{"seed": 0, "actor_lr": float("inf"), "update": 0}]
  assert results["nonfinite_update"] == [-1, 0] and results["episodes"][0] == 60
  assert results["training"][1] is None and results["evaluation"][1] is None  # no score for it
  table = open(os.path.join(out, "table.md")).read()  # one row per sweep point
  assert "| asga (actor lr 0.1) |" in table and "| asga (actor lr inf) |" in table
  assert "seed 0 (actor lr inf) at update 0" in table and "| asga (actor lr inf) | failed | failed |" in table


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


def test_corrupt_checkpoint_is_refused(tmp_path, capsys):
  from nnrl.experiment import run_experiment
  from nnrl.training.runner import Runner

  out = str(tmp_path / "corrupt")
  plan, resuming = resolve(_config(TINY + ["--out", out]))
  assert run_experiment(Runner(plan, resuming), _StopAfter(chunks=1)) == 130
  with open(os.path.join(out, "checkpoints", "asga", f"{_latest_checkpoint(out):08d}.msgpack"), "r+b") as f:
    f.truncate(100)  # cut short, as by a crash in the middle of a copy
  capsys.readouterr()
  before = _tree(out)
  assert main(["--resume", out]) == 2
  err = capsys.readouterr().err.strip()
  assert "corrupt" in err and len(err.splitlines()) == 1, err
  assert _tree(out) == before


@pytest.mark.slow
def test_two_devices_give_the_one_device_results(reference_run, tmp_path):
  # Five seeds on two (CPU) devices: three runs per device (one of them padding)
  # against the reference's two runs on one device. Seeds 0 and 1 must come out
  # bit for bit the same: every file the run writes about them. Slow (about 35 s); the
  # default suite checks the same for the paper and dqn presets, and test_devices.py the
  # vectorised agent's chunk at 3 and 5 runs per device.
  out = str(tmp_path / "sharded")
  argv = TINY[:-1] + ["2"]  # --cpu-devices 2
  result = subprocess.run([sys.executable, "-m", "nnrl.train", *argv, "--seeds", "5", "--out", out],
                          capture_output=True, text=True, timeout=600)
  assert result.returncode == 0, result.stderr
  assert "sharding 5 runs over 2 devices (+1 padding run)" in result.stderr
  one, two = run_folder.load_params(reference_run, "asga"), run_folder.load_params(out, "asga")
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


@pytest.mark.slow
def test_two_processes_give_the_one_process_results(reference_run, tmp_path):
  # The several-host path on one machine: two processes of one CPU device each,
  # joined through jax.distributed (--coordinator), five seeds over both. Slow (about 50 s:
  # two processes start, compile and join); `pytest -m slow` runs it.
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
  one, two = run_folder.load_params(reference_run, "asga"), run_folder.load_params(out, "asga")
  for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:2])
  reference, joined = (json.load(open(os.path.join(d, "results", "asga.json"))) for d in (reference_run, out))
  assert reference["training"] == joined["training"][:2]
  assert reference["evaluation_returns"] == joined["evaluation_returns"][:2]


# -- the paper preset (Algorithm 1) -----------------------------------------------------------
@pytest.fixture(scope="module")
def paper_run(golden_paper_run):
  """TINY_PAPER's run, with its explanations and video (tests/conftest.py; read only)."""
  import restructure  # pylint: disable=g-import-not-at-top  (tests/golden)
  golden = [*restructure.COMMON, *restructure.CASES["paper"], "--no-explain", "--no-render"]
  assert _config(golden) == _config(TINY_PAPER)  # the same run, but for what it writes after training
  return golden_paper_run[0]


def test_paper_preset_trains_every_episode_and_compares_with_the_paper(paper_run):
  config = run_folder.load_config(paper_run)
  assert config["plan"]["agent"] == "episodic-ppo" and config["plan"]["agent_config"]["minibatch_size"] == 8
  for method in ("asga", "csga-kaiming"):
    results = json.load(open(os.path.join(paper_run, "results", f"{method}.json")))
    assert results["episodes"] == [6, 6] and results["min_actor_param"] >= 0
    with open(os.path.join(paper_run, "metrics", f"{method}.csv")) as f:
      rows = [r for r in csv.DictReader(f) if r["seed"] == "0"]
    assert [int(r["update"]) for r in rows] == list(range(6))  # an update after every episode
    assert results["env_steps"][0] == sum(int(r["length"]) for r in rows)
  table = open(os.path.join(paper_run, "table.md")).read()
  assert "| asga | " in table and "| 62.83 | 89.00 |" in table and "| 39.64 |" in table and "| csga-kaiming | " in table
  assert "asga vs" in table and "[95% CI]" in table
  with open(os.path.join(paper_run, "table.csv")) as f:
    rows = {r["method"]: r for r in csv.DictReader(f)}
  assert float(rows["csga-kaiming"]["paper_training_mean"]) == 62.83
  assert rows["csga-kaiming"]["asga_minus_this_training_difference"] != ""


def test_paper_preset_writes_its_explanations_and_a_video_per_method(paper_run):
  # The default command's outputs after training, shortened (tests/test_golden.py checks their bits).
  for name in ("explain/part_based.png", "explain/input_optimisation.png", "explain/explain.json",
               "explain/explain.md"):
    assert os.path.getsize(os.path.join(paper_run, name)) > 0, name
  videos = sorted(os.listdir(os.path.join(paper_run, "videos")))  # each method's best seed, with its explanation
  assert [name.rsplit("_seed", 1)[0] for name in videos] == ["asga", "csga-kaiming"] and videos[0].endswith(".gif")
  assert run_folder.nnrl_run_problem(paper_run) is None  # provably nnrl's, nothing else in it


@pytest.mark.slow
def test_methods_of_one_program_compile_it_once_and_train_as_they_would_alone(tmp_path):
  # csga-kaiming and csga-xavier differ only in their initial parameters (data, not code): the
  # second trains on the first's compiled chunk program, and its every output is what a run of
  # it alone writes. As a user runs it, in subprocesses.
  tiny = ["--preset", "paper", "--seeds", "2", "--episodes", "6", "--updates-per-chunk", "3", "--eval-episodes", "3",
          "--cpu-devices", "1", "--no-progress", "--no-explain", "--no-render"]
  both, alone = str(tmp_path / "both"), str(tmp_path / "alone")
  runs = {out: subprocess.run([sys.executable, "-m", "nnrl.train", *tiny, "--methods", *methods, "--out", out],
                              capture_output=True, text=True, timeout=600)
          for out, methods in ((both, ["csga-kaiming", "csga-xavier"]), (alone, ["csga-xavier"]))}
  for result in runs.values():
    assert result.returncode == 0, result.stderr
  assert "csga-xavier: the chunk program of csga-kaiming, compiled once" in runs[both].stderr
  assert "compiled once" not in runs[alone].stderr
  for name in ("params/csga-xavier.msgpack", "metrics/csga-xavier.csv"):
    assert open(os.path.join(both, name), "rb").read() == open(os.path.join(alone, name), "rb").read(), name
  timings = ("compile_s", "train_s", "steps_per_s")
  joint, single = ({k: v for k, v in json.load(open(os.path.join(out, "results", "csga-xavier.json"))).items()
                    if k not in timings} for out in (both, alone))
  assert joint == single
  # That nothing is shared where the code differs (asga's projection is another program) is
  # tests/test_golden.py's paper case: asga then csga-kaiming, each bit for bit as recorded.


def test_paper_preset_interrupted_and_resumed_equals_uninterrupted(paper_run, tmp_path):
  from nnrl.experiment import run_experiment
  from nnrl.training.runner import Runner
  out = str(tmp_path / "paper_interrupted")
  plan, resuming = resolve(_config(TINY_PAPER + ["--out", out, "--checkpoint-every", "1"]))
  assert run_experiment(Runner(plan, resuming), _StopAfter(chunks=3)) == 130  # asga done, csga-kaiming part-way
  assert os.path.exists(os.path.join(out, "results", "asga.json"))
  assert not os.path.exists(os.path.join(out, "results", "csga-kaiming.json"))
  assert main(["--resume", out, "--no-progress"]) == 0
  for method in ("asga", "csga-kaiming"):
    _same_results(paper_run, out, method)
  assert open(os.path.join(out, "table.md")).read() == open(os.path.join(paper_run, "table.md")).read()


@pytest.mark.slow
def test_paper_preset_on_two_devices_gives_the_one_device_results(paper_run, tmp_path):
  out = str(tmp_path / "paper_sharded")
  argv = TINY_PAPER[:-1] + ["2"]
  result = subprocess.run([sys.executable, "-m", "nnrl.train", *argv, "--seeds", "5", "--methods", "asga",
                           "--out", out], capture_output=True, text=True, timeout=600)
  assert result.returncode == 0, result.stderr
  one, two = run_folder.load_params(paper_run, "asga"), run_folder.load_params(out, "asga")
  for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:2])


@pytest.mark.slow
@pytest.mark.parametrize("xla_flags", [None, "--xla_cpu_max_isa=AVX2"])
def test_seeds_0_and_1_train_the_same_beside_3_more(paper_run, tmp_path, xla_flags):
  # A run is a function of its settings and its seed, not of the runs beside it (issue 25):
  # --seeds 5 on one device gives seeds 0 and 1 the bits of --seeds 2. On an FMA CPU that needs
  # nnrl's vector-ISA cap, which the command line sets itself whatever the user's XLA_FLAGS
  # (unset, or AVX2: what an AVX-512 CPU runs when told to take the AVX2 code path).
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  if xla_flags:
    env["XLA_FLAGS"] = xla_flags
  out = str(tmp_path / "five")
  result = subprocess.run([sys.executable, "-m", "nnrl.train", *TINY_PAPER[:3], "--seeds", "5", *TINY_PAPER[5:],
                           "--out", out], capture_output=True, text=True, timeout=600, env=env)
  assert result.returncode == 0, result.stderr
  config = run_folder.load_config(out)
  assert config["seeds"] == 5
  for method in ("asga", "csga-kaiming"):
    two, five = run_folder.load_params(paper_run, method), run_folder.load_params(out, method)
    for a, b in zip(jax.tree.leaves(two), jax.tree.leaves(five), strict=True):
      np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:2])


# -- the dqn preset -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("dqn") / "run")
  # With the explanations and the videos: every output of a DQN run is checked once.
  assert main([a for a in TINY_DQN if a not in ("--no-explain", "--no-render")] + ["--out", out]) == 0
  return out


@pytest.mark.slow
def test_dqn_run_writes_every_output(dqn_run):
  out = dqn_run
  config = run_folder.load_config(out)
  assert config["plan"]["agent"] == "dqn" and config["plan"]["agent_config"]["buffer_size"] == 1000
  for method in ("dqn-asga", "dqn"):
    results = json.load(open(os.path.join(out, "results", f"{method}.json")))
    assert results["episodes"] == [60, 60] and len(results["evaluation_returns"][0]) == 8
    params = run_folder.load_params(out, method)
    assert set(params) == {"q", "target", "value", "target_value"}
    lowest = min(float(np.min(x)) for x in jax.tree.leaves((params["q"], params["target"])))
    assert (lowest >= 0) if method == "dqn-asga" else (lowest < 0), (method, lowest)
    for name in (f"metrics/{method}.csv", f"explain/part_based_{method}.png",
                 f"explain/input_optimisation_{method}.png"):
      assert os.path.getsize(os.path.join(out, name)) > 0, name
  assert len(os.listdir(os.path.join(out, "videos"))) == 2
  table = open(os.path.join(out, "table.md")).read()
  assert "| dqn-asga | " in table and "dqn-asga vs" in table and "| dqn | " in table
  points = _scalars(out, "dqn-asga")
  assert [step for tag, step in points if tag == "episode/return"] == list(range(60))
  assert {tag for tag, _ in points} >= {"update/loss", "update/q_mean", "update/epsilon",
                                        "episode/chosen_action_probability"}


@pytest.mark.slow
def test_dqn_interrupted_and_resumed_equals_uninterrupted(dqn_run, tmp_path):
  # The replay buffer, the target network and epsilon's schedule travel in the checkpoint:
  # with any of them lost the resumed run would learn from other samples.
  from nnrl.experiment import run_experiment
  from nnrl.training.runner import Runner
  out = str(tmp_path / "dqn_interrupted")
  plan, resuming = resolve(_config(TINY_DQN + ["--out", out, "--checkpoint-every", "1"]))
  assert run_experiment(Runner(plan, resuming), _StopAfter(chunks=3)) == 130  # dqn-asga part-way
  assert not os.path.exists(os.path.join(out, "results", "dqn-asga.json"))
  assert main(["--resume", out, "--no-progress"]) == 0
  for method in ("dqn-asga", "dqn"):
    _same_results(dqn_run, out, method)
  assert all(len(values) == 1 for values in _scalars(out, "dqn-asga").values())


@pytest.mark.slow
def test_dqn_on_two_devices_gives_the_one_device_results(dqn_run, tmp_path):
  out = str(tmp_path / "dqn_sharded")
  argv = TINY_DQN[:-1] + ["2"]
  result = subprocess.run([sys.executable, "-m", "nnrl.train", *argv, "--seeds", "3", "--methods", "dqn-asga",
                           "--out", out], capture_output=True, text=True, timeout=600)
  assert result.returncode == 0, result.stderr
  one, two = run_folder.load_params(dqn_run, "dqn-asga"), run_folder.load_params(out, "dqn-asga")
  for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[:2])


@pytest.mark.slow
def test_default_command_end_to_end(tmp_path):
  # The main job as a user runs it (3 methods x 5 seeds, paper preset, explain),
  # shortened to 1000 episodes. `pytest -m slow` runs it.
  out = str(tmp_path / "paper")
  result = subprocess.run([sys.executable, "-m", "nnrl.train", "--episodes", "1000", "--out", out, "--no-progress"],
                          capture_output=True, text=True, timeout=1800)
  assert result.returncode == 0, result.stderr
  for method in ("asga", "csga-kaiming", "csga-xavier"):
    results = json.load(open(os.path.join(out, "results", f"{method}.json")))
    assert results["episodes"] == [1000] * 5 and results["min_actor_param"] >= 0
  for name in ("table.md", "training.png", "explain/part_based.png", "explain/input_optimisation.png",
               "explain/explain.json", "explain/explain.md"):
    assert os.path.getsize(os.path.join(out, name)) > 0, name
  assert sorted(os.listdir(os.path.join(out, "videos")))[0].startswith("asga_seed")
  explained = json.load(open(os.path.join(out, "explain", "explain.json")))
  for method in ("asga", "csga-kaiming", "csga-xavier"):
    assert explained["methods"][method]["mean"]["cancellation_ratio"] == 0.0
