"""Which folder a run may take, and taking it: a new run, a resumed one, an overwritten one.

:func:`resolve` turns a command line into a plan and checks its folder before anything is
written; :func:`open_folder` checks again under the folder's lock (another process may have
written there meanwhile), then writes ``config.json``. ``--overwrite`` replaces only a folder
that is provably an nnrl run (``nnrl.training.run_folder.nnrl_run_problem``).
"""

import contextlib
import dataclasses
import json
import os

from nnrl.training import run_folder
from nnrl.training.config import (DISTILLATION_SETTINGS, INVOCATION_SETTINGS, Plan, TrainConfig, UsageError,
                                  config_from_json, config_to_json, make_plan)


def resolve(config: TrainConfig) -> tuple[Plan, bool]:
  """The plan of a command line, and whether it resumes a run; checks the folder first.

  With ``--resume`` the run's own config.json wins, except for what belongs to this
  invocation (progress bar, processes). A run folder that holds no checkpoint yet (a run
  that died while compiling) resumes from the beginning. Without ``--resume`` the output
  folder must be new, empty, or (with ``--overwrite``) provably an nnrl run. The same checks
  run again under the folder's lock before anything is written (nnrl.training.runner).
  """
  if config.resume is not None:
    run_dir = config.resume
    run_folder.RunLock(run_dir).check_free()  # another process's folder: refuse at once
    try:
      saved = run_folder.load_config(run_dir)
    except (OSError, ValueError) as error:
      raise UsageError(f"--resume {run_dir!r}: {error}") from None
    source = os.path.join(run_dir, run_folder.CONFIG_FILE)
    invocation = {k: getattr(config, k) for k in INVOCATION_SETTINGS if k not in ("out", "resume")}
    resumed = dataclasses.replace(config_from_json(saved, source), out=run_dir, resume=run_dir, **invocation)
    try:
      plan = make_plan(resumed)
    except UsageError as error:
      raise UsageError(f"{source}: {error}") from None
    _check_agrees_with_record(plan, saved.get("plan"), source)
    return plan, True
  plan = make_plan(config)
  if config.process_id > 0:
    return plan, False  # the folder is process 0's to check and write
  if os.path.lexists(plan.out) and not os.path.isdir(plan.out):
    raise UsageError(f"--out {plan.out!r} exists and is not a folder")
  if os.path.isdir(plan.out):
    run_folder.RunLock(plan.out).check_free()
    check_output_folder(plan.out, config.overwrite)
  return plan, False


def plan_record(plan: Plan) -> dict:
  """What decides a run's training state, as config.json's ``plan`` records it (JSON types).

  The distillation settings only with a teacher: a run without one records what it did before
  they existed.
  """
  record = {"agent": plan.agent, "agent_config": dataclasses.asdict(plan.agent_config), "runs": plan.num_runs,
            "first_seed": plan.config.first_seed, "actor_lrs": list(plan.actor_lrs), "critic_lr": plan.critic_lr,
            "exponential_rate": plan.exponential_rate}
  if plan.distillation is not None:
    record["distillation"] = {name: getattr(plan.config, name) for name in DISTILLATION_SETTINGS}
  return record


def _check_agrees_with_record(plan: Plan, record, source: str) -> None:
  """Refuses a resumed config.json whose settings no longer give the run its checkpoints hold.

  The ``plan`` that nnrl wrote beside the settings when the run started is the record of
  what was trained; a setting edited since (seeds, episodes, a learning rate, the preset, an
  override) would mix two runs in one folder. Settings that only say how to finish (evaluation
  episodes, explanations, videos, checkpoint interval, devices) may change.
  """
  if not isinstance(record, dict):
    raise UsageError(f"{source}: key 'plan' is missing or not an object: it records what the run trained")
  env = record.get("env") if isinstance(record.get("env"), dict) else {}
  was_config = record.get("agent_config") if isinstance(record.get("agent_config"), dict) else {}
  now = json.loads(json.dumps(plan_record(plan)))
  # A setting the agent gained later is absent from older runs, which trained with its default.
  defaults = {f.name: f.default for f in dataclasses.fields(plan.agent_config)}
  pairs = [(f"agent_config.{k}", v, was_config.get(k, defaults.get(k))) for k, v in now.pop("agent_config").items()]
  pairs += [(k, v, record.get(k)) for k, v in now.items() if k not in ("runs", "first_seed") or k in record]
  # ("runs" is absent from runs started before it was recorded: the checkpoints' shapes still are checked;
  # "first_seed" from runs started before it existed, which trained seeds 0..N-1.)
  pairs += [("first_seed", plan.config.first_seed, 0)] if "first_seed" not in record else []
  # A teacher taken out of the settings of a run that trained with one.
  if "distillation" in record and "distillation" not in now:
    pairs.append(("distillation", None, record["distillation"]))
  pairs += [("env.model", plan.config.env_model, env.get("model")),
            ("env.reset_noise", plan.reset_noise, env.get("reset_noise")),
            ("env.observation_range", plan.observation_range, env.get("observation_range", "unit"))]
  for name, value, was in pairs:
    if value != was:
      raise UsageError(f"{source}: its settings give {name} = {json.dumps(value)}, but the run was started with "
                       f"{json.dumps(was)}: a resumed run keeps what it trains; start a new run with --out")


def check_output_folder(out: str, overwrite: bool) -> bool:
  """Raises UsageError unless the existing folder ``out`` may take a new run.

  It may when it is empty (but for nnrl's lock), or when it is provably an nnrl run and
  ``overwrite`` is set. Returns whether it holds a run, to be replaced.
  """
  entries = set(os.listdir(out)) - {run_folder.LOCK_FILE}
  if run_folder.CONFIG_FILE not in entries:
    if entries:
      raise UsageError(f"--out {out!r} is a non-empty folder that is not an nnrl run: choose another --out")
    return False
  problem = run_folder.nnrl_run_problem(out)
  if problem is not None:
    raise UsageError(f"--out {out!r} is not an nnrl run ({problem}): nnrl will not replace it; choose another --out")
  if not overwrite:
    raise UsageError(f"--out {out!r} already holds a run: pass --resume {out} to continue it, "
                     "--overwrite to replace it, or another --out")
  return True


def open_folder(plan: Plan, resuming: bool, summary: dict) -> run_folder.RunLock:
  """Creates (or checks) the run folder and takes its lock; writes config.json for a new run.

  Args:
    plan: the run's plan.
    resuming: whether the folder holds the run being resumed.
    summary: the derived plan to record in config.json under "plan".

  Returns:
    The lock, held; the caller releases it. On failure nothing this call created is left.
  """
  created = [] if resuming else _make_folders(plan.out)
  lock = run_folder.RunLock(plan.out)
  try:
    lock.acquire("nnrl.train")
  except run_folder.FolderInUse:
    run_folder.remove_folders(created)
    raise
  except OSError as error:
    run_folder.remove_folders(created)
    raise UsageError(f"--out {plan.out!r}: cannot write there ({error.strerror})") from None
  try:
    if not resuming:
      # Checked again under the lock: another process may have written it meanwhile.
      if check_output_folder(plan.out, plan.config.overwrite):
        run_folder.clear_run(plan.out)
      config_file = os.path.join(plan.out, run_folder.CONFIG_FILE)
      run_folder.write_json_atomic(config_file, dict(config_to_json(plan.config), format=run_folder.FORMAT,
                                                     plan=summary))
  except BaseException:
    lock.release()
    if not os.path.exists(os.path.join(plan.out, run_folder.CONFIG_FILE)):
      with contextlib.suppress(OSError):
        os.remove(lock.path)
      run_folder.remove_folders(created)
    raise
  return lock


def _make_folders(path: str) -> list[str]:
  try:
    return run_folder.make_folders(path)
  except OSError as error:
    raise UsageError(f"--out {path!r} cannot be created: {error.strerror}"
                     + (f" ({error.filename})" if error.filename and error.filename != path else "")) from None
