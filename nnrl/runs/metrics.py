"""A run's per-episode metrics on disk, ``metrics/<method>.csv``, and the training scores over them.

The trainer writes one row per training episode and run (:func:`write_episode_csv`); the table,
the diagnostics and the studies read its columns back (:func:`read_episode_column`). A run's
training scores, which ``results/<method>.json`` records (``nnrl.training.outcome``) and the
table explains (``nnrl.analysis.report``), are computed here, once, from its episode returns.
"""

import csv
import io
import os
from collections.abc import Sequence

import numpy as np

from nnrl.episode_log import FIELDS
from nnrl.runs.run_folder import write_atomic

TRAINING_WINDOW = 100  # episodes averaged for the "training" score


def training_score(episode_returns: np.ndarray) -> float:
  """Mean return of the last 100 training episodes."""
  return float(np.mean(episode_returns[-TRAINING_WINDOW:]))


def training_all_score(episode_returns: np.ndarray) -> float:
  """Mean return of every training episode of a run."""
  return float(np.mean(episode_returns))


def metrics_path(run_dir: str, method: str) -> str:
  return os.path.join(run_dir, "metrics", f"{method}.csv")


def write_episode_csv(path: str, episode_logs: Sequence[np.ndarray],
                      labels: Sequence[tuple[float, int]]) -> None:
  """Writes per-episode metrics of every run.

  Args:
    path: the CSV to write.
    episode_logs: per run, [E, 4] rows of (return, length, chosen_prob, update).
    labels: per run, its (actor learning rate, seed).
  """
  out = io.StringIO()
  writer = csv.writer(out)
  writer.writerow(["run", "seed", "actor_lr", "episode", *FIELDS])
  for run, (log, (lr, seed)) in enumerate(zip(episode_logs, labels, strict=True)):
    for episode, (ret, length, prob, update) in enumerate(log):
      writer.writerow([run, seed, f"{lr:g}", episode, f"{ret:g}", int(length), f"{prob:.6f}", int(update)])
  write_atomic(path, out.getvalue())


def read_episode_column(run_dir: str, method: str, column: str) -> list[np.ndarray]:
  """Per run, one column (``"return"``, ``"chosen_prob"``, ...) of every training episode of
  ``metrics/<method>.csv`` (what :func:`write_episode_csv` wrote)."""
  with open(metrics_path(run_dir, method)) as f:
    header = f.readline().strip().split(",")
    table = np.loadtxt(f, delimiter=",", usecols=(header.index("run"), header.index(column)), ndmin=2)
  runs = table[:, 0].astype(int)
  return [table[runs == r, 1] for r in range(runs.max() + 1 if len(runs) else 0)]
