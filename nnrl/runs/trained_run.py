"""A finished training run, read: the one reader of a run folder that ``nnrl.train`` wrote.

``TrainedRun.open(run_dir)`` reads the folder's ``config.json`` and answers what the
explanations and the videos need to know of the run, each question in one place:

* its methods, their family (``nnrl.methods.Method.family``: a PPO actor or a DQN's
  Q-network) and the kind of their network's outputs (:data:`OUTPUT_KINDS`);
* the env it trained in and its episode length;
* how many runs (seeds x sweep points) it holds, and each method's best one;
* the acting network's parameters of each method (``params/<method>.msgpack``);
* the readers' lock on the folder, and the exit codes of its command lines.

A request it cannot serve raises :class:`Refused`, one line and the exit code to end with.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from collections.abc import Iterator, Sequence
from typing import Any

from nnrl.methods import METHODS
from nnrl.runs import run_folder
from nnrl.runs.exit_codes import EXIT_BUSY, EXIT_IO, EXIT_USAGE
from nnrl.settings.config import json_settings
from nnrl.settings.envs import DEFAULT_ENV, EnvConfig, EnvSpec, env_spec, make_env


# What the acting network's outputs are: a PPO actor's logits (softmax: the action
# probabilities), a plain DQN's Q-values, or a dueling DQN's advantage stream (whose argmax
# is the Q-values'; nnrl.agents.dqn). Each maps to the name figures print.
OUTPUT_KINDS = {"logits": "logits", "q_values": "Q-values", "advantages": "advantages"}


class Refused(ValueError):
  """A request a run cannot serve: one line for stderr, and the exit code (2: bad input)."""

  def __init__(self, message: str, code: int = EXIT_USAGE):
    super().__init__(message)
    self.code = code


def acting_network(family: str) -> str:
  """The key of the acting network in a method's saved parameters, by the method's family."""
  return "q" if family == "dqn" else "actor"


def output_kind(family: str, saved: dict) -> str:
  """The kind (:data:`OUTPUT_KINDS`) of the acting network's outputs of a method's ``saved`` params.

  A PPO actor gives logits; a DQN's network gives Q-values, or advantages when the saved
  parameters hold the dueling value stream beside it.
  """
  if family != "dqn":
    return "logits"
  return "advantages" if "value" in saved else "q_values"


@dataclasses.dataclass(frozen=True)
class TrainedRun:
  """A run folder's recorded configuration, and what follows from it (module docstring).

  Attributes:
    path: the run folder.
    config: its ``config.json``.
  """

  path: str
  config: dict

  @classmethod
  def open(cls, run_dir: str) -> TrainedRun:
    """Reads ``run_dir``'s config.json; raises Refused unless it is an nnrl run with methods."""
    try:
      config = run_folder.load_config(run_dir)
      # Every key it has, of the type the command line gives it (nnrl.settings.config); a
      # reader defaults what is missing (a hand-made or an older folder).
      # (An older layout recorded the env as a top-level "env" object; env_config reads it.)
      settings = {k: v for k, v in config.items() if not (k == "env" and isinstance(v, dict))}
      json_settings(settings, os.path.join(run_dir, run_folder.CONFIG_FILE), require_all=False)
    except (OSError, ValueError) as error:  # UsageError is a ValueError
      raise Refused(str(error)) from None
    if not isinstance(config.get("methods"), list):
      raise Refused(f"{run_dir!r} is not an nnrl run: config.json has no 'methods'")
    return cls(run_dir, config)

  # -- what the run holds ------------------------------------------------------------------
  @property
  def methods(self) -> tuple[str, ...]:
    return tuple(self.config["methods"])

  @property
  def num_runs(self) -> int:
    """Runs per method along the saved leading axis: seeds times the sweep's points."""
    points = len(self.config.get("sweep_actor_lrs", [None])) if self.config.get("sweep") else 1
    return int(self.config.get("seeds", 1)) * points

  def family(self, method: str) -> str:
    """``Method.family`` of ``method``: "ppo" (an actor acts) or "dqn" (a Q-network does)."""
    return METHODS[method].family if method in METHODS else "ppo"

  def check_methods(self, methods: Sequence[str] | None) -> list[str]:
    """The methods asked for (None: all of the run's); Refused names one the run lacks, or none asked for."""
    if methods is not None and not methods:  # a bare --methods
      raise Refused(f"--methods is empty: give one or more of {', '.join(self.methods)}, or leave it out for all")
    unknown = [m for m in (methods or []) if m not in self.methods]
    if unknown:
      raise Refused(f"{self.path!r} has no method {', '.join(unknown)} (it has {', '.join(self.methods)})")
    return list(methods) if methods else list(self.methods)

  # -- the env -----------------------------------------------------------------------------
  def env_config(self) -> EnvConfig:
    """The env the run trained in, and its settings (``nnrl.settings.envs.EnvConfig``).

    Read from ``config["plan"]["env"]`` (what nnrl.train records), else ``config["env"]`` (an
    older layout), else the trainer's top-level ``env`` / ``env_model`` / ``mjcf`` /
    ``reset_noise`` / ``observation_range``. A setting it does not record is left to the env's
    own default, as the run had it; one the env does not take (a recorded ``control_dt``) is
    dropped. The time limit is the recorded ``episode_length``, else the top-level one, else
    the env's. Refused if the env is not registered here.
    """
    config = self.config
    plan = config.get("plan") if isinstance(config.get("plan"), dict) else {}
    source = plan.get("env") if isinstance(plan.get("env"), dict) else config.get("env")
    if not isinstance(source, dict):
      source = {"model": config.get("env_model"), "xml_path": config.get("mjcf"),
                "reset_noise": config.get("reset_noise"), "observation_range": config.get("observation_range")}
    name = source.get("name") or (config["env"] if isinstance(config.get("env"), str) else DEFAULT_ENV)
    try:
      spec = env_spec(name)
    except ValueError as error:
      raise Refused(f"{self.path!r} trained in an env not registered here: {error}") from None
    length = source.get("episode_length") or config.get("episode_length") or spec.defaults.episode_length
    return EnvConfig(name=name, episode_length=int(length),
                     **{k: source[k] for k in spec.settings if source.get(k) is not None})

  def env_spec(self) -> EnvSpec:
    """The registry's entry for the run's env: its observations' and actions' names, its figure states."""
    return env_spec(self.env_config().name)

  def make_env(self):
    """The unbatched env the run trained in (``nnrl.settings.envs.make_env``)."""
    return make_env(self.env_config())

  # -- parameters and scores ---------------------------------------------------------------
  def params_path(self, method: str) -> str:
    return run_folder.params_path(self.path, method)

  def has_params(self, method: str) -> bool:
    return os.path.isfile(self.params_path(method))

  def saved_params(self, method: str) -> dict[str, Any]:
    """Every network of ``method``'s ``params/<method>.msgpack``, leaves [R, ...] (numpy).

    Raises:
      FileNotFoundError: the method has no parameters.
      ValueError: the file cannot be read, or holds no acting network for the method's family.
    """
    path = self.params_path(method)
    try:
      saved = run_folder.load_params(self.path, method)
    except FileNotFoundError:
      raise
    except (OSError, ValueError) as error:
      raise ValueError(f"{path!r} cannot be read ({type(error).__name__}: {error})") from None
    if not isinstance(saved, dict) or acting_network(self.family(method)) not in saved:
      raise ValueError(f"{path!r} holds no acting network (no {acting_network(self.family(method))!r} parameters)")
    return saved

  def acting_params(self, method: str) -> tuple[Any, str]:
    """(the acting network's params [R, ...], their output kind) of ``method`` (see saved_params)."""
    saved = self.saved_params(method)
    return saved[acting_network(self.family(method))], output_kind(self.family(method), saved)

  def best_seed(self, method: str, num_runs: int) -> int:
    """The run with the best evaluation score in results/<method>.json; 0 if none has one."""
    try:
      with open(run_folder.results_path(self.path, method)) as f:
        scores = json.load(f).get("evaluation") or []
    except (OSError, ValueError, AttributeError):
      scores = []
    scored = [(s, i) for i, s in enumerate(scores[:num_runs]) if isinstance(s, (int, float)) and math.isfinite(s)]
    return max(scored, key=lambda pair: (pair[0], -pair[1]))[1] if scored else 0

  # -- the folder --------------------------------------------------------------------------
  def check_free(self) -> None:
    """Refused (75) at once if another process works in the folder (a run still training)."""
    check_free(self.path)

  @contextlib.contextmanager
  def locked(self, command: str) -> Iterator[None]:
    """Holds the folder's lock for ``command`` while the block writes; Refused if it cannot."""
    lock = run_folder.RunLock(self.path)
    try:
      lock.acquire(command)
    except run_folder.FolderInUse as error:
      raise Refused(str(error), EXIT_BUSY) from None
    except OSError as error:
      raise Refused(f"{self.path!r}: cannot write there ({error.strerror})", EXIT_IO) from None
    try:
      yield
    finally:
      lock.release()


def check_free(run_dir: str) -> None:
  """Refused (75) if another process holds ``run_dir``'s lock."""
  try:
    run_folder.RunLock(run_dir).check_free()
  except run_folder.FolderInUse as error:
    raise Refused(str(error), EXIT_BUSY) from None
