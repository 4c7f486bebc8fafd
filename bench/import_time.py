"""What the imports of a run cost, one package at a time, and against another build of a package.

``python bench/import_time.py [--pythonpath LABEL=DIR ...] [--runs 5] [--no-append]``

Every Python process that trains, explains or renders pays its imports before any work, and the
test suite starts dozens of them (issue 29). For each statement below this starts ``--runs`` fresh
interpreters and reports the median seconds of the statement alone, timed inside the process after
``import numpy`` (which every statement needs first), and whether scipy.stats came with it:

* ``import ml_dtypes``: JAX's dtypes (pyproject.toml keeps it below 0.7 for this figure);
* ``import jax``, ``import scipy.stats``, ``import tensorboardX``, ``import flax.struct``;
* ``import nnrl.train, nnrl.experiment, nnrl.training.runner``: what ``python -m nnrl.train`` imports.

``--pythonpath LABEL=DIR``: run every statement once more with DIR first on ``PYTHONPATH`` (an
unpacked wheel, say ``pip download ml_dtypes==0.7.0 --no-deps`` and unzip it), labelled LABEL; the
installed environment is the first column. The columns' runs are interleaved, so that other load on
the machine falls on all of them alike. Prints a markdown table and appends it, with the machine
description, to bench/RESULTS.md (not with ``--no-append``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

import _common

STATEMENTS = (
    "import ml_dtypes",
    "import jax",
    "import scipy.stats",
    "import tensorboardX",
    "import flax.struct",
    "import nnrl.train, nnrl.experiment, nnrl.training.runner",
)
# Times the statement alone (numpy first), then says what came with it.
PROBE = """
import json, sys, time
import numpy
start = time.perf_counter()
exec(sys.argv[1])
seconds = time.perf_counter() - start
import importlib.metadata
print(json.dumps({"seconds": seconds, "scipy.stats": "scipy.stats" in sys.modules,
                  "ml_dtypes": importlib.metadata.version("ml_dtypes") if "ml_dtypes" in sys.modules else None}))
"""


def _probe(statement: str, pythonpath: str | None) -> dict:
  env = dict(os.environ)
  if pythonpath:
    env["PYTHONPATH"] = os.pathsep.join(p for p in (pythonpath, env.get("PYTHONPATH")) if p)
  done = subprocess.run([sys.executable, "-c", PROBE, statement], capture_output=True, text=True, env=env,
                        timeout=300, check=True)
  return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--pythonpath", nargs="*", default=[], metavar="LABEL=DIR")
  parser.add_argument("--runs", type=int, default=5)
  parser.add_argument("--no-append", action="store_true")
  args = parser.parse_args()
  columns = [("installed", None)]
  for item in args.pythonpath:
    label, sep, folder = item.partition("=")
    if not sep or not os.path.isdir(folder):
      parser.error(f"--pythonpath {item!r} is not LABEL=DIR with an existing DIR")
    columns.append((label, os.path.abspath(folder)))
  results = {(s, label): [] for s in STATEMENTS for label, _ in columns}
  for _ in range(args.runs):
    for statement in STATEMENTS:
      for label, folder in columns:
        results[statement, label].append(_probe(statement, folder))
  versions = {label: next((r["ml_dtypes"] for s in STATEMENTS for r in results[s, label] if r["ml_dtypes"]), "-")
              for label, _ in columns}
  head = " | ".join(f"{label} (ml_dtypes {versions[label]}) s" for label, _ in columns)
  lines = [f"### Import costs: {_common.machine()}", "",
           f"`{' '.join(['python bench/import_time.py', *sys.argv[1:]])}`, load {_common.load_average()}: the median of {args.runs} fresh interpreters, each timing the "
           "statement alone after `import numpy`; \"+ scipy.stats\": scipy.stats came with it.", "",
           f"| statement | {head} |", "| --- |" + " ---: |" * len(columns)]
  for statement in STATEMENTS:
    cells = []
    for label, _ in columns:
      runs = results[statement, label]
      extra = " + scipy.stats" if statement != "import scipy.stats" and any(r["scipy.stats"] for r in runs) else ""
      cells.append(f"{statistics.median(r['seconds'] for r in runs):.2f}{extra}")
    lines.append(f"| `{statement}` | {' | '.join(cells)} |")
  _common.publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
