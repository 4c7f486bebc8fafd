"""Whether a run fits in this machine's memory: an estimate made before anything compiles.

The estimate is deliberately coarse (it only has to refuse runs that cannot fit, with one
line that says what to lower): the training state's size from ``jax.eval_shape``, times the
copies of it that live at once, plus the chunk's outputs, a vectorised agent's rollout
buffers and the evaluation's parallel episodes.
"""

import jax

from nnrl.settings.config import UsageError

MEMORY_HEADROOM = 0.8  # share of the available memory a run may plan to use
STATE_COPIES = 4  # the state on the device, its donated copy, the host copy, the checkpoint buffer
CHUNK_OUTPUT_BYTES = 8 * 4  # per run and update: up to 8 float32 metrics
ROLLOUT_BYTES = 32 * 4 * 3  # per run and rollout step: ~32 float32 values, about 3 live copies
EVAL_STEP_BYTES = 40  # per evaluation episode and step: the trajectory's values
EVAL_ENV_COPIES = 3  # env states per evaluation episode: current, next, the auto-reset one


def tree_bytes(tree) -> int:
  return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))


def check_memory(agent, env, key: jax.Array, hparams, runs: int, plan) -> None:
  """Raises UsageError if ``runs`` runs of ``agent`` would not fit in the memory free now.

  Args:
    agent: one method's agent (every method of a run has the same state structure).
    env: the unbatched env.
    key, hparams: one run's PRNG key and hyperparameters (only their shapes matter).
    runs: the runs along the vmapped axis, padding included.
    plan: the run's ``nnrl.settings.config.Plan``.
  """
  cfg = plan.agent_config
  state_bytes = runs * tree_bytes(jax.eval_shape(agent.init, key, hparams))
  env_bytes = tree_bytes(jax.eval_shape(env.reset, key))
  chunk_bytes = runs * cfg.updates_per_chunk * CHUNK_OUTPUT_BYTES
  rollout_bytes = runs * getattr(cfg, "batch_size", cfg.episode_length) * ROLLOUT_BYTES
  eval_bytes = runs * plan.config.eval_episodes * (env_bytes * EVAL_ENV_COPIES + cfg.episode_length * EVAL_STEP_BYTES)
  needed = STATE_COPIES * state_bytes + chunk_bytes + rollout_bytes + eval_bytes
  available = available_memory()
  if available is not None and needed > MEMORY_HEADROOM * available:
    gib = lambda b: f"{b / 2**30:.1f} GiB"
    raise UsageError(
        f"this run needs about {gib(needed)} of memory ({plan.num_runs} runs x {cfg.episodes:,} episodes, "
        f"{plan.config.eval_episodes:,} evaluation episodes), more than the {gib(available)} available: "
        "lower --seeds, --episodes, --eval-episodes or the batch sizes")


def available_memory() -> int | None:
  """Bytes of memory available to a new allocation (Linux MemAvailable), or None if unknown."""
  try:
    with open("/proc/meminfo") as f:
      for line in f:
        if line.startswith("MemAvailable:"):
          return int(line.split()[1]) * 1024
  except OSError:
    pass
  return None
