"""Which run folder may teach a plan's student: the checks that read only files, without JAX.

``--teacher RUN_DIR`` must name another run folder that ``nnrl.train`` wrote, finished training
an ``unconstrained`` method in, in the student's env and on its observations, with the seeds
that ``--teacher-seed same`` asks for. :func:`open_teacher` checks all of that from the folder's
config.json and results, so ``python -m nnrl.train`` refuses a wrong folder as soon as it has
its plan, before JAX loads (issue 29). nnrl.training.teacher calls it again when it loads the
teacher's arrays, and adds the one check that needs them: that they are parameters of the
student's architecture.
"""

from __future__ import annotations

import os

from nnrl.runs import run_folder
from nnrl.runs.trained_run import Refused, TrainedRun
from nnrl.settings.config import Plan, UsageError

TEACHER_METHOD = "unconstrained"


def refusal(plan: Plan, message: str) -> UsageError:
  """The one-line refusal of ``plan``'s ``--teacher``, naming the folder."""
  return UsageError(f"--teacher {plan.config.teacher!r}: {message}")


def open_teacher(plan: Plan) -> TrainedRun | None:
  """The run folder of ``plan``'s teacher (None without --teacher); UsageError if it cannot teach."""
  cfg = plan.config
  if cfg.teacher is None:
    return None
  if os.path.realpath(cfg.teacher) == os.path.realpath(plan.out):
    raise refusal(plan, "is this run's own --out: a teacher is another, finished run")
  try:
    run = TrainedRun.open(cfg.teacher)
  except Refused as error:
    raise refusal(plan, str(error)) from None
  if TEACHER_METHOD not in run.methods:
    raise refusal(plan, f"has no {TEACHER_METHOD!r} method (it has {', '.join(run.methods)}): a teacher is a "
                        "trained unconstrained PPO actor")
  if not os.path.isfile(run_folder.results_path(run.path, TEACHER_METHOD)):
    raise refusal(plan, f"has not finished training {TEACHER_METHOD!r} (no results/{TEACHER_METHOD}.json)")
  taught_in = run.env_config()
  if taught_in.name != plan.env.name:
    raise refusal(plan, f"was trained in env {taught_in.name!r}, this run trains in {plan.env.name!r}: give --env "
                        f"{taught_in.name}")
  default = run.env_spec().defaults.observation_range  # where none is recorded: the env's own
  observation_range = taught_in.observation_range or default
  if observation_range != (plan.env.observation_range or default):
    raise refusal(plan, f"was trained on {observation_range} observations, this run uses "
                        f"{plan.env.observation_range} ones: give --observation-range {observation_range}")
  teacher_runs(plan, run)  # --teacher-seed same: refused here if the teacher lacks a seed
  return run


def teacher_runs(plan: Plan, run: TrainedRun) -> list[int]:
  """The teacher's run index for each of the student's runs (``--teacher-seed``)."""
  if plan.config.teacher_seed == "best":
    return [run.best_seed(TEACHER_METHOD, run.num_runs)] * plan.num_runs
  if run.config.get("sweep"):
    raise refusal(plan, "is a learning-rate sweep: its runs have no one seed each; use --teacher-seed best")
  first = int(run.config.get("first_seed", 0))
  seeds = range(first, first + run.num_runs)
  missing = [seed for _, seed in plan.run_labels() if seed not in seeds]
  if missing:
    raise refusal(plan, f"has seeds {seeds.start}..{seeds.stop - 1}, not seed {missing[0]}: --teacher-seed same "
                        "needs the student's every seed; use --teacher-seed best, or a teacher with those seeds")
  return [seed - first for _, seed in plan.run_labels()]
