"""What a short training run's fixed cost is made of, and whether XLA:CPU options shorten its compile.

``python bench/compile_time.py [--seeds 2] [--episodes 40] [--updates-per-chunk 20] [--only run-once] [--uncapped]
[--no-append]``
``python bench/compile_time.py --trees OLD NEW [--methods asga csga-kaiming csga-xavier unconstrained] [--explain]
[--repeats 2] [--no-append]``

The test suite is bound by fixed costs, not by training (issue 29): a tiny run trains in a tenth of
a second and spends the rest importing, tracing and compiling. This script measures, on this
machine:

1. ``python -m nnrl.train`` on a tiny `paper` run (asga, ``--seeds`` seeds, ``--episodes``
   episodes, no explanations or videos), twice with one fresh JAX compilation cache: the first
   compiles, the second reads its programs from the cache, so what is left is imports, tracing
   and lowering, which no cache skips; and the imports a run makes (``import nnrl.train,
   nnrl.experiment, nnrl.training.runner``: JAX, MuJoCo, MJX, flax, optax, orbax).
2. One chunk of Algorithm 1 (the same settings, in this process, the persistent cache off):
   tracing and lowering ``jax.jit(jax.vmap(agent.run_chunk))``, then its XLA compile under
   nnrl's options (nnrl.training.devices.compiler_options) and under each compile-time candidate
   added to them, with whether the chunk's outputs are bit for bit nnrl's. nnrl's options run
   first and again last: the spread between those two rows is the noise of the measurement.
3. The programs a run executes once (nnrl.compile_options): the initial states of two methods of
   each of the paper, vectorised, tuned and dqn presets (``--seeds`` runs) and a video's one-episode rollout, each compiled at
   XLA's default level and with ``run_once_compiler_options`` (the persistent cache off): compile
   and run seconds (the rollout's actor is untrained: a short episode), and whether the outputs are
   the same bits. With ``--uncapped`` (and ``--only run-once``) they compile for the vector ISA
   that ``XLA_FLAGS`` names instead of nnrl's cap (nnrl.training.vector_isa), e.g.
   ``XLA_FLAGS=--xla_cpu_max_isa=AVX2``: what a library user's process on an FMA CPU compiles.

With ``--trees`` (nnrl checkouts, e.g. a ``git worktree`` of the commit before a change, the
baseline first) it measures only a study cell's fixed cost, in each tree in turn: the same tiny
`paper` run of ``--methods`` (a readings cell's four by default; ``--explain``: with the
explanations and the videos, as the default command), cold and then warm with a fresh compilation
cache per tree, ``--repeats`` times, the trees' order reversed every other repeat (this VM's
speed drifts by 10-25% over tens of minutes), each tree's nnrl first on ``PYTHONPATH``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import subprocess
import sys
import tempfile
import time

import _common

CANDIDATES = {
    "backend optimisation level 0": {"xla_backend_optimization_level": 0},
    "backend optimisation level 1": {"xla_backend_optimization_level": 1},
    "LLVM's expensive passes off": {"xla_llvm_disable_expensive_passes": True},
    "parallel codegen split 1": {"xla_cpu_parallel_codegen_split_count": 1},
    "parallel codegen split 4": {"xla_cpu_parallel_codegen_split_count": 4},
    "fusion emitters on": {"xla_cpu_use_fusion_emitters": True},
    "copy insertion by region analysis": {"xla_cpu_copy_insertion_use_region_analysis": True},
}


def _timed(command: list[str], env: dict[str, str], cwd: str | None = None) -> float:
  start = time.perf_counter()
  done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=900, cwd=cwd)
  if done.returncode != 0:
    raise RuntimeError(f"{' '.join(command)} exited {done.returncode}:\n{done.stderr[-2000:]}")
  return time.perf_counter() - start


def command_costs(seeds: int, episodes: int, updates_per_chunk: int) -> dict[str, float]:
  """Wall seconds: the imports, then the same tiny run cold and warm (one fresh cache)."""
  with tempfile.TemporaryDirectory(prefix="nnrl-compile-time-") as tmp:
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=os.path.join(tmp, "cache"),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    run = [sys.executable, "-m", "nnrl.train", "--methods", "asga", "--seeds", str(seeds), "--episodes",
           str(episodes), "--updates-per-chunk", str(updates_per_chunk), "--eval-episodes", "8", "--no-progress",
           "--no-explain", "--no-render", "--cpu-devices", "1"]
    imports = "import nnrl.train, nnrl.experiment, nnrl.training.runner"
    return {"imports": _timed([sys.executable, "-c", imports], env),
            "cold": _timed(run + ["--out", os.path.join(tmp, "cold")], env),
            "warm": _timed(run + ["--out", os.path.join(tmp, "warm")], env)}


def tree_costs(trees: list[str], methods: list[str], explain: bool, repeats: int, seeds: int, episodes: int,
               updates_per_chunk: int) -> list[dict]:
  """One row per (repeat, tree): wall seconds of the same tiny run, cold and warm (one fresh cache)."""
  rows = []
  for repeat in range(repeats):
    for tree in (trees if repeat % 2 == 0 else trees[::-1]):
      with tempfile.TemporaryDirectory(prefix="nnrl-compile-time-") as tmp:
        env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=os.path.join(tmp, "cache"),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0",
                   PYTHONPATH=os.pathsep.join(filter(None, [tree, os.environ.get("PYTHONPATH")])))
        run = [sys.executable, "-m", "nnrl.train", "--methods", *methods, "--seeds", str(seeds), "--episodes",
               str(episodes), "--updates-per-chunk", str(updates_per_chunk), "--eval-episodes", "8",
               "--no-progress", "--cpu-devices", "1", *([] if explain else ["--no-explain", "--no-render"])]
        rows.append({"repeat": repeat, "tree": tree,
                     "cold": _timed(run + ["--out", os.path.join(tmp, "cold")], env, cwd=tree),
                     "warm": _timed(run + ["--out", os.path.join(tmp, "warm")], env, cwd=tree)})
  return rows


def _tree_table(rows: list[dict], trees: list[str]) -> list[str]:
  lines = ["| repeat | tree | cold s | warm s | cold, ratio to the first tree | warm, ratio to the first tree |",
           "| ---: | --- | ---: | ---: | ---: | ---: |"]
  for row in rows:
    base = next(r for r in rows if r["repeat"] == row["repeat"] and r["tree"] == trees[0])
    lines.append(f"| {row['repeat'] + 1} | `{row['tree']}` | {row['cold']:.1f} | {row['warm']:.1f} | "
                 f"{base['cold'] / row['cold']:.2f}x | {base['warm'] / row['warm']:.2f}x |")
  for tree in trees:
    mine = [r for r in rows if r["tree"] == tree]
    lines.append(f"| median | `{tree}` | {statistics.median(r['cold'] for r in mine):.1f} | "
                 f"{statistics.median(r['warm'] for r in mine):.1f} | | |")
  return lines


def chunk_compiles(seeds: int, episodes: int, updates_per_chunk: int) -> tuple[float, list[dict]]:
  """(trace-and-lower seconds, one row per option set: compile seconds and same bits)."""
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  devices.cap_vector_isa()
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from nnrl.agents import make_episodic_ppo  # pylint: disable=g-import-not-at-top
  from nnrl.envs import WheeledCartPole  # pylint: disable=g-import-not-at-top
  from nnrl.methods import METHODS  # pylint: disable=g-import-not-at-top
  from nnrl.settings.presets import PRESETS  # pylint: disable=g-import-not-at-top

  jax.config.update("jax_enable_compilation_cache", False)  # every compile below is a real one
  preset = PRESETS["paper"]
  config = dataclasses.replace(preset.config, episodes=episodes, updates_per_chunk=updates_per_chunk)
  agent = make_episodic_ppo(config, WheeledCartPole(), METHODS["asga"])
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds))
  hparams = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), preset.hparams())
  state = jax.jit(jax.vmap(agent.init))(keys, hparams)
  start = time.perf_counter()
  jax.jit(jax.vmap(agent.run_chunk), compiler_options=devices.compiler_options()).lower(state)
  lower_s = time.perf_counter() - start
  variants = {"nnrl's options": {}, **CANDIDATES, "nnrl's options, again": {}}
  rows, reference = [], None
  for name, extra in variants.items():
    lowered = jax.jit(jax.vmap(agent.run_chunk), compiler_options=dict(devices.compiler_options(), **extra)
                      ).lower(state)
    start = time.perf_counter()
    program = lowered.compile()
    compile_s = time.perf_counter() - start
    out = [np.asarray(x) for x in jax.tree.leaves(jax.block_until_ready(program(state)))]
    reference = out if reference is None else reference
    same = all(np.array_equal(a, b, equal_nan=True) for a, b in zip(reference, out, strict=True))
    rows.append({"name": name, "options": extra, "compile_s": compile_s, "same_bits": same})
  return lower_s, rows


def run_once_compiles(seeds: int, capped: bool = True) -> list[dict]:
  """One row per run-once program: compile and run seconds at each level, and same bits."""
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  if capped:
    devices.cap_vector_isa()
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from nnrl import policy  # pylint: disable=g-import-not-at-top
  import tyro  # pylint: disable=g-import-not-at-top
  from nnrl.compile_options import run_once_compiler_options  # pylint: disable=g-import-not-at-top
  from nnrl.settings.config import TrainConfig  # pylint: disable=g-import-not-at-top
  from nnrl.training.output import resolve  # pylint: disable=g-import-not-at-top
  from nnrl.training.runner import Runner  # pylint: disable=g-import-not-at-top

  jax.config.update("jax_enable_compilation_cache", False)  # every compile below is a real one

  def measure(name, function, args):
    row = {"name": name}
    outputs = {}
    for level, options in (("default", {}), ("run once", run_once_compiler_options())):
      start = time.perf_counter()
      program = jax.jit(function, compiler_options=options).lower(*args).compile()
      row[f"{level} compile_s"] = time.perf_counter() - start
      start = time.perf_counter()
      outputs[level] = [np.asarray(x) for x in jax.tree.leaves(jax.block_until_ready(program(*args)))]
      row[f"{level} run_s"] = time.perf_counter() - start
    row["same_bits"] = all(np.array_equal(a, b, equal_nan=True)
                           for a, b in zip(outputs["default"], outputs["run once"], strict=True))
    return row

  rows, video = [], None
  for preset, methods in (("paper", ("asga", "csga-kaiming")), ("vectorised", ("asga", "csga-xavier")),
                          ("tuned", ("asga", "unconstrained")), ("dqn", ("dqn-asga", "dqn"))):
    # The initial states exactly as `python -m nnrl.train` builds them (its plan, its runner).
    out = os.path.join(tempfile.mkdtemp(prefix="nnrl-compile-time-"), "run")
    config = tyro.cli(TrainConfig, args=["--preset", preset, "--methods", *methods, "--seeds", str(seeds),
                                         "--cpu-devices", "1", "--out", out])
    runner = Runner(*resolve(config))
    for method, agent in runner.agents.items():
      rows.append(measure(f"initial states, {preset} {method}", jax.vmap(agent.init), runner.init_args))
      if video is None:
        state = jax.jit(jax.vmap(agent.init))(*runner.init_args)
        video = (runner.env, agent.network, jax.tree.map(lambda x: x[0], agent.acting_params(state)),
                 runner.plan.agent_config.episode_length)
  env, network, params, length = video
  rows.append(measure("a video's rollout (1 episode)",
                      lambda p, k: policy.rollout(env, network, p, k, 1, length, with_qpos=True),
                      (params, jax.random.PRNGKey(0))))
  # For comparison, a program that stays at the default level: the evaluation (100 episodes a run).
  many = jax.tree.map(lambda x: np.broadcast_to(x, (seeds,) + np.shape(x)), params)
  rows.append(measure("not run once: the evaluation, 100 episodes a run",
                      jax.vmap(lambda p, k: policy.evaluate(env, network, p, k, 100, length)),
                      (many, jax.vmap(jax.random.PRNGKey)(np.arange(seeds)))))
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--seeds", type=int, default=2)
  parser.add_argument("--episodes", type=int, default=40)
  parser.add_argument("--updates-per-chunk", type=int, default=20)
  parser.add_argument("--only", choices=["run-once"], help="only the programs a run executes once (part 3)")
  parser.add_argument("--uncapped", action="store_true",
                      help="part 3 compiles for the ISA in XLA_FLAGS, not nnrl's cap (needs --only run-once)")
  parser.add_argument("--no-append", action="store_true")
  parser.add_argument("--trees", nargs="+", help="nnrl checkouts, the baseline first: only their fixed costs (above)")
  parser.add_argument("--methods", nargs="+", default=["asga", "csga-kaiming", "csga-xavier", "unconstrained"],
                      help="with --trees: the run's methods")
  parser.add_argument("--explain", action="store_true", help="with --trees: with the explanations and videos")
  parser.add_argument("--repeats", type=int, default=2, help="with --trees")
  args = parser.parse_args()
  if args.trees:
    trees = [os.path.abspath(tree) for tree in args.trees]
    rows = tree_costs(trees, args.methods, args.explain, args.repeats, args.seeds, args.episodes,
                      args.updates_per_chunk)
    _common.publish("\n".join([
        f"### A study cell's fixed cost in each tree: {_common.machine()}", "",
        f"`python bench/compile_time.py --trees {' '.join(args.trees)} --methods {' '.join(args.methods)}"
        f"{' --explain' * args.explain} --repeats {args.repeats} --seeds {args.seeds} --episodes {args.episodes} "
        f"--updates-per-chunk {args.updates_per_chunk}`, load {_common.load_average()}: `python -m nnrl.train` "
        f"(the `paper` preset, {'with explanations and videos' if args.explain else 'no explanations or videos'}) "
        "cold, then warm, with a "
        "fresh compilation cache per tree; the trees' order reversed every other repeat.", "",
        *_tree_table(rows, trees)]), append=not args.no_append)
    return
  if args.uncapped and args.only != "run-once":
    parser.error("--uncapped needs --only run-once (the run's own commands always cap the ISA)")
  if args.only == "run-once":
    isa = f"the ISA of XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, uncapped" if args.uncapped else "nnrl's ISA cap"
    _common.publish("\n".join([f"### Programs a run executes once, compiled for {isa}: {_common.machine()}", "",
                                f"`python bench/compile_time.py --only run-once{' --uncapped' * args.uncapped}`, "
                                f"load {_common.load_average()}.", "",
                                *_run_once_table(run_once_compiles(args.seeds, capped=not args.uncapped), args.seeds)]),
                    append=not args.no_append)
    return
  sizes = (args.seeds, args.episodes, args.updates_per_chunk)
  costs = command_costs(*sizes)
  lower_s, rows = chunk_compiles(*sizes)
  lines = [
      f"### A short run's fixed cost, and XLA:CPU options on its compile: {_common.machine()}", "",
      f"`python bench/compile_time.py --seeds {args.seeds} --episodes {args.episodes} --updates-per-chunk "
      f"{args.updates_per_chunk}`, load {_common.load_average()}. `python -m nnrl.train --methods asga` "
      f"(the `paper` preset, no explanations or videos) with one fresh compilation cache: "
      f"{costs['cold']:.1f} s the first time, {costs['warm']:.1f} s the second, of which "
      f"{costs['imports']:.1f} s is the imports a run makes. One chunk's program, traced and lowered in "
      f"{lower_s:.1f} s, compiled (no cache) with each option added to nnrl's own:",
      "", "| options | added | compile s | chunk's outputs as nnrl's |", "| --- | --- | ---: | --- |"]
  for row in rows:
    added = ", ".join(f"`{k}={v}`" for k, v in row["options"].items()) or "none"
    lines.append(f"| {row['name']} | {added} | {row['compile_s']:.1f} | {'same' if row['same_bits'] else 'differ'} |")
  lines += ["", *_run_once_table(run_once_compiles(args.seeds), args.seeds)]
  _common.publish("\n".join(lines), append=not args.no_append)


def _run_once_table(once: list[dict], seeds: int) -> list[str]:
  lines = [f"The programs a run executes once, {seeds} runs, compiled at XLA's default level and with "
           "`nnrl.compile_options.run_once_compiler_options()`:", "",
           "| program | compile s, default | run s, default | compile s, run once | run s, run once | same bits |",
           "| --- | ---: | ---: | ---: | ---: | --- |"]
  for row in once:
    lines.append(f"| {row['name']} | {row['default compile_s']:.2f} | {row['default run_s']:.3f} | "
                 f"{row['run once compile_s']:.2f} | {row['run once run_s']:.3f} | {'yes' if row['same_bits'] else 'no'} |")
  return lines


if __name__ == "__main__":
  main()
