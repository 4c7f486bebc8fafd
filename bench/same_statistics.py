"""Is a cell's table statistically the same after a change? Each method's mean against an old 95% interval.

``python bench/same_statistics.py CELL_DIR OLD [--cell base]``

``CELL_DIR`` is a finished run folder (a study cell, or a ``python -m nnrl.train`` run); its
``results/<method>.json`` hold the per-seed scores. ``OLD`` is what was measured before the
change: a study.csv (say docs/reproduction/confirm-32/study.csv), whose rows for ``--cell`` give
each method's mean and its 95% interval per score; or a run folder of the old code, whose
per-seed scores give the intervals (nnrl.analysis.estimators' percentile bootstrap, 10,000
resamples, seed 0). Prints, per method and score, the new mean and whether it lies inside the
old interval. Two independent means of the same seeds' count fall in
each other's 95% interval about 83% of the time, so expect about one in six outside by chance.
"""

from __future__ import annotations

import argparse
import csv
import json
import os

import numpy as np

from nnrl.analysis import estimators

SCORES = {"training": "training", "training-all": "training_all", "evaluation": "evaluation"}


def _results(run_dir: str, method: str) -> dict | None:
  path = os.path.join(run_dir, "results", method + ".json")
  if not os.path.exists(path):
    return None
  with open(path) as f:
    return json.load(f)


def _old_intervals(run_dir: str, cell: str) -> dict:
  """The rows a study.csv would give, (cell, method, score) -> {"mean_low", "mean_high"}, from a run's seeds."""
  rows = {}
  for method in sorted(name[:-len(".json")] for name in os.listdir(os.path.join(run_dir, "results"))
                       if name.endswith(".json")):
    result = _results(run_dir, method)
    for score, key in SCORES.items():
      _, low, high = estimators.interval_estimate(estimators.mean, estimators.runs_column(result[key]))
      rows[(cell, method, score)] = {"mean_low": float(low), "mean_high": float(high)}
  return rows


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("cell_dir")
  parser.add_argument("old", help="the old study.csv, or the old code's run folder of the same cell")
  parser.add_argument("--cell", default="base", help="the old study.csv's cell to compare with")
  args = parser.parse_args()
  if os.path.isdir(args.old):
    old = _old_intervals(args.old, args.cell)
  else:
    with open(args.old, newline="") as f:
      old = {(r["cell"], r["method"], r["score"]): r for r in csv.DictReader(f)}
  lines = ["| method | " + " | ".join(SCORES) + " |", "| --- |" + " --- |" * len(SCORES)]
  inside = total = 0
  for method in sorted({m for c, m, _ in old if c == args.cell}):
    result = _results(args.cell_dir, method)
    if result is None:
      continue
    cells = []
    for score, key in SCORES.items():
      row = old[(args.cell, method, score)]
      low, high = float(row["mean_low"]), float(row["mean_high"])
      mean = float(np.mean([v for v in result[key] if v is not None]))
      ok = low <= mean <= high
      inside, total = inside + ok, total + 1
      cells.append(f"{mean:.2f} {'in' if ok else '**outside**'} [{low:.2f}, {high:.2f}]")
    lines.append(f"| {method} | " + " | ".join(cells) + " |")
  print("\n".join(lines + ["", f"{inside} of {total} means inside the old 95% intervals."]))


if __name__ == "__main__":
  main()
