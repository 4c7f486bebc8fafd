"""A finished study's statistics: ``study.md``, ``study.csv`` and the figures.

Per cell and method, over seeds (one rliable "task" per cell), for three scores:

* ``training``: the mean return of the last 100 training episodes (``results/<method>.json``);
* ``training-all``: the mean return of every training episode (``metrics/<method>.csv``),
  what the authors' training utilities average (issue 21);
* ``evaluation``: the mean greedy evaluation return (``results/<method>.json``);

the IQM and the mean with stratified-bootstrap 95% intervals, and for each other method
P(proposed > method) and ``mean(proposed) - mean(method)``, paired by seed, with theirs
(``nnrl.analysis.estimators`` and ``nnrl.analysis.stats``: the estimators and the bootstrap of
``table.md`` too); for claim (b), the variance of the training scores over every 5-seed subset
of the cell's seeds beside the paper's 5-run variances (``variances.csv``). A run that went
non-finite has no score and is left out. Figures: performance profiles per
score (``profiles-<score>.png``), learning curves (``curves.png``: the IQM over seeds of the
return's moving average of 100 episodes) and the proposed method minus each baseline per
cell (``differences-<score>.png``), every one with 95% bands. A study in stages writes this
report for each stage in its folder, and :func:`write_overview` the study's own ``study.md``:
its stages, their seeds, and the confirmatory tests (``nnrl.studies.hypotheses``).
"""

import csv
import io
import json
import os
from collections.abc import Sequence

import numpy as np

from nnrl.analysis import estimators as est
from nnrl.analysis import stats
from nnrl.analysis.report import PAPER_TABLE, run_seeds, seed_ranges
from nnrl.runs import run_folder
from nnrl.runs.metrics import read_episode_column
from nnrl.studies.spec import BASE_CELL, SCORES, Cell, Spec, Stage, cell_dir

MOVING_AVERAGE = 100
CURVE_POINTS = 100
CURVE_RESAMPLES = 2000
TAUS = np.linspace(0.0, 200.0, 81)
CSV_FIELDS = ("cell", "method", "score", "runs", "iqm", "iqm_low", "iqm_high", "mean", "mean_low", "mean_high",
              "proposed", "p_improvement", "p_low", "p_high", "mean_difference", "difference_low", "difference_high")
# Claim (b) like for like: the paper's variances are over 5 runs; its ASGA's training variance.
SUBSET_SIZE = 5
PAPER_ASGA_VARIANCE = PAPER_TABLE["asga"]["training"][1]
VARIANCE_SCORES = ("training", "training-all")  # the paper's variances are of its training score
VARIANCE_FIELDS = ("cell", "method", "score", "runs", "variance", "subsets", "subset_median", "subset_low",
                   "subset_high", "p_at_most_paper_asga", "paper_variance")


def moving_average(x: np.ndarray, window: int = MOVING_AVERAGE) -> np.ndarray:
  """Trailing moving average [len(x)]; the first values average what exists."""
  csum = np.concatenate([[0.0], np.cumsum(np.asarray(x, np.float64))])
  ends = np.arange(1, len(x) + 1)
  return (csum[ends] - csum[np.maximum(ends - window, 0)]) / np.minimum(ends, window)


def episode_returns(run_dir: str, method: str) -> list[np.ndarray]:
  """Per run, the return of every training episode, from ``metrics/<method>.csv``."""
  return read_episode_column(run_dir, method, "return")


def load_method(run_dir: str, method: str) -> dict:
  """One method of a finished cell: its per-run scores (None for a failed run) and returns."""
  with open(run_folder.results_path(run_dir, method)) as f:
    results = json.load(f)
  returns = episode_returns(run_dir, method)
  failed = {i for i, u in enumerate(results.get("nonfinite_update", [])) if u >= 0}
  everything = [None if i in failed or not len(r) else float(np.mean(r)) for i, r in enumerate(returns)]
  return {"training": results["training"], "training-all": everything, "evaluation": results["evaluation"],
          "seeds": run_seeds(results), "returns": [r for i, r in enumerate(returns) if i not in failed and len(r)]}


def cell_statistics(data: dict[str, dict], spec: Spec, reps: int = est.RESAMPLES) -> list[dict]:
  """The rows of study.csv for one cell: ``data`` is :func:`load_method` per method."""
  rows = []
  for score in SCORES:
    proposed = est.runs_column(data[spec.proposed][score])
    for method in spec.methods:
      scores = est.runs_column(data[method][score])
      row = {"method": method, "score": score, "runs": len(scores), "proposed": spec.proposed}
      if len(scores):
        for name, statistic in (("iqm", est.iqm), ("mean", est.mean)):
          e = est.estimate(statistic, scores, reps=reps)
          row.update({name: e.value, f"{name}_low": e.low, f"{name}_high": e.high})
      if method != spec.proposed and len(scores) and len(proposed):
        p = stats.probability_of_improvement(data[spec.proposed][score], data[method][score], resamples=reps)
        row.update(p_improvement=p.value, p_low=p.low, p_high=p.high)
        # Paired by seed (run i of every method of a cell is seed i: one PRNG key), over the seeds both scored.
        if len(est.paired_columns(data[spec.proposed][score], data[method][score])[0]):
          d = stats.mean_difference(data[spec.proposed][score], data[method][score], resamples=reps, paired=True)
          row.update(mean_difference=d.value, difference_low=d.low, difference_high=d.high)
      rows.append(row)
  return rows


def reading_effects(data: dict[str, dict[str, dict]], spec: Spec, cells: Sequence[Cell], rows: Sequence[dict],
                    reps: int = est.RESAMPLES) -> list[dict]:
  """What each cell changes in ``proposed - baseline`` against the base cell, per score and baseline.

  ``rows`` are the cells' study.csv rows (:func:`cell_statistics`, with a "cell" key): each
  cell's own ``proposed - baseline`` and its interval are taken from them, not bootstrapped again.

  ``effect = (mean(p_c) - mean(b_c)) - (mean(p_0) - mean(b_0))`` for cell c and the base cell 0,
  with a stratified-bootstrap interval (the four groups of runs resampled apart): a one-at-a-
  time design's main effect of the cell's reading on the comparison. Also whether the cell's
  means order the methods as the paper's Table 1 does (asga > csga-kaiming > csga-xavier, on
  the methods the spec has). Empty without a base cell among ``cells``.
  """
  if not any(cell.name == BASE_CELL for cell in cells):
    return []
  differences = {(r["cell"], r["score"], r["method"]): r for r in rows if "mean_difference" in r}
  paper_order = [m for m in sorted(PAPER_TABLE, key=lambda m: -PAPER_TABLE[m]["training"][0]) if m in spec.methods]
  effect = lambda p, b, p0, b0: est.mean_difference(p, b) - est.mean_difference(p0, b0)
  effects = []
  for score in SCORES:
    column = lambda cell, method: est.runs_column(data[cell][method][score])
    for cell in cells:
      means = {m: float(np.mean(column(cell.name, m))) if len(column(cell.name, m)) else float("nan")
               for m in spec.methods}
      ordered = all(means[a] > means[b] for a, b in zip(paper_order, paper_order[1:]))
      for baseline in spec.baselines:
        row = {"cell": cell.name, "score": score, "baseline": baseline, "paper_order": ordered}
        own = differences.get((cell.name, score, baseline))
        if own is not None:
          row.update(difference=own["mean_difference"], difference_low=own["difference_low"],
                     difference_high=own["difference_high"])
        p, b, p0, b0 = (column(cell.name, spec.proposed), column(cell.name, baseline),
                        column(BASE_CELL, spec.proposed), column(BASE_CELL, baseline))
        if cell.name != BASE_CELL and min(len(p), len(b), len(p0), len(b0)):
          e = est.estimate(effect, p, b, p0, b0, reps=reps)
          row.update(effect=e.value, effect_low=e.low, effect_high=e.high)
        effects.append(row)
  return effects


def effects_markdown(spec: Spec, effects: Sequence[dict]) -> list[str]:
  """The section of study.md on :func:`reading_effects`."""
  if not effects:
    return []
  proposed = spec.proposed
  lines = ["", "## What each reading changes", "",
           f"Per cell: {proposed} - baseline (difference of means) and its change from the base cell, "
           "(cell difference) - (base difference), each with a stratified-bootstrap 95% interval (the runs of "
           "the four groups resampled apart); 'paper's order': the cell's means rank the methods as the "
           "paper's Table 1 does (asga > csga-kaiming > csga-xavier).", ""]
  for score, title in SCORES.items():
    lines += [f"### {title[0].upper() + title[1:]}", "",
              f"| cell | baseline | {proposed} - baseline [95% CI] | change from base [95% CI] | paper's order |",
              "| --- | --- | --- | --- | --- |"]
    for row in effects:
      if row["score"] == score:
        lines.append(f"| {row['cell']} | {row['baseline']} | "
                     f"{_estimate(row, 'difference', 'difference_low', 'difference_high')} | "
                     f"{_estimate(row, 'effect', 'effect_low', 'effect_high')} | "
                     f"{'yes' if row['paper_order'] else 'no'} |")
    lines.append("")
  return lines


def _estimate(row: dict, key: str, low: str, high: str, digits: int = 2) -> str:
  if key not in row:
    return "-"
  return est.Estimate(row[key], row[low], row[high]).format(digits)


def variance_rows(data: dict[str, dict[str, dict]], spec: Spec, cells: Sequence[Cell]) -> list[dict]:
  """Claim (b) like for like: per cell, method and training score, the variance over 5-seed subsets.

  The paper's variances are over 5 runs; a variance over 32 seeds is a different, steadier
  number. So per cell and method: the variance (ddof=0) of the score over every 5-seed
  subset of the cell's scored seeds (``nnrl.analysis.stats.subset_variances``), its median
  and 5-95% range, and the share of subsets whose variance is at most the paper's ASGA
  variance, beside the paper's variance of the method.
  """
  rows = []
  for cell in cells:
    for method in spec.methods:
      for score in VARIANCE_SCORES:
        values = data[cell.name][method][score]
        scored = est.runs_column(values)[:, 0]
        variances = stats.subset_variances(values, SUBSET_SIZE)
        paper = PAPER_TABLE.get(method, {}).get("training", (None, float("nan")))[1]
        row = {"cell": cell.name, "method": method, "score": score, "runs": len(scored),
               "variance": float(np.var(scored)) if len(scored) else float("nan"), "subsets": len(variances),
               "paper_variance": paper}
        if len(variances):
          low, median, high = np.percentile(variances, [5, 50, 95])
          row.update(subset_median=float(median), subset_low=float(low), subset_high=float(high),
                     p_at_most_paper_asga=float(np.mean(variances <= PAPER_ASGA_VARIANCE)))
        rows.append(row)
  return rows


def variances_markdown(rows: Sequence[dict]) -> list[str]:
  """The section of study.md on :func:`variance_rows`."""
  if not rows:
    return []
  number = lambda row, key, digits=2: f"{row[key]:,.{digits}f}" if key in row and np.isfinite(row[key]) else "-"
  lines = ["", f"## Claim (b), like for like: the variance of {SUBSET_SIZE} runs", "",
           f"The paper's variances are over {SUBSET_SIZE} runs (Table 1: asga {PAPER_ASGA_VARIANCE}, csga-kaiming "
           f"{PAPER_TABLE['csga-kaiming']['training'][1]}, csga-xavier {PAPER_TABLE['csga-xavier']['training'][1]}, "
           f"training). Per cell and method: the variance (ddof=0) of the score over all its seeds, and over every "
           f"{SUBSET_SIZE}-seed subset of them (C(n, {SUBSET_SIZE}) subsets, or {stats.SUBSETS:,} random ones "
           f"beyond that many): the median and the 5-95% range of those variances, and P(variance <= "
           f"{PAPER_ASGA_VARIANCE}), the share of subsets whose variance is at most the paper's ASGA variance.",
           "", f"| cell | method | score | runs | variance, all runs | variance of {SUBSET_SIZE} runs: median "
           f"[5%, 95%] | P(variance <= {PAPER_ASGA_VARIANCE}) | variance (paper) |",
           "| --- | --- | --- | --- | ---: | --- | ---: | ---: |"]
  for row in rows:
    spread = (f"{number(row, 'subset_median')} [{number(row, 'subset_low')}, {number(row, 'subset_high')}]"
              if "subset_median" in row else "-")
    lines.append(f"| {row['cell']} | {row['method']} | {row['score']} | {row['runs']} | {number(row, 'variance')} | "
                 f"{spread} | {number(row, 'p_at_most_paper_asga', 3)} | {number(row, 'paper_variance')} |")
  return lines


def study_markdown(spec: Spec, cells: Sequence[Cell], rows: Sequence[dict], reps: int, options: str = "",
                   effects: Sequence[dict] = (), variances: Sequence[dict] = (), stage: Stage | None = None,
                   note: str = "", sections: Sequence[str] = ()) -> str:
  """study.md of a study folder (or of one stage's folder: ``stage``, ``note`` on its seeds).

  ``sections``: more lines at the end (the confirmatory tests of a study without stages).
  """
  proposed = spec.proposed
  seeds = range(spec.first_seed, spec.first_seed + spec.seeds)
  where = (f"Stage `{stage.name}` of the study ([its overview](../study.md)): " if stage is not None and stage.name
           else "")
  lines = [f"# Study `{spec.name}`" + (f", stage `{stage.name}`" if stage is not None and stage.name else ""), "",
           f"`python -m nnrl.study {spec.path}{options}`: {where}base preset `{spec.preset}`, methods "
           f"{', '.join(spec.methods)}, {spec.seeds} seeds (seeds {seed_ranges(seeds)}), {spec.episodes:,} episodes, "
           f"design {spec.design}; every cell is an nnrl run folder under `cells/`." + (f" {note}" if note else ""),
           "",
           "Statistics as rliable (Agarwal et al., NeurIPS 2021), over seeds within each cell: the interquartile "
           f"mean (IQM) and the mean with stratified-bootstrap 95% intervals ({reps:,} resamples, percentile), "
           f"P({proposed} > method) (a run of {proposed} beats a run of the method; ties 1/2) and the difference "
           f"{proposed} - method paired by seed (the mean over seeds of the per-seed difference: every method of "
           "a seed trains from that seed's one PRNG key), each with its 95% interval; the same estimators and "
           "bootstrap as a run's table.md (nnrl.analysis.estimators). A run that went non-finite has no score.",
           "", "## Cells", "",
           "Every cell: " + (", ".join(f"{k} = {json.dumps(v)}" for k, v in spec.settings.items()) or "the preset's "
                             "settings") + "; each cell changes:", "", "| cell | settings |", "| --- | --- |"]
  lines += [f"| {c.name} | {c.describe()} |" for c in cells]
  for score, title in SCORES.items():
    lines += ["", f"## {title[0].upper() + title[1:]}", "",
              f"| cell | method | runs | IQM [95% CI] | mean [95% CI] | P({proposed} > method) [95% CI] | "
              f"{proposed} - method [95% CI] |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in rows:
      if row["score"] != score:
        continue
      lines.append(f"| {row['cell']} | {row['method']} | {row['runs']} "
                   f"| {_estimate(row, 'iqm', 'iqm_low', 'iqm_high')} | {_estimate(row, 'mean', 'mean_low', 'mean_high')} "
                   f"| {_estimate(row, 'p_improvement', 'p_low', 'p_high')} "
                   f"| {_estimate(row, 'mean_difference', 'difference_low', 'difference_high')} |")
  lines += effects_markdown(spec, effects)
  lines += variances_markdown(variances)
  lines += list(sections)
  lines += ["", "## Figures", ""]
  lines += [f"![performance profiles, {s}](profiles-{s}.png)" for s in SCORES]
  lines += ["![learning curves](curves.png)"]
  lines += [f"![{proposed} minus each baseline, {s}](differences-{s}.png)" for s in SCORES]
  return "\n".join(lines) + "\n"


def overview_markdown(spec: Spec, stages: Sequence[tuple[Stage, Sequence[Cell], str]], options: str = "",
                      sections: Sequence[str] = (), unfinished: Sequence[str] = ()) -> str:
  """The study's own study.md when it runs in stages: each stage's cells, seeds and report, then ``sections``.

  ``stages``: (stage, its cells, a note on its seeds: fresh, or which earlier stages' it reuses);
  ``unfinished``: the names of the stages not yet finished (``--stages`` ran the others).
  """
  lines = [f"# Study `{spec.name}`", "",
           f"`python -m nnrl.study {spec.path}{options}`: base preset `{spec.preset}`, methods "
           f"{', '.join(spec.methods)}, design {spec.design}, in {len(stages)} stages, run in the spec's order (or "
           "some alone, with --stages). Each stage is a study folder of its own (its study.md, study.csv, "
           "variances.csv and figures; every cell an nnrl run folder); a stage's seeds are fresh (never run by an "
           "earlier stage) unless it says reuse = true.", "",
           "## Stages", "", "| stage | cells | seeds | episodes | kind | seeds fresh? | report |",
           "| --- | --- | --- | ---: | --- | --- | --- |"]
  for stage, cells, note in stages:
    names = "every cell" if stage.cells is None else ", ".join(c.name for c in cells)
    kind = "confirmatory" if stage.confirmatory else "exploratory"
    link = "not finished" if stage.name in unfinished else f"[{stage.name}/study.md]({stage.name}/study.md)"
    lines.append(f"| {stage.name} | {names} | {seed_ranges(stage.seed_range)} | {stage.episodes:,} | {kind} | "
                 f"{note} | {link} |")
  lines += list(sections)
  return "\n".join(lines) + "\n"


def study_csv(rows: Sequence[dict], fields: Sequence[str] = CSV_FIELDS) -> str:
  out = io.StringIO()
  writer = csv.DictWriter(out, fieldnames=fields, restval="")
  writer.writeheader()
  for row in rows:
    writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
  return out.getvalue()


def learning_curve(returns: Sequence[np.ndarray], reps: int = CURVE_RESAMPLES) -> tuple[np.ndarray, ...]:
  """(episodes, IQM, low, high) over runs of the moving-average return, at up to CURVE_POINTS episodes."""
  length = min(len(r) for r in returns)
  episodes = np.unique(np.linspace(0, length - 1, CURVE_POINTS).astype(int))
  smooth = np.stack([moving_average(r[:length])[episodes] for r in returns])  # [runs, points]
  curve = [est.interval_estimate(est.iqm, smooth[:, [i]], reps=reps, seed=i) for i in range(len(episodes))]
  value, low, high = (np.array([c[k] for c in curve]) for k in range(3))
  return episodes + 1, value, low, high


def _panels(count: int):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  columns = min(count, 3)
  rows = -(-count // columns)
  figure, axes = plt.subplots(rows, columns, figsize=(4.5 * columns, 3.3 * rows), squeeze=False,
                              sharex=True, sharey=True)
  for ax in axes.flat[count:]:
    ax.set_visible(False)
  return plt, figure, axes.flat


def plot_profiles(path: str, spec: Spec, cells: Sequence[Cell], data: dict, score: str, reps: int) -> None:
  plt, figure, axes = _panels(len(cells))
  for ax, cell in zip(axes, cells):
    for method in spec.methods:
      scores = est.runs_column(data[cell.name][method][score])
      if not len(scores):
        continue
      value, low, high = est.interval_estimate(lambda s: est.score_distribution(s, TAUS), scores, reps=reps)
      line, = ax.plot(TAUS, value, label=method)
      if np.all(np.isfinite(low)):
        ax.fill_between(TAUS, low, high, color=line.get_color(), alpha=0.2)
    ax.set_title(cell.name, fontsize=9)
    ax.grid(alpha=0.3)
  axes[0].legend(fontsize=8)
  figure.supxlabel(f"return tau ({score})")
  figure.supylabel("share of runs scoring > tau")
  figure.tight_layout()
  run_folder.save_figure(figure, path, dpi=110)
  plt.close(figure)


def plot_curves(path: str, spec: Spec, cells: Sequence[Cell], data: dict, reps: int) -> None:
  plt, figure, axes = _panels(len(cells))
  for ax, cell in zip(axes, cells):
    for method in spec.methods:
      returns = data[cell.name][method]["returns"]
      if not returns:
        continue
      episodes, value, low, high = learning_curve(returns, reps)
      line, = ax.plot(episodes, value, label=method)
      if np.all(np.isfinite(low)):
        ax.fill_between(episodes, low, high, color=line.get_color(), alpha=0.2)
    ax.set_title(cell.name, fontsize=9)
    ax.grid(alpha=0.3)
  axes[0].legend(fontsize=8)
  figure.supxlabel("training episode")
  figure.supylabel(f"return (moving average {MOVING_AVERAGE}, IQM)")
  figure.tight_layout()
  run_folder.save_figure(figure, path, dpi=110)
  plt.close(figure)


def plot_differences(path: str, spec: Spec, cells: Sequence[Cell], rows: Sequence[dict], score: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  baselines = spec.baselines
  figure, ax = plt.subplots(figsize=(7, 0.45 * len(cells) * max(1, len(baselines)) + 1.5))
  by_key = {(r["cell"], r["method"]): r for r in rows if r["score"] == score}
  for k, method in enumerate(baselines):
    offset = (k - (len(baselines) - 1) / 2) * 0.8 / max(1, len(baselines))
    ys, xs, errors = [], [], [[], []]
    for y, cell in enumerate(cells):
      row = by_key.get((cell.name, method), {})
      if "mean_difference" not in row:
        continue
      ys.append(y + offset)
      xs.append(row["mean_difference"])
      low, high = row["difference_low"], row["difference_high"]
      errors[0].append(xs[-1] - low if np.isfinite(low) else 0.0)
      errors[1].append(high - xs[-1] if np.isfinite(high) else 0.0)
    ax.errorbar(xs, ys, xerr=errors, fmt="o", capsize=3, label=f"{spec.proposed} - {method}")
  ax.axvline(0.0, color="black", linewidth=0.8)
  ax.set_yticks(range(len(cells)), [c.name for c in cells], fontsize=8)
  ax.invert_yaxis()
  ax.set_xlabel(f"difference of mean return, {score} (95% CI)")
  ax.grid(axis="x", alpha=0.3)
  if baselines:
    ax.legend(fontsize=8)
  figure.tight_layout()
  run_folder.save_figure(figure, path, dpi=110)
  plt.close(figure)


def write_report(study_dir: str, spec: Spec, cells: Sequence[Cell], reps: int = est.RESAMPLES,
                 options: str = "", stage: Stage | None = None, note: str = "",
                 sections: Sequence[str] = ()) -> list[dict]:
  """Reads every (finished) cell and writes study.md, study.csv, variances.csv and the figures; returns the rows.

  ``options``: the command line's options after the spec (``--seeds``, ``--cells``), for study.md;
  ``stage``, ``note``: the stage the folder holds and what its seeds are (a study in stages);
  ``sections``: more study.md lines (the confirmatory tests of a study without stages).
  """
  data = {cell.name: {m: load_method(cell_dir(study_dir, cell), m) for m in spec.methods} for cell in cells}
  rows = []
  for cell in cells:
    rows += [{"cell": cell.name, **row} for row in cell_statistics(data[cell.name], spec, reps)]
  run_folder.write_atomic(os.path.join(study_dir, "study.csv"), study_csv(rows))
  variances = variance_rows(data, spec, cells)
  run_folder.write_atomic(os.path.join(study_dir, "variances.csv"), study_csv(variances, VARIANCE_FIELDS))
  curve_reps = min(reps, CURVE_RESAMPLES)
  for score in SCORES:
    plot_profiles(os.path.join(study_dir, f"profiles-{score}.png"), spec, cells, data, score, curve_reps)
    plot_differences(os.path.join(study_dir, f"differences-{score}.png"), spec, cells, rows, score)
  plot_curves(os.path.join(study_dir, "curves.png"), spec, cells, data, curve_reps)
  effects = reading_effects(data, spec, cells, rows, reps)
  run_folder.write_atomic(os.path.join(study_dir, "study.md"),
                          study_markdown(spec, cells, rows, reps, options, effects, variances, stage, note, sections))
  return rows


def write_overview(study_dir: str, spec: Spec, stages: Sequence[tuple[Stage, Sequence[Cell], str]],
                   options: str = "", sections: Sequence[str] = (), unfinished: Sequence[str] = ()) -> None:
  """Writes the study's own study.md for a study in stages (:func:`overview_markdown`)."""
  run_folder.write_atomic(os.path.join(study_dir, "study.md"),
                          overview_markdown(spec, stages, options, sections, unfinished))
