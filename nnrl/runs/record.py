"""What a run folder's config.json records, and the check that a resumed run still matches it.

config.json holds the settings (``nnrl.settings.config.config_to_json``), the folder's format
marker (``nnrl.runs.run_folder.FORMAT``) and, under ``plan``, what decided the run's training
state: :func:`plan_record`, plus what the runner knows of the env, JAX and a teacher. The
trainer writes it once, when a run starts (:func:`write_config`); ``--resume`` compares the
settings it reads back with that record (:func:`check_agrees_with_record`); the readers of a
finished run read it through ``nnrl.runs.trained_run``.
"""

import dataclasses
import json
import os

from nnrl.agents.configs import recorded_before
from nnrl.runs import run_folder
from nnrl.settings.envs import DEFAULT_ENV, ENV_SETTINGS, EnvConfig, env_spec
from nnrl.settings.config import DISTILLATION_SETTINGS, Plan, TrainConfig, UsageError, config_to_json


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


def env_record(env: EnvConfig, built) -> dict:
  """config.json's ``plan.env``: the env's name and settings, with what the built env ``built`` says of itself.

  The MJCF file it loaded (``xml_path``, the shipped one's path where none was given) and its
  control step, in seconds (``dt``), are recorded as the env has them.
  """
  settings = dict(env.settings(), xml_path=getattr(built, "xml_path", env.xml_path))
  return {"name": env.name, **{k: settings[k] for k in ENV_SETTINGS if settings.get(k) is not None},
          "control_dt": built.dt, "episode_length": env.episode_length}


def write_config(run_dir: str, config: TrainConfig, summary: dict) -> None:
  """Writes ``run_dir``'s config.json: the settings, the format marker, and ``summary`` as its plan."""
  run_folder.write_json_atomic(os.path.join(run_dir, run_folder.CONFIG_FILE),
                               dict(config_to_json(config), format=run_folder.FORMAT, plan=summary))


def check_agrees_with_record(plan: Plan, record, source: str) -> None:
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
  # A setting the agent gained later is absent from older runs, which trained with its declared
  # before value (nnrl.agents.configs.added).
  before = recorded_before(plan.agent_config)
  pairs = [(f"agent_config.{k}", v, was_config.get(k, before.get(k))) for k, v in now.pop("agent_config").items()]
  pairs += [(k, v, record.get(k)) for k, v in now.items() if k not in ("runs", "first_seed") or k in record]
  # ("runs" is absent from runs started before it was recorded: the checkpoints' shapes still are checked;
  # "first_seed" from runs started before it existed, which trained seeds 0..N-1.)
  pairs += [("first_seed", plan.config.first_seed, 0)] if "first_seed" not in record else []
  # A teacher taken out of the settings of a run that trained with one.
  if "distillation" in record and "distillation" not in now:
    pairs.append(("distillation", None, record["distillation"]))
  # (An env's name and observation range are absent from runs started before they were recorded:
  # the cart-pole, with [0, 1] observations.)
  pairs += [("env.name", plan.env.name, env.get("name", DEFAULT_ENV)),
            ("env.model", plan.env.model, env.get("model")),
            ("env.reset_noise", plan.env.reset_noise, env.get("reset_noise")),
            ("env.observation_range", plan.env.observation_range,
             env.get("observation_range", env_spec(plan.env.name).defaults.observation_range))]
  for name, value, was in pairs:
    if value != was:
      raise UsageError(f"{source}: its settings give {name} = {json.dumps(value)}, but the run was started with "
                       f"{json.dumps(was)}: a resumed run keeps what it trains; start a new run with --out")
