"""Is a cell's table statistically the same after a change? Each method's mean against an old 95% interval.

``python bench/same_statistics.py CELL_DIR OLD_STUDY_CSV [--cell base]``

``CELL_DIR`` is a finished run folder (a study cell, or a ``python -m nnrl.train`` run); its
``results/<method>.json`` hold the per-seed scores. ``OLD_STUDY_CSV`` is a study.csv written
before the change (say docs/reproduction/confirm-32/study.csv), whose rows for ``--cell`` give each
method's mean and its 95% interval per score. Prints, per method and score, the new mean and
whether it lies inside the old interval. Two independent means of the same seeds' count fall in
each other's 95% interval about 83% of the time, so expect about one in six outside by chance.
"""

from __future__ import annotations

import argparse
import csv
import json
import os

import numpy as np

SCORES = {"training": "training", "training-all": "training_all", "evaluation": "evaluation"}


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("cell_dir")
  parser.add_argument("old_csv")
  parser.add_argument("--cell", default="base", help="the old study.csv's cell to compare with")
  args = parser.parse_args()
  with open(args.old_csv, newline="") as f:
    old = {(r["cell"], r["method"], r["score"]): r for r in csv.DictReader(f)}
  lines = ["| method | " + " | ".join(SCORES) + " |", "| --- |" + " --- |" * len(SCORES)]
  inside = total = 0
  for method in sorted({m for c, m, _ in old if c == args.cell}):
    path = os.path.join(args.cell_dir, "results", method + ".json")
    if not os.path.exists(path):
      continue
    with open(path) as f:
      result = json.load(f)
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
