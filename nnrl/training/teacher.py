"""A run's teacher: read from a trained run folder, checked against the student, chosen per run.

``--teacher RUN_DIR`` names a folder that ``nnrl.train`` wrote and finished, with a trained
``unconstrained`` method (a PPO actor without constraints). :func:`load_teacher` reads it through
``nnrl.runs.trained_run`` (the one reader of run folders) and checks that it can teach this
student: first the folder's checks, which need no JAX and so also run with the command line's
(nnrl.training.teacher_folder: the same env and observations, for an actor trained on [-1, 1]
inputs says nothing sensible on [0, 1] ones), then the student's architecture. Each of the
student's runs gets one of the teacher's runs (``--teacher-seed``: its best, or the same seed),
stacked along the run axis as the traced data of ``nnrl.agents.distillation.Teacher``. Every
refusal is a ``UsageError``: one line, raised before anything is written.

After training, :func:`agreement_program` measures how often the student's greedy action is the
teacher's, on the states of each one's greedy episodes from the evaluation's starts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os

import jax
import jax.numpy as jnp
import numpy as np

from nnrl import policy
from nnrl.agents.distillation import Teacher, greedy_agreement
from nnrl.settings.config import Plan
from nnrl.training.teacher_folder import TEACHER_METHOD, open_teacher, refusal, teacher_runs


@dataclasses.dataclass(frozen=True)
class LoadedTeacher:
  """The teacher of every run of a plan, and where it came from.

  Attributes:
    teacher: the traced data, leaves [R, ...] (R: the plan's runs).
    record: what config.json's plan records of it (folder, method, runs used, file digest).
  """

  teacher: Teacher
  record: dict


def load_teacher(plan: Plan, network, observation_size: int) -> LoadedTeacher | None:
  """The teacher of ``plan`` (None without --teacher); UsageError if the folder cannot teach.

  Args:
    plan: the student's plan.
    network: the student's acting network (``agent.network``); the teacher must fit it.
    observation_size: the env's observation length.
  """
  run = open_teacher(plan)  # the folder's checks (nnrl.training.teacher_folder)
  if run is None:
    return None
  cfg = plan.config
  try:
    params, _ = run.acting_params(TEACHER_METHOD)
  except (FileNotFoundError, ValueError) as error:
    raise refusal(plan, str(error)) from None
  _check_fits(plan, params, network, observation_size, run.num_runs)
  indices = teacher_runs(plan, run)
  stacked = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[indices], jnp.float32), params)
  runs = plan.num_runs
  teacher = Teacher(stacked, jnp.full((runs,), cfg.distill_kl, jnp.float32),
                    jnp.full((runs,), cfg.distill_pkt, jnp.float32))
  with open(run.params_path(TEACHER_METHOD), "rb") as f:
    digest = hashlib.sha256(f.read()).hexdigest()
  record = {"folder": os.path.abspath(run.path), "method": TEACHER_METHOD, "runs": [int(i) for i in indices],
            "params_sha256": digest}
  return LoadedTeacher(teacher, record)


def _check_fits(plan: Plan, params, network, observation_size: int, runs: int) -> None:
  """UsageError unless ``params`` (leaves [runs, ...]: the teacher's) are parameters of ``network``."""
  expected = jax.eval_shape(lambda: network.init(jax.random.PRNGKey(0), jnp.zeros((observation_size,)))["params"])
  expected_leaves, expected_tree = jax.tree.flatten(expected)
  try:
    leaves, tree = jax.tree.flatten(params)
  except Exception:  # a malformed file: anything but a tree of arrays
    tree, leaves = None, []
  if tree != expected_tree or any(np.shape(x)[1:] != e.shape or np.shape(x)[:1] != (runs,)
                                  for x, e in zip(leaves, expected_leaves)):
    shapes = {jax.tree_util.keystr(p): list(np.shape(x)) for p, x in jax.tree_util.tree_flatten_with_path(params)[0]}
    raise refusal(plan, f"its {TEACHER_METHOD} actor is not this student's architecture "
                        f"({len(leaves)} arrays, e.g. {next(iter(shapes.items()), ('none', []))}), "
                        f"or holds other than its {runs} runs")


def agreement_program(env, network, episodes: int, episode_length: int):
  """``agree(student [R, ...], teacher [R, ...], keys [R]) -> (on the student's states [R], on the teacher's [R])``.

  Each share is over the states of that network's ``episodes`` greedy episodes from the starts
  ``keys`` choose (the evaluation's: ``nnrl.policy.rollout``), weighted by ``alive``. The first
  says how far the student acts as its teacher would where it goes; the second how well it
  represents the teacher's policy where the teacher goes.
  """
  def on_states_of(acting, student, teacher, key):
    trajectory = policy.rollout(env, network, acting, key, episodes, episode_length)
    return greedy_agreement(network, student, teacher, trajectory.obs, trajectory.alive)

  def agree(student, teacher, key):
    return on_states_of(student, student, teacher, key), on_states_of(teacher, student, teacher, key)

  return jax.jit(jax.vmap(agree))
