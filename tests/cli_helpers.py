"""What the tests of the command lines share (tests/test_cli.py, tests/test_config.py)."""

import os
import subprocess
import sys

# A run small enough for the test suite: 1 method, 2 seeds, a few seconds of training.
TINY = ["--preset", "vectorised", "--methods", "asga", "--seeds", "2", "--episodes", "60", "--num-envs", "8",
        "--rollout-length", "16", "--minibatch-size", "32", "--update-epochs", "2", "--updates-per-chunk", "2",
        "--eval-episodes", "8", "--no-progress", "--no-explain", "--no-render", "--cpu-devices", "1"]


def run_command(args, cwd, module="nnrl.train", timeout=600, env=None, prefix=()):
  """``python -m <module> <args>`` in a subprocess, as a user runs it."""
  return subprocess.run([*prefix, sys.executable, "-m", module, *args], cwd=cwd, capture_output=True, text=True,
                        timeout=timeout, env=env)


def snapshot(root):
  """Every path under root with its size, modification time and mode: 'untouched' means equal."""
  found = {}
  for directory, folders, files in os.walk(root):
    for name in folders + files:
      path = os.path.join(directory, name)
      stat = os.lstat(path)
      found[os.path.relpath(path, root)] = (stat.st_size, stat.st_mtime_ns, stat.st_mode)
  return found
