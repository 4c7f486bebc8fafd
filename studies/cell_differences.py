"""One method against itself across a study's cells: does a setting change its score?

A study's report (study.md) compares the methods of each cell; a cross-cell hypothesis
(studies/distillation.toml: "does the teacher help asga?") compares one method's runs in a cell
with its runs in the base cell. This prints those differences, ``cell - base`` per method and
score, paired by seed (every cell trains seed k from the same PRNG key), with the percentile
bootstrap interval of nnrl.analysis.stats (the statistics path of table.md and study.md;
10,000 resamples, seed 0). It is an estimate for the screen's report, not a test.

    python studies/cell_differences.py runs/studies/distillation/screen \
        --cells distillation=output distillation=pkt distillation=both pure

reads ``<stage>/cells/<cell>/results/<method>.json`` and prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from nnrl.analysis import stats

SCORES = ("training", "evaluation")  # keys of results/<method>.json


def scores(cell_dir: str, method: str, score: str) -> list[float | None]:
  with open(os.path.join(cell_dir, "results", f"{method}.json")) as f:
    return json.load(f)[score]


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("stage_dir", help="a study stage's folder, holding cells/<cell>/")
  parser.add_argument("--base", default="base", help="the cell every other is compared with (default: base)")
  parser.add_argument("--cells", nargs="+", help="the cells to compare with the base, in this order (default: every other, sorted)")
  parser.add_argument("--methods", nargs="+", default=["asga", "csga-kaiming", "csga-xavier"])
  parser.add_argument("--skip", nargs="*", default=["pure:training"],
                      help="cell:score pairs not to print (default: pure's training columns, the teacher's episodes)")
  args = parser.parse_args(argv)
  cells_dir = os.path.join(args.stage_dir, "cells")
  cells = args.cells
  if cells is None:
    cells = sorted(c for c in os.listdir(cells_dir) if c != args.base) if os.path.isdir(cells_dir) else []
  missing = [c for c in [args.base, *cells] if not os.path.isdir(os.path.join(cells_dir, c))]
  if missing:
    print(f"cell_differences: error: {cells_dir!r} has no cell {missing[0]!r}", file=sys.stderr)
    return 2
  print("| method | score | " + " | ".join(f"{c} - {args.base}" for c in cells) + " |")
  print("| --- | --- | " + " | ".join("---" for _ in cells) + " |")
  for score in SCORES:
    for method in args.methods:
      base = scores(os.path.join(cells_dir, args.base), method, score)
      row = []
      for cell in cells:
        if f"{cell}:{score}" in args.skip:
          row.append("-")
          continue
        d = stats.mean_difference(scores(os.path.join(cells_dir, cell), method, score), base, paired=True)
        row.append(f"{d.value:+.1f} [{d.low:+.1f}, {d.high:+.1f}]")
      print(f"| {method} | {score} | " + " | ".join(row) + " |")
  return 0


if __name__ == "__main__":
  sys.exit(main())
