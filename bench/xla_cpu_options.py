"""Do XLA:CPU's per-program options speed up Algorithm 1? One chunk compiled under each.

``python bench/xla_cpu_options.py [--cell base] [--seeds 32] [--episodes 50] [--repeats 3] [--no-append]``

Issue 26 asks for the XLA:CPU flags that matter here, tried and measured, and applied per
program (``jax.jit(..., compiler_options=...)``, as nnrl.training.devices.compiler_options
does) if any pays. This compiles one chunk of Algorithm 1 (the `paper` preset's ``base`` cell
or the ``authors-guess`` cell of studies/readings.toml, asga, ``--seeds`` runs vmapped on one
device) once with nnrl's options and once with each candidate added, runs each chunk once
from the same state, then times ``--repeats`` rounds in which every variant runs once in turn
(so a change of load touches them all alike), and reports the fastest call of each, its
ratio to nnrl's options, and whether the chunk's actor parameters are bit for bit those of
nnrl's options. nnrl's own options run first and again last: the spread between those two
rows is the noise of the measurement.

The candidates are the XLA:CPU debug options this jaxlib accepts per program that bear on a
loop of many small kernels (copies, scheduling, fusion emitters, threading, presets); the ones
that change arithmetic (fast math, flush-to-zero, vector width) are left out, since a run's
bits must not change for speed.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import _common

CANDIDATES = {
    "copy insertion by region analysis": {"xla_cpu_copy_insertion_use_region_analysis": True},
    "concurrency-optimised scheduler": {"xla_cpu_enable_concurrency_optimized_scheduler": True},
    "scheduler type 1": {"xla_cpu_scheduler_type": "1"},
    "scheduler type 2": {"xla_cpu_scheduler_type": "2"},
    "Eigen single-threaded": {"xla_cpu_multi_thread_eigen": False},
    "fusion emitters on": {"xla_cpu_use_fusion_emitters": True},
    "tiling propagation": {"xla_cpu_experimental_enable_tiling_propagation": True},
    "optimisation preset 1": {"xla_cpu_opt_preset": "1"},
    "optimisation preset 2": {"xla_cpu_opt_preset": "2"},
}
CELLS = {
    "base": ({}, None),
    "authors-guess": ({"advantage": "mc", "minibatch_size": 195, "actor_bias_init": 0.0}, 0.0),
}


def measure(cell: str, seeds: int, episodes: int, repeats: int, candidates: list[str]) -> list[dict]:
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  devices.cap_vector_isa()
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from nnrl.agents import make_episodic_ppo  # pylint: disable=g-import-not-at-top
  from nnrl.envs import WheeledCartPole  # pylint: disable=g-import-not-at-top
  from nnrl.methods import METHODS  # pylint: disable=g-import-not-at-top
  from nnrl.settings.presets import PRESETS  # pylint: disable=g-import-not-at-top

  settings, reset_noise = CELLS[cell]
  preset = PRESETS["paper"]
  config = dataclasses.replace(preset.config, **settings, episodes=10_000, updates_per_chunk=episodes)
  env = WheeledCartPole(**({} if reset_noise is None else {"reset_noise": reset_noise}))
  agent = make_episodic_ppo(config, env, METHODS["asga"])
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds))
  hparams = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), preset.hparams())
  state = jax.jit(jax.vmap(agent.init))(keys, hparams)
  variants = {"nnrl's options": {}, **{name: CANDIDATES[name] for name in candidates}, "nnrl's options, again": {}}
  rows = []
  for name, extra in variants.items():
    start = time.perf_counter()
    program = jax.jit(jax.vmap(agent.run_chunk), compiler_options=dict(devices.compiler_options(), **extra)
                      ).lower(state).compile()
    compile_s = time.perf_counter() - start
    first, _ = jax.block_until_ready(program(state))
    rows.append({"name": name, "options": extra, "program": program, "first": first, "compile_s": compile_s,
                 "seconds": float("inf")})
  for _ in range(repeats):
    for row in rows:
      start = time.perf_counter()
      row["out"], _ = jax.block_until_ready(row["program"](row["first"]))
      row["seconds"] = min(row["seconds"], time.perf_counter() - start)
  reference = rows[0]
  for row in rows:
    row["steps_per_s"] = int(jnp.sum(row["out"].env_steps - row["first"].env_steps)) / row["seconds"]
    row["ratio"] = reference["seconds"] / row["seconds"]
    row["same_bits"] = all(np.array_equal(a, b) for a, b in zip(
        jax.tree.leaves(reference["out"].actor_params), jax.tree.leaves(row["out"].actor_params)))
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--cell", choices=sorted(CELLS), default="base")
  parser.add_argument("--seeds", type=int, default=32)
  parser.add_argument("--episodes", type=int, default=50)
  parser.add_argument("--repeats", type=int, default=3)
  parser.add_argument("--candidates", nargs="+", choices=list(CANDIDATES), default=list(CANDIDATES),
                      help="the options to try (default: all), by their names above")
  parser.add_argument("--no-append", action="store_true")
  args = parser.parse_args()
  rows = measure(args.cell, args.seeds, args.episodes, args.repeats, args.candidates)
  lines = [
      f"### XLA:CPU per-program options on Algorithm 1: {_common.machine()}", "",
      f"`python bench/xla_cpu_options.py --cell {args.cell} --seeds {args.seeds} --episodes {args.episodes} "
      f"--repeats {args.repeats}"
      + ("" if args.candidates == list(CANDIDATES) else " --candidates " + " ".join(f"'{c}'" for c in args.candidates))
      + f"`, asga, {args.seeds} runs on one device, load {_common.load_average()}; "
      "the fastest of the repeats, each option added to nnrl's own (nnrl.training.devices.compiler_options):",
      "", "| options | added | compile s | env steps/s | ratio to nnrl's | actor bits as nnrl's |",
      "| --- | --- | ---: | ---: | ---: | --- |"]
  for row in rows:
    added = ", ".join(f"`{k}={v}`" for k, v in row["options"].items()) or "none"
    lines.append(f"| {row['name']} | {added} | {row['compile_s']:.1f} | {row['steps_per_s']:,.0f} | "
                 f"{row['ratio']:.2f} | {'same' if row['same_bits'] else 'differ'} |")
  _common.publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
