"""The paper's Table 1 (beside the paper's own numbers, with statistics) and Figure 1.

Training = mean return of the last 100 training episodes of a run (``nnrl.runs.metrics``); evaluation = mean return
of the greedy evaluation episodes of a run. Per method the table gives the mean (std) over
seeds, the variance in a column of its own (population variance, ddof=0, as the paper's Table
1 gives it) beside the paper's, and the paper's means. Below it, for every baseline, the
difference ASGA - baseline paired by seed with a 95% bootstrap interval, the probability of
improvement P(ASGA > baseline) and a one-sided paired sign-flip p-value (``nnrl.analysis.stats``:
the estimators and the bootstrap of ``study.md`` too). A run that went non-finite has no
score: it is named, and left out.
"""

import csv
import io
import os
from collections.abc import Mapping, Sequence

import numpy as np

from nnrl.analysis import stats
from nnrl.episode_log import CHOSEN, RETURN
from nnrl.runs.metrics import TRAINING_WINDOW
from nnrl.runs.run_folder import save_figure, write_atomic

MOVING_AVERAGE = 100  # the paper's smoothing window
# The paper's proposal, for PPO and for the DQN of its future work: what the others are compared with.
PROPOSED = ("asga", "dqn-asga")

# Kirtas et al. 2023, Table 1: mean +- variance over 5 runs (their Webots cart-pole, Algorithm 1).
PAPER_TABLE = {
    "asga": {"training": (89.45, 1.04), "evaluation": (140.4, 43.9)},
    "csga-kaiming": {"training": (62.83, 39.64), "evaluation": (89.0, 98.59)},
    "csga-xavier": {"training": (53.67, 35.47), "evaluation": (58.2, 78.4)},
}
PAPER_NOTE = ("paper: Kirtas et al. 2023, Table 1, 5 runs in Webots with Algorithm 1; only the `paper` "
              "preset runs that protocol")


def moving_average(x: np.ndarray, window: int = MOVING_AVERAGE) -> np.ndarray:
  """Trailing moving average [len(x)]; the first values average what exists."""
  x = np.asarray(x, dtype=np.float64)
  csum = np.concatenate([[0.0], np.cumsum(x)])
  counts = np.minimum(np.arange(1, len(x) + 1), window)
  return (csum[1:] - csum[np.maximum(np.arange(1, len(x) + 1) - window, 0)]) / counts


def scored(values: Sequence) -> np.ndarray:
  """The scores of the runs that have one (a failed run's is None), float64 [k]."""
  return np.asarray([v for v in values if v is not None], np.float64)


def select_runs(results: Mapping, idx: list[int]) -> dict:
  """``results`` of a method restricted to the runs ``idx`` (one point of a sweep)."""
  out = dict(results)
  for key in ("runs", "training", "training_all", "evaluation", "min_actor_param_per_run"):
    if key in results:  # "training_all" is absent from runs written before it was recorded
      out[key] = [results[key][i] for i in idx]
  out["min_actor_param"] = min(out["min_actor_param_per_run"])
  keep = {(results["runs"][i]["seed"], results["runs"][i]["actor_lr"]) for i in idx}
  out["failed_runs"] = [r for r in results.get("failed_runs", []) if (r["seed"], r["actor_lr"]) in keep]
  return out


def _failed_label(run: Mapping, sweep: bool) -> str:
  return f"seed {run['seed']}" + (f" (actor lr {run['actor_lr']:g})" if sweep else "") + f" at update {run['update']}"


def run_seeds(results: Mapping) -> list[int]:
  """The seeds of a method's runs, in run order (results from before they were recorded: 0..N-1)."""
  runs = results.get("runs")
  return [int(r["seed"]) for r in runs] if runs else list(range(len(results["training"])))


def seed_ranges(seeds) -> str:
  """``0-4``, ``32-63``, ``0-3, 8``: a person's name for a set of seeds."""
  seeds, parts = sorted(set(seeds)), []
  for seed in seeds:
    if parts and seed == parts[-1][1] + 1:
      parts[-1][1] = seed
    else:
      parts.append([seed, seed])
  return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in parts) or "none"


def table_rows(results: Mapping[str, Mapping]) -> list[dict]:
  """One row per method from ``{method: results}`` (``results/<method>.json``)."""
  rows = []
  sweep = any(" (actor lr " in name for name in results)
  for name, r in results.items():
    train, evaluation = scored(r["training"]), scored(r["evaluation"])
    train_all = scored(r.get("training_all", []))
    method = name.split(" (actor lr ")[0]
    paper = PAPER_TABLE.get(method, {})
    describe = lambda x, stat: float(stat(x)) if len(x) else float("nan")
    rows.append({
        "method": name,
        "seeds": len(r["training"]),
        "seed_list": seed_ranges(run_seeds(r)),
        "scored_seeds": len(train),
        "training_mean": describe(train, np.mean), "training_var": describe(train, np.var),
        "training_std": describe(train, np.std),
        "training_all_mean": describe(train_all, np.mean), "training_all_var": describe(train_all, np.var),
        "training_all_std": describe(train_all, np.std),
        "evaluation_mean": describe(evaluation, np.mean), "evaluation_var": describe(evaluation, np.var),
        "evaluation_std": describe(evaluation, np.std),
        "paper_training_mean": paper.get("training", (float("nan"),) * 2)[0],
        "paper_training_var": paper.get("training", (float("nan"),) * 2)[1],
        "paper_evaluation_mean": paper.get("evaluation", (float("nan"),) * 2)[0],
        "paper_evaluation_var": paper.get("evaluation", (float("nan"),) * 2)[1],
        "training_per_seed": " ".join("failed" if x is None else f"{x:.2f}" for x in r["training"]),
        "evaluation_per_seed": " ".join("failed" if x is None else f"{x:.2f}" for x in r["evaluation"]),
        "min_actor_param": r.get("min_actor_param", float("nan")),
        "failed_runs": "; ".join(_failed_label(f, sweep) for f in r.get("failed_runs", [])),
    })
  return rows


def proposed_method(results: Mapping[str, Mapping]) -> str | None:
  """The method the others are compared with: asga (or dqn-asga), if the run has it."""
  return next((m for m in PROPOSED if m in results), None)


def comparison_rows(results: Mapping[str, Mapping]) -> list[dict]:
  """Per baseline: ASGA - baseline (training and evaluation), with intervals, P(ASGA > baseline) and p.

  The difference is paired by seed (run i of both methods is one seed: the same PRNG key),
  its interval and the sign-flip p-value over the seeds both scored. Empty unless the proposed
  method (:func:`proposed_method`) is among the methods.
  """
  proposed = proposed_method(results)
  if proposed is None:
    return []
  rows = []
  for name, r in results.items():
    if name == proposed:
      continue
    row = {"baseline": name}
    for column in ("training", "evaluation"):
      mine, theirs = results[proposed][column], r[column]
      paired = len(mine) == len(theirs) and run_seeds(results[proposed]) == run_seeds(r)
      if not paired or not len(scored(mine)) or not len(scored(theirs)):
        continue
      if any(a is not None and b is not None for a, b in zip(mine, theirs)):
        difference = stats.mean_difference(mine, theirs, paired=True)
        row.update({f"{column}_difference": difference.value, f"{column}_difference_low": difference.low,
                    f"{column}_difference_high": difference.high,
                    f"{column}_p": stats.paired_permutation_p(mine, theirs, alternative="greater")})
      improvement = stats.probability_of_improvement(mine, theirs)
      row.update({f"{column}_p_improvement": improvement.value, f"{column}_p_improvement_low": improvement.low,
                  f"{column}_p_improvement_high": improvement.high})
    rows.append(row)
  return rows


def _mean_std(mean: float, std: float) -> str:
  return "-" if np.isnan(mean) else f"{mean:.2f} ({std:.2f})"


def _number(value: float) -> str:
  return "-" if np.isnan(value) else f"{value:.2f}"


def _estimate(row: Mapping, key: str) -> str:
  if key not in row:
    return "-"
  low, high = row[f"{key}_low"], row[f"{key}_high"]
  interval = "" if np.isnan(low) else f" [{low:.2f}, {high:.2f}]"
  return f"{row[key]:+.2f}{interval}" if key.endswith("difference") else f"{row[key]:.2f}{interval}"


def table_markdown(rows: Sequence[dict], comparisons: Sequence[dict] = (), preset: str | None = None,
                   proposed: str = "asga", network: str = "actor", max_return: float | None = None) -> str:
  """The rows as the paper's Table 1: mean (std), the variances in their own columns beside the
  paper's, the seeds, and the comparisons of ``proposed``.

  ``network`` names the acting network in the minimum-parameter column: "actor", or "Q-network".
  ``max_return``: the highest return an episode can have (``nnrl.settings.envs.EnvSpec.max_return``),
  said under the table; None: not said.
  """
  out = io.StringIO()
  out.write("| method | training | training, all episodes | evaluation | training (paper) | evaluation (paper) | "
            "training variance | training, all episodes variance | training variance (paper) | "
            f"evaluation variance | evaluation variance (paper) | min {network} param |\n")
  out.write("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n")
  for r in rows:
    out.write(f"| {r['method']} | {_mean_std(r['training_mean'], r['training_std'])} | "
              f"{_mean_std(r['training_all_mean'], r.get('training_all_std', float('nan')))} | "
              f"{_mean_std(r['evaluation_mean'], r['evaluation_std'])} | "
              f"{_number(r['paper_training_mean'])} | {_number(r['paper_evaluation_mean'])} | "
              f"{_number(r['training_var'])} | {_number(r['training_all_var'])} | {_number(r['paper_training_var'])} | "
              f"{_number(r['evaluation_var'])} | {_number(r['paper_evaluation_var'])} | "
              f"{r['min_actor_param']:.3g} |\n")
  seeds = sorted({r["seeds"] for r in rows})
  seed_lists = sorted({r.get("seed_list", "") for r in rows} - {""})
  out.write(f"\nThis run{f' (preset `{preset}`)' if preset else ''}: mean (std) over "
            f"{'/'.join(map(str, seeds))} seeds ({'; '.join(f'seeds {s}' for s in seed_lists) or 'seeds'}), std and "
            "variance with ddof=0 (the paper's Table 1 gives the mean and the variance over 5 runs: its variances "
            f"are in the (paper) columns){'' if max_return is None else f'; maximum return {max_return:g}'}. Training: last "
            f"{TRAINING_WINDOW} training episodes; training, all episodes: every training episode (the paper does "
            "not say which it reports); evaluation: greedy episodes from random starts. "
            f"Columns marked (paper): {PAPER_NOTE}.\n")
  if comparisons:
    out.write(f"\n| {proposed} vs | training difference [95% CI] | P({proposed} > baseline), training | "
              "p, training | evaluation difference [95% CI] | "
              f"P({proposed} > baseline), evaluation | p, evaluation |\n")
    out.write("| --- | --- | --- | --- | --- | --- | --- |\n")
    for c in comparisons:
      p = lambda column: f"{c[column]:.3g}" if column in c else "-"
      out.write(f"| {c['baseline']} | {_estimate(c, 'training_difference')} | "
                f"{_estimate(c, 'training_p_improvement')} | {p('training_p')} | "
                f"{_estimate(c, 'evaluation_difference')} | {_estimate(c, 'evaluation_p_improvement')} | "
                f"{p('evaluation_p')} |\n")
    out.write(f"\nDifference: the mean over seeds of {proposed}'s score minus the baseline's on the same seed "
              "(paired: the methods of a seed train from its one PRNG key); P: the chance that a "
              f"{proposed} run scores more than a baseline run (ties half); intervals: 95% percentile bootstrap "
              f"over seeds ({stats.RESAMPLES:,} resamples; rliable's estimators, nnrl.analysis.estimators); p: "
              f"one-sided paired sign-flip test that {proposed} scores more (exact up to {stats.EXACT_SEEDS} seeds, "
              f"else {stats.PERMUTATIONS:,} random sign flips), not corrected for the table's several "
              "comparisons (a study's confirmatory stage is).\n")
  out.write("\n| method | training per seed | evaluation per seed | failed runs |\n| --- | --- | --- | --- |\n")
  for r in rows:
    out.write(f"| {r['method']} | {r['training_per_seed']} | {r['evaluation_per_seed']} | "
              f"{r['failed_runs'] or '-'} |\n")
  return out.getvalue()


def write_table(run_dir: str, results: Mapping[str, Mapping], preset: str | None = None,
                network: str = "actor", max_return: float | None = None) -> str:
  """Writes ``table.md`` and ``table.csv`` (one row per method, the comparisons as columns).

  ``network``: the acting network's name in the table, "actor" or "Q-network"; ``max_return``:
  as :func:`table_markdown`.
  """
  rows = table_rows(results)
  comparisons = comparison_rows(results)
  proposed = proposed_method(results) or "asga"
  markdown = table_markdown(rows, comparisons, preset, proposed, network, max_return)
  write_atomic(os.path.join(run_dir, "table.md"), markdown)
  by_baseline = {c["baseline"]: c for c in comparisons}
  csv_rows = [dict(r, **{f"{proposed}_minus_this_{k}": v for k, v in by_baseline.get(r["method"], {}).items()
                         if k != "baseline"}) for r in rows]
  fields = list(dict.fromkeys(k for r in csv_rows for k in r))
  out = io.StringIO()
  writer = csv.DictWriter(out, fieldnames=fields, restval="")
  writer.writeheader()
  writer.writerows(csv_rows)
  write_atomic(os.path.join(run_dir, "table.csv"), out.getvalue())
  return markdown


def plot_training(path: str, logs: Mapping[str, np.ndarray],
                  chosen_label: str = "probability of the chosen action", max_return: float | None = None) -> None:
  """The paper's Figure 1: return and chosen-action probability over episodes.

  Args:
    path: the PNG to write.
    logs: ``{method: episode_logs [S, E, 4]}``; curves are moving averages of
      100 episodes, the line the mean over seeds, the band its min..max.
    chosen_label: what the log's third column is (a DQN logs the share of greedy actions).
    max_return: the highest return an episode can have, drawn as a dotted line; None: no line.
  """
  from matplotlib.figure import Figure  # no pyplot: no display, no global state
  fig = Figure(figsize=(12, 4.2))
  axes = fig.subplots(1, 2)
  for method, log in logs.items():
    if log.shape[1] == 0:
      continue
    for ax, field, label in ((axes[0], RETURN, "return"), (axes[1], CHOSEN, chosen_label)):
      curves = np.stack([moving_average(seed_log[:, field]) for seed_log in log])
      episodes = np.arange(1, curves.shape[1] + 1)
      line, = ax.plot(episodes, curves.mean(0), label=method, lw=1.5)
      ax.fill_between(episodes, curves.min(0), curves.max(0), color=line.get_color(), alpha=0.2)
      ax.set_xlabel("training episode")
      ax.set_ylabel(label)
  if max_return is not None:
    axes[0].axhline(max_return, color="gray", ls=":", lw=1)
  axes[0].set_title(f"training return (moving average {MOVING_AVERAGE}; band: min-max over seeds)")
  axes[1].set_title(chosen_label)
  axes[0].legend(loc="upper left")
  fig.tight_layout()
  save_figure(fig, path, dpi=120)
