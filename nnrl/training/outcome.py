"""A trained method's outcome: its episode logs in memory and its ``results/<method>.json``.

:func:`method_results` is the one place the results file's schema is written down; the
table (``nnrl.analysis.report``) and the readers of a run (``nnrl.runs.trained_run``)
read what it writes.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from nnrl.episode_log import RETURN
from nnrl.runs.metrics import training_all_score, training_score


@dataclasses.dataclass(frozen=True)
class MethodOutcome:
  """A trained method, in memory: its per-episode logs and its results.

  Attributes:
    logs: [R, E, len(nnrl.episode_log.FIELDS)] episode logs (rows past a run's count are 0).
    counts: [R] logged episodes per run.
    results: what ``results/<method>.json`` holds.
  """

  logs: np.ndarray
  counts: np.ndarray
  results: dict | None = None

  @classmethod
  def of(cls, state, episodes: int) -> MethodOutcome:
    return cls(np.asarray(state.episode_log), np.minimum(np.asarray(state.episodes), episodes))

  def curves(self, runs: list[int] | None = None) -> np.ndarray:
    """[R, E, F] the logs of ``runs`` (default all), cut to the fewest episodes among them."""
    runs = list(range(len(self.counts))) if runs is None else runs
    shortest = int(min(self.counts[i] for i in runs))
    return self.logs[runs, :shortest]

  def run_logs(self) -> list[np.ndarray]:
    """Per run, its logged episodes [count, F]."""
    return [log[:c] for log, c in zip(self.logs, self.counts)]


def method_results(plan, method: str, state, acting, outcome: MethodOutcome, eval_returns: np.ndarray,
                   compile_s: float, run_s: float, steps: int, distillation: dict | None = None) -> dict:
  """The content of ``results/<method>.json``.

  Args:
    plan: the run's ``nnrl.settings.config.Plan``.
    method: the method's name.
    state: the final training state on the host (leaves [R, ...]).
    acting: the acting network's parameters of ``state`` (an actor; a DQN's Q-network).
    outcome: the method's episode logs.
    eval_returns: [R, eval_episodes] greedy evaluation returns.
    compile_s, run_s, steps: the chunk's compile time, the training time, env steps taken.
    distillation: with a teacher, its record and each run's greedy agreement with it
      (``nnrl.training.teacher``: "agreement_student_states", "agreement_teacher_states");
      the key is absent without one.

  The acting network's smallest parameter is kept as ``min_actor_param`` for a Q-network
  too (the file's key predates the DQN; the table names the network).
  """
  min_param = np.stack([x.reshape(x.shape[0], -1).min(axis=1) for x in jax.tree.leaves(acting)]).min(0)
  failed = [i for i, u in enumerate(state.nonfinite_update) if u >= 0]
  score = lambda i, value: None if i in failed else value
  labels = plan.run_labels()
  return {
      "method": method,
      "agent": plan.agent,
      "first_seed": plan.config.first_seed,
      "runs": [{"actor_lr": lr, "seed": seed} for lr, seed in labels],
      # A run that went non-finite has no score: its last episodes are not training.
      "training": [score(i, training_score(log[:c, RETURN]) if c else None)
                   for i, (log, c) in enumerate(zip(outcome.logs, outcome.counts))],
      # The mean over every training episode: what the paper's variances fit best (issue 21).
      "training_all": [score(i, training_all_score(log[:c, RETURN]) if c else None)
                       for i, (log, c) in enumerate(zip(outcome.logs, outcome.counts))],
      "evaluation": [score(i, float(r.mean())) for i, r in enumerate(eval_returns)],
      "evaluation_returns": eval_returns.tolist(),
      "episodes": outcome.counts.tolist(),
      "env_steps": state.env_steps.tolist(),
      "min_actor_param_per_run": min_param.tolist(),
      "min_actor_param": float(min_param.min()),
      "failed_runs": [{"seed": labels[i][1], "actor_lr": labels[i][0], "update": int(state.nonfinite_update[i])}
                      for i in failed],
      "nonfinite_update": state.nonfinite_update.tolist(),
      "compile_s": compile_s,
      "train_s": run_s,
      "steps_per_s": steps / run_s if run_s else None,
      **({} if distillation is None else {"distillation": distillation}),
  }
