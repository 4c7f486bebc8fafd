"""The budget question of studies/readings.toml: is ASGA's lead one of speed or of final return?

Reads the budget stage's one cell (``authors-guess``, 3 x 10^4 episodes, seeds 64-95) and
scores the same runs at several points of their training: the mean return of the 100 training
episodes that end at each of ``--at`` episodes (default 10,000, the paper's budget, 20,000 and
30,000). Every point's scores are of the same seeds, so the difference asga - baseline is paired
by seed (nnrl.analysis.stats, the statistics path of table.md and study.md).

The first 10^4 episodes of a 3 x 10^4-episode run are those of a 10^4-episode run: the paper
preset's rates are constant and every update depends only on the episodes before it. So the
first point repeats the 10^4-episode comparison on a third set of seeds. It is an estimate,
declared as the study's question (d), not one of its declared hypotheses, and it is no test.

    python studies/budget_windows.py RUN_DIR --out docs/reproduction/readings/budget/windows.csv

prints a markdown table and writes the csv (one row per point and method).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

import numpy as np

from nnrl.analysis import estimators as est
from nnrl.analysis import stats
from nnrl.runs.metrics import TRAINING_WINDOW, read_episode_column
from nnrl.runs.trained_run import TrainedRun

PROPOSED = "asga"


def window_scores(run_dir: str, method: str, end: int) -> list[float]:
  """Per seed, the mean return of the ``TRAINING_WINDOW`` training episodes that end at episode ``end``."""
  scores = []
  for returns in read_episode_column(run_dir, method, "return"):
    if len(returns) < end:
      raise ValueError(f"{run_dir}: {method} has {len(returns):,} episodes in a run, fewer than {end:,}")
    scores.append(float(np.mean(returns[end - TRAINING_WINDOW:end])))
  return scores


def rows(run_dir: str, ends: list[int]) -> list[dict]:
  methods = TrainedRun.open(run_dir).methods
  found = []
  for end in ends:
    scores = {m: window_scores(run_dir, m, end) for m in methods}
    for method in methods:
      mean = est.estimate(est.mean, est.runs_column(scores[method]))  # the study.md mean's interval
      row = {"episodes": end, "method": method, "runs": len(scores[method]),
             "mean": mean.value, "mean_low": mean.low, "mean_high": mean.high}
      if method != PROPOSED:
        diff = stats.mean_difference(scores[PROPOSED], scores[method], paired=True)
        row.update(asga_minus=diff.value, asga_minus_low=diff.low, asga_minus_high=diff.high)
      found.append(row)
  return found


def markdown(found: list[dict]) -> str:
  lines = ["| episodes | method | runs | mean of the last 100 [95% CI] | asga - method, paired [95% CI] |",
           "| ---: | --- | ---: | --- | --- |"]
  for r in found:
    diff = "-" if "asga_minus" not in r else (f"{r['asga_minus']:+.2f} [{r['asga_minus_low']:+.2f}, "
                                               f"{r['asga_minus_high']:+.2f}]")
    lines.append(f"| {r['episodes']:,} | {r['method']} | {r['runs']} | {r['mean']:.2f} [{r['mean_low']:.2f}, "
                 f"{r['mean_high']:.2f}] | {diff} |")
  return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("run_dir", help="the budget cell's run folder")
  parser.add_argument("--at", type=int, nargs="+", default=[10_000, 20_000, 30_000],
                      help="episodes at which each run's last 100 are scored")
  parser.add_argument("--out", help="a csv to write the rows to")
  args = parser.parse_args(argv)
  if any(end < TRAINING_WINDOW for end in args.at):
    parser.error(f"--at: each point must be at least {TRAINING_WINDOW} episodes")
  try:
    found = rows(args.run_dir, args.at)
  except (OSError, ValueError) as error:
    print(f"budget_windows: error: {error}", file=sys.stderr)
    return 2
  print(markdown(found), end="")
  if args.out:
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w", newline="") as f:
      writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in found for k in r)), restval="")
      writer.writeheader()
      writer.writerows(found)
  return 0


if __name__ == "__main__":
  sys.exit(main())
