"""Shared test set-up: an XLA compilation cache for this test session only, and nnrl's vector-ISA cap.

Many tests compile the same small training program (in this process and in subprocesses of
``python -m nnrl.train``); the cache makes the second compile of an identical program a disk
read. It is a fresh folder per session, removed at the end, not one shared under /tmp: JAX
writes cache entries in place (no rename), so a process killed while writing one (the tests
SIGKILL runs while they compile) or another test session on the machine could leave an entry
that later sessions would read. Set JAX_COMPILATION_CACHE_DIR yourself to keep a cache across
sessions.
"""

import atexit
import fcntl
import json
import os
import shutil
import sys
import tempfile

import pytest

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
  _CACHE = tempfile.mkdtemp(prefix="nnrl-test-jax-cache-")
  os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
  atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

# What nnrl's command lines do first (nnrl.training.devices.cap_vector_isa), before JAX starts:
# the tests that train in this process must compute as `python -m nnrl.train` does.
from nnrl.training import devices  # noqa: E402

devices.cap_vector_isa()

# tests/golden/restructure.py: the golden cases' commands and how their outputs are digested.
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "golden"))

# The test files that take longest (compiles and training subprocesses), longest first. pytest-xdist
# hands each worker whole files in collection order (pyproject: --dist loadfile
# --no-loadscope-reorder), so starting the long ones first keeps one worker from running the
# longest file alone at the end. test_golden.py comes second, so that the other worker starts
# its paper run (golden_paper_run, below) at once and has it done when test_train.py's paper tests
# ask for it. Only the order changes, never what runs.
_LONGEST_FIRST = ("test_train.py", "test_golden.py", "test_episodic_ppo.py", "test_distillation.py", "test_cli.py",
                  "test_study_cli.py", "test_dqn.py", "test_env_seam.py", "test_config.py", "test_vectorised_ppo.py",
                  "test_explain.py")


def pytest_collection_modifyitems(items):
  rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
  items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def _once_per_session(tmp_path_factory, worker_id, name, make):
  """The folder ``name`` of this test session, filled by ``make(folder)`` the first time any worker asks.

  The pytest-xdist workers of one session share ``getbasetemp().parent`` (and no other session
  does): the first to ask makes the folder under a lock there, and the others wait for it.
  """
  root = tmp_path_factory.getbasetemp()
  if worker_id != "master":
    root = root.parent
  folder = root / name
  with open(root / f"{name}.lock", "w") as lock:
    fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
    if not (folder / "done").exists():
      shutil.rmtree(folder, ignore_errors=True)
      folder.mkdir()
      make(folder)
      (folder / "done").write_text("")
  return folder


@pytest.fixture(scope="session")
def finished_tiny_run(tmp_path_factory, worker_id):
  """A finished ``python -m nnrl.train`` run of cli_helpers.TINY, trained once per test session.

  For the test files that need one (tests/test_cli.py, tests/test_config.py, tests/test_train.py),
  on whichever pytest-xdist workers they run. Read only: copy it to change it.
  """
  from cli_helpers import TINY, run_command  # pylint: disable=g-import-not-at-top

  def train(folder):
    result = run_command(TINY + ["--out", str(folder / "run")], cwd=str(folder), timeout=300)
    assert result.returncode == 0, result.stderr

  return str(_once_per_session(tmp_path_factory, worker_id, "finished-tiny-run", train) / "run")


@pytest.fixture(scope="session")
def golden_paper_run(tmp_path_factory, worker_id):
  """tests/golden/restructure.py's ``paper`` case (the default command, shortened), run once per
  test session as a user runs it: (its run folder, the digests and the values of what it wrote).

  The digests and values are taken as soon as the run ends, before any other test reads the
  folder: tests/test_golden.py compares them with the record, tests/test_train.py's paper tests
  use the folder as their uninterrupted yardstick and read its explanations and video. Read only.
  """
  import restructure  # pylint: disable=g-import-not-at-top  (tests/golden: on sys.path, above)

  def run(folder):
    digests, values = restructure.run_case("paper", str(folder / "run"))
    (folder / "record.json").write_text(json.dumps({"digests": digests, "values": values}))

  folder = _once_per_session(tmp_path_factory, worker_id, "golden-paper-run", run)
  record = json.loads((folder / "record.json").read_text())
  return str(folder / "run"), record["digests"], record["values"]
