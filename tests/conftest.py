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
import os
import shutil
import tempfile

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
