"""The explanations of a study's cells side by side: is a distilled student still part-based, as
faithful and as compact as a student without a teacher?

``python -m nnrl.explain`` writes one explain.json per run folder (1 MB for 3 methods x 32
seeds: too much to commit per cell). This reads the explain.json of each cell, keeps a few of
its per-seed measures, and writes their means over seeds and each cell's difference from the
base cell, paired by seed (the percentile bootstrap of nnrl.analysis.stats, as
studies/cell_differences.py), to a small csv in the long form of a study.csv
(``cell, method, score, mean``, the "score" being the measure), plus a markdown table per
measure on stdout. Estimates for a report, not tests: no hypothesis about explanations was
declared.

    python -m nnrl.explain runs/studies/distillation/confirm/cells/base --out explain/confirm/base  # ... per cell
    python studies/explanation_summary.py explain/confirm --cells base distillation=output \\
        distillation=both pure --csv docs/distillation/confirm/explanations.csv

reads ``<root>/<cell>/explain.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys

from nnrl.analysis import stats

# measure -> (what it is, how to read it from one seed's entry of explain.json's per_seed).
MEASURES = {
    "cancellation": ("cancellation ratio of the actor's weights (0: every part has the sign of the decision)",
                     lambda s: s["cancellation_ratio"]),
    "greedy_return": ("greedy return on the explained states' episodes", lambda s: s["greedy_return"]),
    "parts_for_90": ("parts for 90% of the decision (the paper's parts, against 0): compactness",
                     lambda s: s["faithfulness"]["explanations"]["paper_parts"]["parts_for_90pct"]),
    "deletion_parts": ("normalised deletion AOPC of the paper's parts (against 0)",
                       lambda s: s["faithfulness"]["explanations"]["paper_parts"]["aopc_deletion_normalised"]),
    "deletion_baseline_parts": ("normalised deletion AOPC of the parts against the baseline",
                                lambda s: s["faithfulness"]["explanations"]["baseline_parts"]["aopc_deletion_normalised"]),
    "shapley_agreement_parts": ("rank agreement of the paper's parts with the exact Shapley values",
                                lambda s: s["faithfulness"]["explanations"]["paper_parts"]["rank_agreement_with_shapley"]),
    "shapley_agreement_baseline_parts": (
        "rank agreement of the parts against the baseline with the exact Shapley values",
        lambda s: s["faithfulness"]["explanations"]["baseline_parts"]["rank_agreement_with_shapley"]),
}
FIELDS = ("cell", "method", "score", "mean", "seeds", "base_difference", "base_difference_low",
          "base_difference_high")


def per_seed(explain: dict, method: str, measure: str) -> dict[int, float | None]:
  """seed -> the measure (None where the seed has none: a failed run, an undefined value)."""
  read, values = MEASURES[measure][1], {}
  for entry in explain["methods"][method]["per_seed"]:
    try:
      value = read(entry)
    except TypeError:  # a seed whose numbers are null (a run that failed): no value
      value = None
    except KeyError as e:  # another format: say so rather than print "-" for every seed
      raise ValueError(f"{method} seed {entry.get('seed')}: no {e.args[0]!r} for {measure} in explain.json") from None
    # NaN where a measure is undefined for the seed (a normalised AOPC of a seed whose every
    # state has f(x) = f(b)): left out, as nnrl.explain's means over seeds leave it out.
    values[int(entry["seed"])] = None if value is None or not math.isfinite(value) else float(value)
  return values


def summarise(root: str, cells: list[str], methods: list[str], base: str) -> list[dict]:
  """The csv's rows: per cell, method and measure, the mean over seeds and the paired difference from ``base``."""
  explains = {}
  for cell in [base, *[c for c in cells if c != base]]:
    with open(os.path.join(root, cell, "explain.json")) as f:
      explains[cell] = json.load(f)
    absent = [m for m in methods if m not in explains[cell]["methods"]]
    if absent:
      raise ValueError(f"{os.path.join(root, cell, 'explain.json')} has no method {absent[0]!r}")
  rows = []
  for cell in cells:
    for method in methods:
      for measure in MEASURES:
        values = per_seed(explains[cell], method, measure)
        seeds = sorted(values)
        known = [values[s] for s in seeds if values[s] is not None]
        row = {"cell": cell, "method": method, "score": measure, "mean": sum(known) / len(known) if known else "",
               "seeds": len(known), "base_difference": "", "base_difference_low": "", "base_difference_high": ""}
        if cell != base:
          reference = per_seed(explains[base], method, measure)
          if sorted(reference) != seeds:
            raise ValueError(f"{cell} and {base} explain other seeds for {method}: {seeds} against {sorted(reference)}")
          d = stats.mean_difference([values[s] for s in seeds], [reference[s] for s in seeds], paired=True)
          row.update(base_difference=d.value, base_difference_low=d.low, base_difference_high=d.high)
        rows.append(row)
  return rows


def markdown(rows: list[dict], methods: list[str], base: str) -> str:
  lines = []
  for measure, (what, _) in MEASURES.items():
    lines += ["", f"{measure}: {what} (mean over seeds; cell - {base} paired by seed, 95% CI)", "",
              "| cell | " + " | ".join(methods) + " |", "| --- |" + " --- |" * len(methods)]
    for cell in dict.fromkeys(r["cell"] for r in rows):
      cells = []
      for method in methods:
        r = next(r for r in rows if (r["cell"], r["method"], r["score"]) == (cell, method, measure))
        text = "-" if r["mean"] == "" else f"{r['mean']:.3f}"
        if r["base_difference"] != "":
          text += f" ({r['base_difference']:+.3f} [{r['base_difference_low']:+.3f}, {r['base_difference_high']:+.3f}])"
        cells.append(text)
      lines.append(f"| {cell} | " + " | ".join(cells) + " |")
  return "\n".join(lines[1:])


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("root", help="a folder holding <cell>/explain.json, one per cell")
  parser.add_argument("--cells", nargs="+", required=True, help="the cells, in the order of the tables")
  parser.add_argument("--base", default="base", help="the cell every other is compared with (default: base)")
  parser.add_argument("--methods", nargs="+", default=["asga", "csga-kaiming", "csga-xavier"])
  parser.add_argument("--csv", help="write the rows here too")
  args = parser.parse_args(argv)
  missing = [c for c in dict.fromkeys([args.base, *args.cells])
             if not os.path.isfile(os.path.join(args.root, c, "explain.json"))]
  if missing:
    print(f"explanation_summary: error: {args.root!r} has no {missing[0]}/explain.json", file=sys.stderr)
    return 2
  try:
    rows = summarise(args.root, args.cells, args.methods, args.base)
  except ValueError as e:
    print(f"explanation_summary: error: {e}", file=sys.stderr)
    return 2
  if args.csv:
    with open(args.csv, "w", newline="") as f:
      writer = csv.DictWriter(f, FIELDS)
      writer.writeheader()
      writer.writerows(rows)
  print(markdown(rows, args.methods, args.base))
  return 0


if __name__ == "__main__":
  sys.exit(main())
