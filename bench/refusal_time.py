"""How long each command line takes to refuse bad input, and what it imported to do so.

``python bench/refusal_time.py [--trees TREE ...] [--runs 5] [--no-append]``

A typo, an unknown method or a value out of range is refused before anything is written, with one
line and exit code 2 (``nnrl.command_line``); that answer should come at once, without loading JAX,
optax, flax, MuJoCo or Brax (issue 29). For each command and one bad command line of it, this runs
``python -m nnrl.<command> ...`` in a fresh subprocess ``--runs`` times and reports the median wall
time, then once more through a wrapper that lists the heavy packages in ``sys.modules`` at exit.

``--trees``: nnrl checkouts to compare (each put first on ``PYTHONPATH``), the baseline first; their
runs are interleaved, so that other load on the machine falls on all of them alike. Prints a markdown
table and appends it, with the machine description, to bench/RESULTS.md (not with ``--no-append``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import _common

HERE = os.path.dirname(os.path.abspath(__file__))
# (command, a bad command line): a typo'd choice, a value out of range, ... (the run folders need not
# exist: each is refused before a folder is read, or because none is there).
CASES = (
    ("train", ["--methods", "bogus"]),
    ("train", ["--teacher", "runs/x", "--distill-kl", "1"]),  # a teacher's folder that is not there
    ("explain", ["runs/x", "--baseline", "2"]),
    ("render", ["runs/x", "--format", "avi"]),
    ("study", ["spec.toml", "--executor", "bogus"]),
    ("diagnose", ["runs/x", "--threshold", "0.3"]),
)
HEAVY = ("jax", "jaxlib", "optax", "flax", "mujoco", "brax")
# Runs the command as ``python -m`` does, then names the heavy packages it imported.
PROBE = """
import runpy, sys
try:
  runpy.run_module(sys.argv.pop(1), run_name="__main__", alter_sys=True)
finally:
  heavy = sorted({name.split(".")[0] for name in sys.modules} & set(HEAVY))
  print("HEAVY:" + ",".join(heavy), file=sys.stderr)
"""


def _env(tree: str) -> dict[str, str]:
  path = os.environ.get("PYTHONPATH")
  return dict(os.environ, PYTHONPATH=tree + (os.pathsep + path if path else ""))


def time_once(tree: str, command: str, args: list[str], cwd: str) -> float:
  """Wall seconds of one ``python -m nnrl.<command> <args>``; it must exit with code 2."""
  start = time.perf_counter()
  result = subprocess.run([sys.executable, "-m", f"nnrl.{command}", *args], cwd=cwd, env=_env(tree),
                          capture_output=True, text=True)
  elapsed = time.perf_counter() - start
  if result.returncode != 2:
    raise SystemExit(f"{tree}: nnrl.{command} {' '.join(args)} exited {result.returncode}: {result.stderr[-500:]}")
  return elapsed


def heavy_imports(tree: str, command: str, args: list[str], cwd: str) -> list[str]:
  """The heavy packages (``HEAVY``) in ``sys.modules`` when the refusal exits."""
  probe = f"HEAVY = {HEAVY!r}\n{PROBE}"
  result = subprocess.run([sys.executable, "-c", probe, f"nnrl.{command}", *args], cwd=cwd, env=_env(tree),
                          capture_output=True, text=True)
  said = [line for line in result.stderr.splitlines() if line.startswith("HEAVY:")]
  return said[-1][len("HEAVY:"):].split(",") if said and said[-1] != "HEAVY:" else []


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--trees", nargs="+", default=[os.path.dirname(HERE)], help="nnrl checkouts, the baseline first")
  parser.add_argument("--runs", type=int, default=5, help="timed runs per command and tree (the median is shown)")
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  args = parser.parse_args()
  trees = [os.path.abspath(tree) for tree in args.trees]
  times = {(tree, command, tuple(bad)): [] for tree in trees for command, bad in CASES}
  with tempfile.TemporaryDirectory() as cwd:  # nothing is written; if something were, not here
    for _ in range(args.runs):
      for command, bad in CASES:
        for tree in trees:
          times[tree, command, tuple(bad)].append(time_once(tree, command, bad, cwd))
    heavy = {(tree, command, tuple(bad)): heavy_imports(tree, command, bad, cwd) for tree in trees for command, bad in CASES}
  head = ["command (bad input)"] + [f"{os.path.basename(tree)}: median s, heavy imports" for tree in trees]
  lines = [f"## Refusing bad input: {args.runs} runs each, {_common.cpu_name()}, load {_common.load_average()}\n",
           "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
  for command, bad in CASES:
    cells = [f"`nnrl.{command} {' '.join(bad)}`"]
    for tree in trees:
      key = (tree, command, tuple(bad))
      cells.append(f"{statistics.median(times[key]):.2f}, {', '.join(heavy[key]) or 'none'}")
    lines.append("| " + " | ".join(cells) + " |")
  _common.publish("\n".join(lines) + "\n", append=not args.no_append)


if __name__ == "__main__":
  main()
