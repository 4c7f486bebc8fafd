"""The command lines as users run them (``python -m nnrl.train``, ``python -m nnrl.explain``),
in subprocesses, under hostile conditions.

* every bad input: exit code 2, one line on stderr, and the file system untouched;
* a folder nnrl did not write is never replaced, ``--overwrite`` or not;
* one process per run folder: a second one refuses at once naming the first's PID, and the
  folder of a dead process is taken over;
* failing writes (a file-size limit, a full disk) stop the run within seconds with one line
  and exit code 74, and ``--resume`` then ends bitwise where an undisturbed run ends;
* a run killed before its first checkpoint resumes from the beginning;
* SIGINT in the finishing phase stops at once and names the command that finishes the job.
"""

import concurrent.futures
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from cli_helpers import TINY, run_command as _run, snapshot as _snapshot
from nnrl.runs import run_folder

LONGER = [a if a != "60" else "600" for a in TINY]
TINY_PAPER = ["--methods", "asga", "--seeds", "2", "--episodes", "40", "--updates-per-chunk", "10",
              "--eval-episodes", "8", "--no-progress", "--no-explain", "--no-render", "--cpu-devices", "1"]
TINY_DQN = ["--preset", "dqn", "--methods", "dqn-asga", "--seeds", "2", "--episodes", "40", "--updates-per-chunk", "10",
            "--eval-episodes", "8", "--no-progress", "--no-explain", "--no-render", "--cpu-devices", "1"]


def _mjcf(tmp, name, text):
  path = os.path.join(tmp, name)
  with open(path, "w") as f:
    f.write(text)
  return path


# -- the bad-input table --------------------------------------------------------------------
# (id, extra arguments, text the one error line must contain). "{tmp}" is the case's folder.
TRAIN_CASES = [
    ("unknown-method", ["--methods", "nope"], "--methods 'nope' is not one of asga, csga-kaiming"),
    ("no-methods", ["--methods"], "--methods"),
    ("twice", ["--methods", "asga", "asga"], "lists a method twice"),
    ("unknown-preset", ["--preset", "foo"], "--preset 'foo' is not one of paper, deepbots"),
    ("zero-seeds", ["--seeds", "0"], "--seeds must be > 0"),
    ("negative-episodes", ["--episodes=-3"], "--episodes must be > 0"),
    ("zero-actor-lr", ["--actor-lr", "0"], "--actor-lr must be > 0"),
    ("negative-critic-lr", ["--critic-lr=-1"], "--critic-lr must be > 0"),
    ("zero-rate", ["--exponential-rate", "0"], "--exponential-rate must be > 0"),
    ("nan-actor-lr", ["--actor-lr", "nan"], "--actor-lr must be a finite number, got nan"),
    ("inf-critic-lr", ["--critic-lr", "inf"], "--critic-lr must be a finite number, got inf"),
    ("nan-reset-noise", ["--reset-noise", "nan"], "--reset-noise must be a finite number, got nan"),
    ("inf-reset-noise", ["--reset-noise", "inf"], "--reset-noise must be a finite number, got inf"),
    ("negative-reset-noise", ["--reset-noise=-0.1"], "--reset-noise must be >= 0"),
    ("inf-sweep-lr", ["--sweep", "--sweep-actor-lrs", "0.1", "inf"], "--sweep-actor-lrs must be a finite number"),
    ("empty-sweep", ["--sweep", "--sweep-actor-lrs"], "--sweep-actor-lrs"),
    ("sweep-and-actor-lr", ["--sweep", "--actor-lr", "0.05"], "--actor-lr 0.05 with --sweep"),
    ("minibatch-does-not-divide", ["--minibatch-size", "48"], "minibatch-size 48 does not divide"),
    ("unknown-optimizer", ["--actor-optimizer", "foo"], "actor-optimizer 'foo' is not one of sgd, adam"),
    ("dqn-method-with-ppo-preset", ["--methods", "dqn-asga"], "method 'dqn-asga' trains a DQN agent"),
    ("huge-seeds", ["--seeds", "10000000"], "--seeds must be at most 100,000"),
    ("huge-episodes", ["--episodes", "1000000000000"], "--episodes must be at most 10,000,000"),
    ("huge-num-envs", ["--num-envs", "100000000"], "--num-envs must be at most 1,000,000"),
    ("huge-eval-episodes", ["--eval-episodes", "10000000000000"], "--eval-episodes must be at most 1,000,000"),
    ("huge-updates-per-chunk", ["--updates-per-chunk", "1000000000"], "is more than the"),
    ("out-of-memory", ["--seeds", "20000", "--episodes", "1000000", "--updates-per-chunk", "10"],
     "GiB of memory"),
    ("negative-cpu-devices", ["--cpu-devices=-1"], "--cpu-devices must be in 0..4096"),
    ("unknown-env-model", ["--env-model", "foo"], "--env-model 'foo' is not one of rolling, contact"),
    ("unknown-env", ["--env", "foo"], "unknown env 'foo': choose from wheeled-cartpole"),
    ("missing-mjcf", ["--mjcf", "/nonexistent/model.xml"], "/nonexistent/model.xml: MJCF file not found"),
    ("non-xml-mjcf", ["--mjcf", "{tmp}/garbage.xml"], "malformed MJCF"),
    ("jointless-mjcf", ["--mjcf", "{tmp}/jointless.xml"], "model has no joint named 'cart_x', 'pole_hinge'"),
    ("malformed-seeds", ["--seeds", "x"], "Error parsing --seeds"),
    ("unknown-flag", ["--bogus", "3"], "Unrecognized options: --bogus"),
    ("typo", ["--sedes", "3"], "Unrecognized options: --sedes, 3 (did you mean --seeds?)"),
    ("process-id-alone", ["--process-id", "1"], "--num-processes and --process-id need --coordinator"),
    ("process-id-range", ["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "2"],
     "--process-id must be in 0..1"),
    ("num-envs-with-paper", ["--preset", "paper", "--num-envs", "16"],
     "--num-envs does not apply to preset 'paper' (agent episodic-ppo)"),
    ("minibatch-larger-than-episode", ["--preset", "paper", "--minibatch-size", "500"],
     "minibatch-size 500 is larger than an episode can be (at most 195 steps)"),
    ("out-under-a-file", ["--out", "{tmp}/a_file/run"], "cannot be created"),
    ("out-is-a-file", ["--out", "{tmp}/a_file"], "exists and is not a folder"),
    ("out-name-too-long", ["--out", "{tmp}/" + "x" * 300], "cannot be created: File name too long"),
    ("out-empty", ["--out", " "], "--out is empty"),
    ("out-foreign-config", ["--out", "{tmp}/foreign", "--overwrite"], "is not an nnrl run"),
    ("out-foreign-files", ["--out", "{tmp}/notes", "--overwrite"], "is a non-empty folder that is not an nnrl run"),
    ("dqn-buffer-smaller-than-minibatch", ["--preset", "dqn", "--buffer-size", "100"],
     "buffer-size 100 is smaller than a minibatch (512)"),
    ("dqn-epsilon-above-1", ["--preset", "dqn", "--epsilon-end", "1.5"], "epsilon-end must be in [0, 1], got 1.5"),
    ("dqn-negative-epsilon", ["--preset", "dqn", "--epsilon-start=-0.1"], "epsilon-start must be in [0, 1], got -0.1"),
    ("dqn-nan-epsilon", ["--preset", "dqn", "--epsilon-start", "nan"], "--epsilon-start must be a finite number"),
    ("dqn-target-period-zero", ["--preset", "dqn", "--target-update-period", "0"],
     "--target-update-period must be > 0, got 0"),
    ("dqn-learning-never-starts", ["--preset", "dqn", "--learning-starts", "60000"], "learning would never start"),
    ("ppo-method-with-dqn-preset", ["--preset", "dqn", "--methods", "asga"],
     "method 'asga' trains a PPO agent, preset 'dqn' a DQN one: use it with --preset paper or deepbots or vectorised "
     "or tuned"),
    ("advantage-with-vectorised", ["--advantage", "mc"], "--advantage does not apply to preset 'vectorised'"),
    ("negative-max-grad-norm", ["--max-grad-norm=-1"], "max-grad-norm must be >= 0 (0: no clipping), got -1.0"),
    ("negative-entropy-coef", ["--entropy-coef=-1"], "entropy-coef must be >= 0 (0: no entropy bonus), got -1.0"),
    ("rollout-length-with-dqn", ["--preset", "dqn", "--rollout-length", "8"],
     "--rollout-length does not apply to preset 'dqn' (agent dqn)"),
    ("buffer-size-with-ppo", ["--buffer-size", "1000"], "--buffer-size does not apply to preset 'vectorised'"),
    ("dqn-out-of-memory", ["--preset", "dqn", "--seeds", "2000", "--buffer-size", "50000000"], "GiB of memory"),
    ("resume-missing", ["--resume", "{tmp}/missing"], "config.json is missing"),
    ("resume-not-json", ["--resume", "{tmp}/badjson"], "is not valid JSON"),
    ("resume-foreign", ["--resume", "{tmp}/foreign"], "was not written by this version of nnrl"),
]


def _prepare_case(tmp):
  """The files the cases point at."""
  _mjcf(tmp, "garbage.xml", "this is not xml")
  _mjcf(tmp, "jointless.xml", "<mujoco><worldbody><body><geom size='0.1'/></body></worldbody></mujoco>")
  with open(os.path.join(tmp, "a_file"), "w") as f:
    f.write("a file")
  for name in ("foreign", "badjson"):
    os.makedirs(os.path.join(tmp, name))
  with open(os.path.join(tmp, "foreign", "config.json"), "w") as f:
    json.dump({"name": "app"}, f)
  with open(os.path.join(tmp, "foreign", "thesis.tex"), "w") as f:
    f.write("draft")
  with open(os.path.join(tmp, "badjson", "config.json"), "w") as f:
    f.write("{not json")
  os.makedirs(os.path.join(tmp, "notes"))
  with open(os.path.join(tmp, "notes", "notes.txt"), "w") as f:
    f.write("precious")


@pytest.fixture(scope="module")
def train_outcomes(tmp_path_factory):
  """Runs every case of TRAIN_CASES at once (a pool of threads, each waiting on a process):
  {id: (result, before, after)}.

  Every folder is made and filled here, in this thread, before the pool starts: pytest's
  tmp_path_factory is not thread-safe (it creates its base folder lazily, and two threads
  creating it at once make mktemp reject the other's paths). The workers only start a
  subprocess and wait for it; each case has its own folder, its own cwd and its own --out.
  """
  prepared = []
  for name, extra, _ in TRAIN_CASES:
    tmp = str(tmp_path_factory.mktemp(name))
    _prepare_case(tmp)
    args = [a.replace("{tmp}", tmp) for a in extra]
    has_out = any(a in ("--out", "--resume") for a in args)
    base = TINY_PAPER if "paper" in args else TINY_DQN if "dqn" in args else TINY
    argv = (args if args[:1] == ["--resume"] else base + ([] if has_out else ["--out", f"{tmp}/out"]) + args)
    prepared.append((name, tmp, argv, _snapshot(tmp)))

  with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
    results = list(pool.map(lambda case: _run(case[2], cwd=case[1], timeout=300), prepared))
  return {name: (result, before, _snapshot(tmp)) for (name, tmp, _, before), result in zip(prepared, results)}


@pytest.mark.parametrize("name, message", [(c[0], c[2]) for c in TRAIN_CASES], ids=[c[0] for c in TRAIN_CASES])
def test_bad_input_is_one_line_exit_2_nothing_written(train_outcomes, name, message):
  result, before, after = train_outcomes[name]
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 2, result.stderr[-2000:]
  assert len(lines) == 1 and lines[0].startswith("nnrl.train: error: "), result.stderr[-2000:]
  assert message in lines[0], lines[0]
  assert after == before  # nothing written, nothing removed


def test_an_immutable_parent_folder_is_one_line_exit_2(tmp_path):
  locked = tmp_path / "immutable"
  locked.mkdir()
  if subprocess.run(["chattr", "+i", str(locked)], capture_output=True).returncode:
    pytest.skip("chattr +i is not available here")
  try:
    result = _run(TINY + ["--out", str(locked / "run")], cwd=str(tmp_path))
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert "cannot be created: Operation not permitted" in lines[0]
    assert os.listdir(locked) == []
  finally:
    subprocess.run(["chattr", "-i", str(locked)], check=True)


def test_explain_bad_input_is_one_line_exit_2_nothing_written(tmp_path):
  tmp = str(tmp_path)
  _prepare_case(tmp)
  run = os.path.join(tmp, "run")
  os.makedirs(os.path.join(run, "params"))
  with open(os.path.join(run, "config.json"), "w") as f:
    json.dump({"format": run_folder.FORMAT, "methods": ["asga"], "seeds": 2}, f)
  cases = [
      ([os.path.join(tmp, "missing")], "config.json is missing"),
      ([os.path.join(tmp, "foreign")], "was not written by this version of nnrl"),
      ([os.path.join(tmp, "badjson")], "is not valid JSON"),
      ([run], "has no trained parameters"),
      ([run, "--methods", "nope"], "has no method nope"),
      ([run, "--seed", "2"], "--seed 2: the run has seeds 0..1"),
      ([run, "--episodes", "0"], "argument --episodes: must be a finite number > 0, got 0"),
      ([run, "--lr", "nan"], "argument --lr: must be a finite number > 0, got nan"),
      ([run, "--baseline", "1.5"], "argument --baseline: must be in [0, 1] (the observation range), got 1.5"),
      ([run, "--baseline", "nan"], "argument --baseline: must be in [0, 1]"),
      ([run, "--baseline", "0.5", "0.5"], "argument --baseline: give 1 or 4 values (one per input), got 2"),
      ([run, "--bogus"], "Unrecognized options: --bogus"),
      ([run, "--metods", "asga"], "Unrecognized options: --metods, asga (did you mean --methods?)"),
      ([run, "--methods"], "--methods is empty"),
      ([], "the following arguments are required: RUN_DIR"),
  ]
  before = _snapshot(tmp)
  # The cases share one folder safely: the workers only wait on processes, every file was made
  # above in this thread, and each case is refused before nnrl.explain locks or writes anything
  # (the snapshot below would show it); no .lock file exists for check_free to contend on.
  with concurrent.futures.ThreadPoolExecutor(max_workers=3) as pool:
    results = list(pool.map(lambda case: _run(case[0], cwd=tmp, module="nnrl.explain", timeout=120), cases))
  for (args, message), result in zip(cases, results):
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, (args, result.stderr)
    assert lines[0].startswith("nnrl.explain: error: ") and message in lines[0], (args, lines)
  assert _snapshot(tmp) == before


# -- whose folder ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def finished_run(finished_tiny_run):
  return finished_tiny_run  # tests/conftest.py: one per session, read only


def test_overwrite_never_deletes_what_nnrl_did_not_write(finished_run, tmp_path):
  # The adversarial probe's case: some config.json, a thesis, a source folder.
  project = tmp_path / "p"
  (project / "src").mkdir(parents=True)
  (project / "config.json").write_text('{"name": "app"}')
  (project / "thesis.tex").write_text("draft")
  before = _snapshot(str(tmp_path))
  result = _run(TINY + ["--out", str(project), "--overwrite"], cwd=str(tmp_path))
  assert result.returncode == 2 and "is not an nnrl run" in result.stderr
  assert _snapshot(str(tmp_path)) == before
  # An nnrl run with a file of the user's added: refused too, and nothing removed.
  run = tmp_path / "run"
  shutil.copytree(finished_run, run)
  (run / "metrics" / "my_analysis.ipynb").write_text("{}")
  before = _snapshot(str(run))
  result = _run(TINY + ["--out", str(run), "--overwrite"], cwd=str(tmp_path))
  assert result.returncode == 2 and "'metrics/my_analysis.ipynb', which nnrl does not write" in result.stderr
  assert _snapshot(str(run)) == before


def _wait_for(predicate, process, timeout=300):
  deadline = time.time() + timeout
  while not predicate():
    assert process.poll() is None, process.communicate()[1][-3000:]
    assert time.time() < deadline, "timed out"
    time.sleep(0.02)


@pytest.mark.slow
def test_one_process_per_run_folder(finished_run, tmp_path):
  out = str(tmp_path / "busy")
  first = subprocess.Popen([sys.executable, "-m", "nnrl.train", *LONGER, "--out", out], cwd=str(tmp_path),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  _wait_for(lambda: os.path.exists(os.path.join(out, "config.json")), first)
  # Stopped, the first run holds its folder for as long as the others take to start: on a slow
  # machine it could otherwise finish first and let them in (CI saw explain succeed).
  first.send_signal(signal.SIGSTOP)
  config_before = open(os.path.join(out, "config.json")).read()
  others = [
      (TINY + ["--out", out, "--overwrite", "--seeds", "3"], "nnrl.train"),  # another run into the folder
      (["--resume", out], "nnrl.train"),
  ]
  results = [_run(args, cwd=str(tmp_path), timeout=120) for args, _ in others]
  results.append(_run([out], cwd=str(tmp_path), module="nnrl.explain", timeout=120))
  for result in results:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 75 and len(lines) == 1, result.stderr
    assert f"is in use by process {first.pid} (nnrl.train)" in lines[0], lines[0]
  first.send_signal(signal.SIGCONT)
  assert first.poll() is None  # the first run goes on, undisturbed
  first.send_signal(signal.SIGKILL)
  first.communicate(timeout=60)
  assert open(os.path.join(out, "config.json")).read() == config_before
  # The dead process's lock is taken over at once.
  result = _run(["--resume", out, "--no-progress"], cwd=str(tmp_path))
  assert result.returncode == 0, result.stderr
  assert os.path.exists(os.path.join(out, "results", "asga.json"))


def _same_outputs(a, b):
  for name in ("metrics/asga.csv", "params/asga.msgpack", "table.md"):
    with open(os.path.join(a, name), "rb") as fa, open(os.path.join(b, name), "rb") as fb:
      assert fa.read() == fb.read(), name
  ra, rb = (json.load(open(os.path.join(d, "results", "asga.json"))) for d in (a, b))
  assert ra["evaluation_returns"] == rb["evaluation_returns"] and ra["training"] == rb["training"]


@pytest.fixture(scope="module")
def longer_run(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("longer") / "run")
  result = _run(LONGER + ["--out", out], cwd=os.path.dirname(out))
  assert result.returncode == 0, result.stderr
  return out


@pytest.mark.slow
@pytest.mark.parametrize("limit_kb, fails_in", [(8, "checkpoints"), (70, "training.png")])
def test_a_file_size_limit_fails_fast_and_resumes_to_the_same_result(longer_run, tmp_path, limit_kb, fails_in):
  # 8 KB: smaller than the first checkpoint (about 58 KB); 70 KB: larger, but smaller than
  # the report's figure (about 85 KB), so the run trains to the end and fails in the report.
  out = str(tmp_path / "limited")
  start = time.time()
  result = _run(LONGER + ["--out", out, "--checkpoint-every", "1"], cwd=str(tmp_path),
                prefix=("bash", "-c", f'ulimit -f {limit_kb}; exec "$@"', "bash"))
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 74, result.stderr[-3000:]
  assert lines[-1].startswith("nnrl.train: error: cannot write ") and "File too large" in lines[-1], lines[-1]
  assert fails_in in lines[-1] and f"--resume {out}" in lines[-1]
  assert sum(line.startswith("nnrl.train: error") or "Traceback" in line for line in lines) == 1
  assert time.time() - start < 120
  resumed = _run(["--resume", out, "--no-progress"], cwd=str(tmp_path))
  assert resumed.returncode == 0, resumed.stderr
  _same_outputs(longer_run, out)


@pytest.mark.slow
def test_a_full_disk_fails_fast_and_resumes_to_the_same_result(longer_run, tmp_path):
  disk = tmp_path / "disk"
  disk.mkdir()
  mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k", "tmpfs", str(disk)], capture_output=True)
  if mounted.returncode:
    pytest.skip("cannot mount a small tmpfs here: " + mounted.stderr.decode().strip())
  try:
    out = str(disk / "run")
    result = _run(LONGER + ["--out", out, "--checkpoint-every", "1"], cwd=str(tmp_path))
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 74, result.stderr[-3000:]
    assert "No space left on device" in lines[-1] and f"--resume {out}" in lines[-1], lines[-1]
    moved = str(tmp_path / "run")
    shutil.copytree(out, moved)  # a bigger disk
  finally:
    subprocess.run(["umount", str(disk)], check=True)
  resumed = _run(["--resume", moved, "--no-progress"], cwd=str(tmp_path))
  assert resumed.returncode == 0, resumed.stderr
  _same_outputs(longer_run, moved)


@pytest.mark.slow
def test_killed_before_the_first_checkpoint_resumes_from_the_beginning(longer_run, tmp_path):
  out = str(tmp_path / "early")
  process = subprocess.Popen([sys.executable, "-m", "nnrl.train", *LONGER, "--out", out], cwd=str(tmp_path),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  _wait_for(lambda: os.path.exists(os.path.join(out, "config.json")), process)
  process.send_signal(signal.SIGKILL)  # while it compiles
  process.communicate(timeout=60)
  assert not os.path.exists(os.path.join(out, "checkpoints"))
  again = _run(LONGER + ["--out", out], cwd=str(tmp_path))  # a plain rerun points to --resume ...
  assert again.returncode == 2 and f"pass --resume {out}" in again.stderr
  resumed = _run(["--resume", out, "--no-progress"], cwd=str(tmp_path))  # ... which works
  assert resumed.returncode == 0, resumed.stderr
  assert "no checkpoint yet, starting from the beginning" in resumed.stderr
  _same_outputs(longer_run, out)


@pytest.mark.slow
def test_sigint_in_the_finishing_phase_stops_and_names_what_is_left(tmp_path):
  out = str(tmp_path / "finishing")
  args = [a for a in TINY if a not in ("--no-explain", "--no-render")] + ["--out", out]
  process = subprocess.Popen([sys.executable, "-m", "nnrl.train", *args], cwd=str(tmp_path),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  # The figure is the last output before the explanations, then the videos.
  _wait_for(lambda: os.path.exists(os.path.join(out, "training.png")), process)
  time.sleep(1)  # past the figure's last lines: the explanations take seconds more
  process.send_signal(signal.SIGINT)
  start = time.time()
  _, err = process.communicate(timeout=60)
  assert process.returncode == 130, err
  stopped_in = time.time() - start
  assert stopped_in < 30, (stopped_in, err[-2000:])
  assert os.path.exists(os.path.join(out, "results", "asga.json"))  # the training outputs are kept
  # What is left: the explanations and the videos, or only the videos when the signal landed
  # inside a finaliser (Python drops the exception; the runner stops after that step).
  redo = err.split("Finish with:\n", 1)[1].strip().splitlines()[0]
  commands = [c.split() for c in redo.split(" && ")]
  assert [c[:2] for c in commands] in ([["python", "-m"]] * 2, [["python", "-m"]]), redo
  assert [c[2] for c in commands] in (["nnrl.explain", "nnrl.render"], ["nnrl.render"]), redo
  for command in commands:
    finished = _run(command[3:], cwd=str(tmp_path), module=command[2])
    assert finished.returncode == 0, finished.stderr
  assert os.path.exists(os.path.join(out, "explain", "explain.json")) and os.listdir(os.path.join(out, "videos"))
