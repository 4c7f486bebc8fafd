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
import os
import shutil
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

# The test files that take longest (compiles and training subprocesses), longest first. pytest-xdist
# hands each worker whole files in collection order (pyproject: --dist loadfile
# --no-loadscope-reorder), so starting the long ones first keeps one worker from running the
# longest file alone at the end. Only the order changes, never what runs.
_LONGEST_FIRST = ("test_train.py", "test_episodic_ppo.py", "test_distillation.py", "test_golden.py", "test_cli.py",
                  "test_study_cli.py", "test_dqn.py", "test_env_seam.py", "test_config.py", "test_vectorised_ppo.py",
                  "test_explain.py")


def pytest_collection_modifyitems(items):
  rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
  items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def finished_tiny_run(tmp_path_factory, worker_id):
  """A finished ``python -m nnrl.train`` run of cli_helpers.TINY, trained once per test session.

  The test files that need one (tests/test_cli.py, tests/test_config.py) may run on different
  pytest-xdist workers: the first to ask trains it, under a lock in the session's own folder
  (``getbasetemp().parent`` is shared by the workers of one session, and by no other session),
  and the others wait for it. Read only: copy it to change it.
  """
  from cli_helpers import TINY, run_command  # pylint: disable=g-import-not-at-top
  root = tmp_path_factory.getbasetemp()
  if worker_id != "master":
    root = root.parent
  folder = root / "finished-tiny-run"
  with open(root / "finished-tiny-run.lock", "w") as lock:
    fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
    if not (folder / "done").exists():
      shutil.rmtree(folder, ignore_errors=True)
      folder.mkdir()
      result = run_command(TINY + ["--out", str(folder / "run")], cwd=str(folder), timeout=300)
      assert result.returncode == 0, result.stderr
      (folder / "done").write_text("")
  return str(folder / "run")
