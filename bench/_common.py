"""Helpers shared by the bench/ scripts: the machine description and bench/RESULTS.md.

The scripts run as ``python bench/<name>.py``, so this folder is on ``sys.path`` and they
import this module as ``_common``.
"""

from __future__ import annotations

import datetime
import importlib.metadata
import os
import pathlib
import platform
import resource
import time

import jax

RESULTS = pathlib.Path(__file__).resolve().parent / "RESULTS.md"
RESULTS_HEADER = "# Benchmark results\n\nAppended by the scripts in bench/; newest last.\n"


def cpu_name() -> str:
  """The CPU model from /proc/cpuinfo (or platform.processor())."""
  cpu = platform.processor() or "unknown cpu"
  try:
    with open("/proc/cpuinfo") as cpuinfo:
      cpu = next(line.split(":", 1)[1].strip() for line in cpuinfo if line.startswith("model name"))
  except (OSError, StopIteration):
    pass
  return cpu


def machine() -> str:
  """One line: date, CPU, cores, and the versions of jax (backend), mujoco, mjx, brax."""
  import brax  # pylint: disable=g-import-not-at-top
  import mujoco  # pylint: disable=g-import-not-at-top
  return (f"{datetime.date.today().isoformat()}, {cpu_name()}, {os.cpu_count()} cores, "
          f"jax {jax.__version__} ({jax.default_backend()}), mujoco {mujoco.__version__}, "
          f"mujoco-mjx {importlib.metadata.version('mujoco-mjx')}, brax {brax.__version__}")


def load_average() -> str:
  """The 1-minute load average, e.g. "3.52" (other jobs on the machine make timings noisy)."""
  try:
    return f"{os.getloadavg()[0]:.2f}"
  except OSError:
    return "n/a"


def peak_rss_mib() -> float:
  """Peak resident memory of this process so far, MiB (Linux ru_maxrss is in KiB)."""
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def append_results(text: str) -> None:
  """Appends ``text`` (a markdown section) to bench/RESULTS.md, creating the file if needed."""
  if not RESULTS.exists():
    RESULTS.write_text(RESULTS_HEADER)
  with RESULTS.open("a") as results:
    results.write("\n" + text.rstrip("\n") + "\n")


def publish(text: str, append: bool = True) -> None:
  """Prints a results section and, unless ``append`` is False, appends it to RESULTS.md."""
  print(text)
  if append:
    append_results(text)


def time_one_chunk(agent, preset, seeds: int):
  """Compiles ``agent.run_chunk`` as ``nnrl.train`` does (seeds vmapped, sharded) and times one call.

  Returns:
    (the state after the chunk, on the host; run seconds; compile seconds; devices used).
  """
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  layout = devices.run_layout(seeds)
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds))
  hparams = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), preset.hparams())
  state = layout.place(jax.jit(jax.vmap(agent.init))(keys, hparams))
  start = time.perf_counter()
  chunk = jax.jit(layout.vmap(agent.run_chunk), compiler_options=devices.compiler_options(),
                  **layout.jit_shardings).lower(state).compile()
  compile_s = time.perf_counter() - start
  start = time.perf_counter()
  state, _ = jax.block_until_ready(chunk(state))
  return layout.to_host(state), time.perf_counter() - start, compile_s, layout.num_devices
