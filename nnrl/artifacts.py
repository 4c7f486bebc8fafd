"""Where a training run keeps its outputs, and how trained parameters are stored.

A run folder ``runs/<name>/`` holds::

  config.json              the full configuration (nnrl.train.TrainConfig)
  metrics/<method>.csv     one row per training episode and seed
  tensorboard/<method>/seed_<k>/   TensorBoard event files
  table.md, table.csv      the paper's Table 1 for this run
  training.png             the paper's Figure 1 for this run
  params/<method>/         trained parameters (orbax), every leaf with a leading
                           seed axis [S, ...]: {"actor": ..., "critic": ...}
  checkpoints/             full training state for --resume (orbax)
  explain/                 figures and numbers written by nnrl.explain
"""

import json
import os
from typing import Any

import jax
import orbax.checkpoint as ocp

CONFIG_FILE = "config.json"


def results_path(run_dir: str, method: str) -> str:
  """``results/<method>.json``: written last, so its presence marks a finished method."""
  return os.path.join(run_dir, "results", f"{method}.json")


def write_json_atomic(path: str, data: Any) -> None:
  """Writes JSON through a temporary file and a rename: never a half-written file."""
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    json.dump(data, f, indent=2)
  os.replace(tmp, path)


def params_dir(run_dir: str, method: str) -> str:
  return os.path.join(os.path.abspath(run_dir), "params", method)


def save_params(run_dir: str, method: str, params: dict[str, Any]) -> None:
  """Saves ``{"actor": ..., "critic": ...}`` (leading seed axis) of one method."""
  path = params_dir(run_dir, method)
  checkpointer = ocp.StandardCheckpointer()
  # Host (numpy) copies carry no device layout, so a run trained sharded over
  # several devices loads anywhere.
  params = jax.device_get(params)
  # orbax writes to a temporary folder and renames it on commit: atomic.
  checkpointer.save(path, params, force=True)
  checkpointer.wait_until_finished()


def load_params(run_dir: str, method: str) -> dict[str, Any]:
  """Loads the trained parameters of one method of a run (leading seed axis)."""
  path = params_dir(run_dir, method)
  if not os.path.isdir(path):
    raise FileNotFoundError(f"no trained parameters for method {method!r} in {run_dir!r} (looked in {path})")
  return ocp.StandardCheckpointer().restore(path)


def load_config(run_dir: str) -> dict[str, Any]:
  """Reads a run's ``config.json`` (keys: "methods", "seeds", "preset", ...)."""
  path = os.path.join(run_dir, CONFIG_FILE)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{run_dir!r} is not an nnrl run folder: {CONFIG_FILE} is missing")
  with open(path) as f:
    return json.load(f)
