"""A training run end to end: train every method, then Table 1, Figure 1, explanations, videos.

:func:`run_experiment` is the one place that sequences train -> report -> explain -> render,
above both training (``nnrl.training``) and the readers of a run (``nnrl.analysis``,
``nnrl.video``), which import neither each other nor this. Everything happens while the runner
holds the run folder's lock, and under the command line's signal handling (``nnrl.train``).

After every method is trained, :func:`finish` writes the paper's Table 1 (``table.md``,
``table.csv``) and Figure 1 (``training.png``), then runs the explanations
(``nnrl.analysis.explain``) and the videos (``nnrl.video.render``). Each of the last two can
be redone on its own afterwards, so from there on an interruption or a failure names the
commands that finish the job, and keeps the training outputs.
"""

from __future__ import annotations

import os
import signal
import sys

from nnrl.analysis import report
from nnrl.methods import METHODS
from nnrl.runs.exit_codes import interrupted_by
from nnrl.settings.envs import env_spec

# What a method's episode log holds in its CHOSEN column (nnrl.episode_log), by family.
CHOSEN_LABELS = {"ppo": "probability of the chosen action", "dqn": "share of greedy actions"}


def run_experiment(runner, stop) -> int:
  """Trains every method of ``runner``'s plan, then writes the report; returns the exit code.

  Args:
    runner: a ``nnrl.training.runner.Runner``, built (its input checked) but not yet run.
    stop: the signal flag: its ``signal`` becomes a signal number when the user asks to stop;
      :func:`finish` sets its ``finishing`` (the command line's ``StopRequest``, or a stand-in in tests).

  Returns:
    0, or the code of an interrupted training (130 / 143; 1 for a stop without a signal), or
    :func:`finish`'s.
  """
  with runner.holding_folder():
    outcomes = runner.train(stop)
    if isinstance(outcomes, int):  # stopped: a checkpoint is saved, nothing to report yet
      return outcomes
    return finish(runner.plan, outcomes, stop, runner.env) if runner.primary else 0


def finish(plan, outcomes: dict, stop, env) -> int:
  """Writes the table and figure for every method, then the explanations and videos.

  Args:
    plan: the run's ``nnrl.settings.config.Plan``.
    outcomes: ``{method: nnrl.training.outcome.MethodOutcome}``, results included.
    stop: the signal flag (:func:`run_experiment`); ``finishing`` is set here.
    env: the unbatched env the run trained in (the videos reuse it).

  Returns:
    The exit code: 0, 1 (the explanations or the videos failed), or 130 / 143 (a signal).
  """
  stop.finishing = True
  redo = f"python -m nnrl.train --resume {plan.out}"
  method = METHODS[plan.config.methods[0]]  # every method of a run has the same family
  try:
    if plan.config.sweep:
      table_results, curves = {}, {}
      for name, outcome in outcomes.items():
        for lr in plan.actor_lrs:
          idx = [i for i, (l, _) in enumerate(plan.run_labels()) if l == lr]
          key = f"{name} (actor lr {lr:g})"
          table_results[key] = report.select_runs(outcome.results, idx)
          curves[key] = outcome.curves(idx)
    else:
      table_results = {m: o.results for m, o in outcomes.items()}
      curves = {m: o.curves() for m, o in outcomes.items()}
    max_return = env_spec(plan.env.name).max_return(plan.env.episode_length)
    markdown = report.write_table(plan.out, table_results, preset=plan.config.preset, network=method.network_name,
                                  max_return=max_return)
    report.plot_training(os.path.join(plan.out, "training.png"), curves, chosen_label=CHOSEN_LABELS[method.family],
                         max_return=max_return)

    # The explanations, then the videos (their modules load inside the steps).
    def explain():
      from nnrl.analysis.explain import explain_run
      explain_run(plan.out, methods=list(outcomes))

    def render():
      from nnrl.video.render import render_run
      render_run(plan.out, methods=list(outcomes), env=env)

    finishing = [(name, work) for name, work, wanted in (("explain", explain, plan.config.explain),
                                                         ("render", render, plan.config.render))
                 if wanted and not plan.config.sweep]
    redo_from = lambda step: " && ".join(f"python -m nnrl.{later} {plan.out}" for later, _ in finishing[step:])
    redo = redo_from(0) or redo
    print("\n" + markdown)
    for step, (name, work) in enumerate(finishing):
      redo = redo_from(step)
      try:
        work()
      except (KeyboardInterrupt, OSError):
        raise
      except Exception as error:  # training outputs are written: keep them, say what failed
        print(f"nnrl.train: {name} failed ({type(error).__name__}: {error}); the training outputs are "
              f"complete, redo what is left with: {redo}", file=sys.stderr)
        return 1
      if stop.signal is not None and step + 1 < len(finishing):
        # A signal arrived but its KeyboardInterrupt was lost (raised inside a finaliser,
        # which Python only reports): stop before what is left, as it asked.
        redo = redo_from(step + 1)
        raise KeyboardInterrupt
  except KeyboardInterrupt:
    print(f"\ninterrupted while writing the report; the training outputs are kept. Finish with:\n  {redo}",
          file=sys.stderr)
    return interrupted_by(stop.signal or signal.SIGINT)
  print(f"outputs in {plan.out}/", file=sys.stderr)
  return 0
