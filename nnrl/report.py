"""The paper's Table 1 and Figure 1 from a run's per-episode metrics.

Training = mean return of the last 100 training episodes of a seed; evaluation
= mean return of the greedy evaluation episodes of a seed. The table gives the
mean and the variance over seeds (population variance, ddof=0, as "mean +-
variance" in the paper), the standard deviation, and every seed's value.
"""

import csv
import io
import os
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nnrl.ppo import EPISODE_FIELDS  # noqa: E402

MOVING_AVERAGE = 100  # the paper's smoothing window
TRAINING_WINDOW = 100  # episodes averaged for the "training" column


def moving_average(x: np.ndarray, window: int = MOVING_AVERAGE) -> np.ndarray:
  """Trailing moving average [len(x)]; the first values average what exists."""
  x = np.asarray(x, dtype=np.float64)
  csum = np.concatenate([[0.0], np.cumsum(x)])
  counts = np.minimum(np.arange(1, len(x) + 1), window)
  return (csum[1:] - csum[np.maximum(np.arange(1, len(x) + 1) - window, 0)]) / counts


def training_score(episode_returns: np.ndarray) -> float:
  """Mean return of the last 100 training episodes."""
  return float(np.mean(episode_returns[-TRAINING_WINDOW:]))


def table_rows(results: Mapping[str, Mapping]) -> list[dict]:
  """One row per method from ``{method: {"training": [S], "evaluation": [S]}}``."""
  rows = []
  for method, r in results.items():
    train, evaluation = np.asarray(r["training"], float), np.asarray(r["evaluation"], float)
    rows.append({
        "method": method,
        "training_mean": train.mean(), "training_var": train.var(), "training_std": train.std(),
        "evaluation_mean": evaluation.mean(), "evaluation_var": evaluation.var(),
        "evaluation_std": evaluation.std(),
        "training_per_seed": " ".join(f"{x:.2f}" for x in train),
        "evaluation_per_seed": " ".join(f"{x:.2f}" for x in evaluation),
        "min_actor_param": r.get("min_actor_param", float("nan")),
        "failed_seeds": " ".join(str(s) for s in r.get("failed_seeds", [])),
    })
  return rows


def table_markdown(rows: Sequence[dict], max_return: int = 195) -> str:
  """The rows as the paper's Table 1 (mean +- variance), with std and seeds."""
  out = io.StringIO()
  out.write("| method | training | evaluation | training std | evaluation std | min actor param |\n")
  out.write("| --- | --- | --- | --- | --- | --- |\n")
  for r in rows:
    out.write(f"| {r['method']} | {r['training_mean']:.2f} +- {r['training_var']:.2f} | "
              f"{r['evaluation_mean']:.2f} +- {r['evaluation_var']:.2f} | {r['training_std']:.2f} | "
              f"{r['evaluation_std']:.2f} | {r['min_actor_param']:.3g} |\n")
  out.write(f"\nmean +- variance over seeds (ddof=0); maximum return {max_return}. "
            "Training: last 100 training episodes; evaluation: greedy episodes from random starts.\n\n")
  out.write("| method | training per seed | evaluation per seed | failed seeds |\n| --- | --- | --- | --- |\n")
  for r in rows:
    out.write(f"| {r['method']} | {r['training_per_seed']} | {r['evaluation_per_seed']} | "
              f"{r['failed_seeds'] or '-'} |\n")
  return out.getvalue()


def write_table(run_dir: str, results: Mapping[str, Mapping]) -> str:
  """Writes ``table.md`` and ``table.csv``; returns the markdown."""
  rows = table_rows(results)
  markdown = table_markdown(rows)
  with open(os.path.join(run_dir, "table.md"), "w") as f:
    f.write(markdown)
  with open(os.path.join(run_dir, "table.csv"), "w", newline="") as f:
    writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["method"])
    writer.writeheader()
    writer.writerows(rows)
  return markdown


def write_episode_csv(path: str, episode_logs: Sequence[np.ndarray],
                      labels: Sequence[tuple[float, int]]) -> None:
  """Writes per-episode metrics of every run.

  Args:
    path: the CSV to write.
    episode_logs: per run, [E, 4] rows of (return, length, chosen_prob, update).
    labels: per run, its (actor learning rate, seed).
  """
  with open(path, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(["run", "seed", "actor_lr", "episode", *EPISODE_FIELDS])
    for run, (log, (lr, seed)) in enumerate(zip(episode_logs, labels, strict=True)):
      for episode, (ret, length, prob, update) in enumerate(log):
        writer.writerow([run, seed, f"{lr:g}", episode, f"{ret:g}", int(length), f"{prob:.6f}", int(update)])


def plot_training(path: str, logs: Mapping[str, np.ndarray]) -> None:
  """The paper's Figure 1: return and chosen-action probability over episodes.

  Args:
    path: the PNG to write.
    logs: ``{method: episode_logs [S, E, 4]}``; curves are moving averages of
      100 episodes, the line the mean over seeds, the band its min..max.
  """
  fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
  for method, log in logs.items():
    for ax, field, label in ((axes[0], 0, "return"), (axes[1], 2, "probability of the chosen action")):
      curves = np.stack([moving_average(seed_log[:, field]) for seed_log in log])
      episodes = np.arange(1, curves.shape[1] + 1)
      line, = ax.plot(episodes, curves.mean(0), label=method, lw=1.5)
      ax.fill_between(episodes, curves.min(0), curves.max(0), color=line.get_color(), alpha=0.2)
      ax.set_xlabel("training episode")
      ax.set_ylabel(label)
  axes[0].axhline(195, color="gray", ls=":", lw=1)
  axes[0].set_title(f"training return (moving average {MOVING_AVERAGE}; band: min-max over seeds)")
  axes[1].set_title("action probability")
  axes[0].legend(loc="upper left")
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
