"""What a reproduction study costs, cell by cell, read from a study folder that ran.

``python bench/study_cost.py STUDY_DIR [--seeds N] [--no-append]``

A study's cells are ordinary run folders (``nnrl.studies.runner``), and every method's
``results/<method>.json`` records its compile time, its training time and its env steps. So
the cost of a study is measured by running it (``python -m nnrl.study``) and read here, per
cell:

* wall s: from the cell's ``config.json`` (written first) to its ``table.md`` (written last):
  the whole ``python -m nnrl.train`` invocation, imports, evaluation and report included,
  less the process start before the config is written (about 2 s). A cell resumed across
  several starts of the study counts the time between them too (and its train s is the last
  start's only): read the costs of cells trained in one go;
* compile s, train s: summed over the cell's methods;
* steps: env steps of every run of every method; mean length: steps per training episode;
* steps/s: steps / train s.

``--seeds N`` projects each cell's wall time to N seeds: the train time scales linearly with
the seeds (measured: 32 to 128 seeds of asga cost 3.85x, bench/seed_scaling.py), the rest
(compile, evaluation, report) is taken as fixed. Prints a markdown table and appends it, with
the machine description, to bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import _common


def cell_costs(study_dir: str) -> list[dict]:
  """One row per cell folder that finished (its table.md exists), in the study's order."""
  with open(os.path.join(study_dir, "study.json")) as f:
    spec = json.load(f)["spec"]
  cells_dir = os.path.join(study_dir, "cells")
  rows = []
  for name in sorted(os.listdir(cells_dir), key=lambda n: os.path.getmtime(os.path.join(cells_dir, n))):
    path = os.path.join(cells_dir, name)
    table = os.path.join(path, "table.md")
    if not os.path.isfile(table):
      continue
    results = [json.load(open(os.path.join(path, "results", f"{m}.json"))) for m in spec["methods"]]
    steps = sum(sum(r["env_steps"]) for r in results)
    episodes = sum(sum(r["episodes"]) for r in results)
    train = sum(r["train_s"] for r in results)
    rows.append({
        "cell": name,
        "wall_s": os.path.getmtime(table) - os.path.getmtime(os.path.join(path, "config.json")),
        "compile_s": sum(r["compile_s"] for r in results),
        "train_s": train,
        "steps": steps,
        "mean_length": steps / episodes,
        "steps_per_s": steps / train,
        "seeds": spec["seeds"],
    })
  return rows


def markdown(rows: list[dict], seeds: int | None) -> str:
  head = "| cell | wall s | compile s | train s | env steps | mean episode length | env steps/s |"
  rule = "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"
  if seeds:
    head += f" wall s at {seeds} seeds |"
    rule += " ---: |"
  lines = [head, rule]
  total = projected = 0.0
  for r in rows:
    line = (f"| {r['cell']} | {r['wall_s']:.0f} | {r['compile_s']:.0f} | {r['train_s']:.0f} | {r['steps']:,} | "
            f"{r['mean_length']:.1f} | {r['steps_per_s']:,.0f} |")
    total += r["wall_s"]
    if seeds:
      at = r["wall_s"] + r["train_s"] * (seeds / r["seeds"] - 1)
      projected += at
      line += f" {at:.0f} |"
    lines.append(line)
  lines.append(f"| all {len(rows)} cells | {total:.0f} ({total / 60:.1f} min) | | | | | |"
               + (f" {projected:.0f} ({projected / 60:.1f} min) |" if seeds else ""))
  return "\n".join(lines) + "\n"


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("study_dir")
  parser.add_argument("--seeds", type=int, help="project every cell's wall time to this many seeds")
  parser.add_argument("--no-append", action="store_true", help="print only; leave bench/RESULTS.md alone")
  args = parser.parse_args()
  rows = cell_costs(args.study_dir)
  if not rows:
    print(f"{args.study_dir}: no finished cell yet", file=sys.stderr)
    return 1
  spec_seeds = rows[0]["seeds"]
  text = (f"### Study cost: {os.path.basename(os.path.normpath(args.study_dir))}, {spec_seeds} seeds: "
          f"{_common.machine()}\n\nCommand: `python bench/study_cost.py {args.study_dir}"
          + (f" --seeds {args.seeds}" if args.seeds else "") + "`\n\n" + markdown(rows, args.seeds))
  _common.publish(text, append=not args.no_append)
  return 0


if __name__ == "__main__":
  sys.exit(main())
