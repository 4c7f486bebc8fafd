"""Cost of a vmapped multi-seed run: how the wall time grows with the number of seeds.

``nnrl.train`` trains all seeds of a method as one ``jax.jit(jax.vmap(agent.run_chunk))``
program. Two measurements:

**The paper protocol** (``--preset paper``, the default): the whole run as a user starts it,
``python -m nnrl.train --methods asga --seeds N --no-explain`` for N = 5 and 32 (10^4
episodes each, evaluation included), back to back in one invocation. An episode's cost
depends on its length, which changes as the policy learns, so only whole runs compare
honestly. Target: 32 seeds cost at most 4x the wall time of 5 seeds.

**Chunks of a vectorised preset** (``--preset vectorised`` or ``tuned``): the preset's
agent config (vectorised: 64 envs x 32 steps per update, minibatches of 8, 5 epochs, SGD
actor lr 0.1 / critic lr 0.003) and the ``asga`` method, run for a fixed number of chunks
(``updates_per_chunk`` updates each) instead of the preset's 10^4 episodes:

* compile s: ``jit(vmap(run_chunk)).lower(state).compile()`` (state donated, as the runner does);
* wall s: the timed chunks after one untimed warm-up chunk (``block_until_ready``);
* env steps/s: seeds x chunks x updates x 2048 env steps / wall;
* per seed s: wall / seeds, and the ratio of wall to the 1-seed wall (target: 20 seeds
  cost at most 8x one seed);
* peak RSS: ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` of a fresh subprocess per seed
  count (so each count's peak is its own, compile included), also read after the imports
  (jax, MuJoCo, Brax: the floor) and after compiling.

Every seed count runs in its own subprocess, back to back in one invocation (optionally
several rounds, alternating order, taking each count's fastest round) so that the counts are
compared under the same background load. Prints a markdown table and appends it, with the
machine description, to bench/RESULTS.md.

Usage:
  python bench/seed_scaling.py                       # the paper protocol, 5 and 32 seeds
  python bench/seed_scaling.py --preset vectorised   # chunks: seeds 1 2 5 10 20, 1 warm-up + 2 timed chunks
  python bench/seed_scaling.py --preset vectorised --quick   # 1 warm-up + 1 timed chunk of 2 updates
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

from _common import publish, load_average, machine, peak_rss_mib  # bench/ is on sys.path


def worker(args) -> None:
  """Runs one seed count and prints a JSON line of its measurements."""
  # Imported here so that the parent process stays light (its RSS is not measured).
  import jax  # pylint: disable=g-import-not-at-top
  # As nnrl.train does: one CPU device per core (or --cpu-devices), the seeds sharded over them.
  jax.config.update("jax_num_cpu_devices", args.cpu_devices or len(os.sched_getaffinity(0)))
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from nnrl.agents import make_agent  # pylint: disable=g-import-not-at-top
  from nnrl.envs import WheeledCartPole  # pylint: disable=g-import-not-at-top
  from nnrl.methods import METHODS  # pylint: disable=g-import-not-at-top
  from nnrl.settings.presets import PRESETS  # pylint: disable=g-import-not-at-top

  preset = PRESETS[args.preset]
  config = dataclasses.replace(preset.config, updates_per_chunk=args.updates_per_chunk)
  seeds = args.worker
  rss_start = peak_rss_mib()
  start = time.perf_counter()
  env = WheeledCartPole()
  trainer = make_agent(config, env, METHODS[args.method])
  keys = jax.numpy.stack([jax.random.PRNGKey(seed) for seed in range(seeds)])
  hparams = jax.tree.map(lambda x: jax.numpy.broadcast_to(x, (seeds,)), preset.hparams())
  state = jax.jit(jax.vmap(trainer.init))(keys, hparams)
  layout = devices.run_layout(seeds)
  state = jax.block_until_ready(layout.place(state))
  chunk = jax.jit(layout.vmap(trainer.run_chunk), donate_argnums=0, compiler_options=devices.compiler_options(),
                  **layout.jit_shardings).lower(state).compile()
  compile_s = time.perf_counter() - start
  rss_compiled = peak_rss_mib()

  tick = time.perf_counter()
  state, metrics = jax.block_until_ready(chunk(state))  # warm-up: first-call allocations
  warmup_s = time.perf_counter() - tick
  chunk_s = []
  for _ in range(args.chunks):
    tick = time.perf_counter()
    state, metrics = jax.block_until_ready(chunk(state))
    chunk_s.append(time.perf_counter() - tick)
  applied = np.asarray(metrics.applied)
  print(json.dumps({
      "seeds": seeds, "devices": layout.num_devices, "padded": layout.padded_runs,
      "compile_s": compile_s, "warmup_s": warmup_s, "chunk_s": chunk_s,
      "env_steps": seeds * args.chunks * config.updates_per_chunk * config.batch_size,
      "rss_start_mib": rss_start, "rss_compiled_mib": rss_compiled, "rss_peak_mib": peak_rss_mib(),
      "last_chunk_applied_fraction": float(applied.mean()),
  }), flush=True)


def run_count(args, seeds: int) -> dict:
  command = [sys.executable, os.path.abspath(__file__), "--worker", str(seeds), "--chunks", str(args.chunks),
             "--updates-per-chunk", str(args.updates_per_chunk), "--method", args.method,
             "--preset", args.preset, "--cpu-devices", str(args.cpu_devices)]
  done = subprocess.run(command, capture_output=True, text=True, check=False)
  if done.returncode:
    raise RuntimeError(f"{seeds} seeds failed:\n{done.stderr[-3000:]}")
  result = json.loads(done.stdout.strip().splitlines()[-1])
  print(f"{seeds:>3} seeds: compile {result['compile_s']:.1f} s, chunks "
        + ", ".join(f"{s:.2f}" for s in result["chunk_s"]) + f" s, peak RSS {result['rss_peak_mib']:.0f} MiB",
        flush=True)
  return result


def paper_scaling(args) -> None:
  """The paper protocol: whole ``nnrl.train`` runs of each seed count (module docstring)."""
  import tempfile
  load_before = load_average()
  rows, walls = [], {}
  with tempfile.TemporaryDirectory() as tmp:
    for seeds in args.seeds:
      out = os.path.join(tmp, f"seeds{seeds}")
      command = [sys.executable, "-m", "nnrl.train", "--methods", args.method, "--seeds", str(seeds),
                 "--no-explain", "--no-progress", "--out", out]
      if args.cpu_devices:
        command += ["--cpu-devices", str(args.cpu_devices)]
      start = time.perf_counter()
      done = subprocess.run(command, capture_output=True, text=True, check=False)
      wall = time.perf_counter() - start
      if done.returncode:
        raise RuntimeError(f"{seeds} seeds failed:\n{done.stderr[-3000:]}")
      with open(os.path.join(out, "results", f"{args.method}.json")) as f:
        results = json.load(f)
      walls[seeds] = wall
      print(f"{seeds:>3} seeds: {wall:.1f} s wall, compile {results['compile_s']:.1f} s, train {results['train_s']:.1f} s",
            flush=True)
      rows.append((seeds, wall, results))
  base = min(walls)
  command = "python bench/seed_scaling.py --seeds " + " ".join(map(str, args.seeds))
  lines = [f"### Seed scaling, paper protocol (whole runs): {machine()}", "",
           f"Command: `{command}`. Load average (1 min) before / after: {load_before} / {load_average()}.", "",
           f"Each row: `python -m nnrl.train --methods {args.method} --seeds N --no-explain` (Algorithm 1, 10^4 "
           "episodes per seed, 100 evaluation episodes per seed), timed from start to exit.", "",
           "| seeds | wall s | compile s | train s | env steps/s | mean training score | wall vs "
           f"{base} seeds | per-seed cost vs {base} seeds |", "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
  for seeds, wall, r in rows:
    scores = [x for x in r["training"] if x is not None]
    lines.append(f"| {seeds} | {wall:.1f} | {r['compile_s']:.1f} | {r['train_s']:.1f} | {r['steps_per_s']:,.0f} | "
                 f"{sum(scores) / len(scores):.1f} | {wall / walls[base]:.2f} | "
                 f"{(wall / walls[base]) / (seeds / base):.2f} |")
  if 5 in walls and 32 in walls:
    ratio = walls[32] / walls[5]
    lines += ["", f"Target (32 seeds cost at most 4x the wall time of 5 seeds): {ratio:.2f}x, "
              f"{'met' if ratio <= 4 else 'NOT met'}."]
  publish("\n".join(lines), append=not args.no_append)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog="\n".join(__doc__.splitlines()[2:]))
  parser.add_argument("--quick", action="store_true", help="1 timed chunk of 2 updates per count (< 3 min)")
  parser.add_argument("--seeds", type=int, nargs="+", default=None,
                      help="seed counts (default: 5 32 for the paper preset, 1 2 5 10 20 for chunks)")
  parser.add_argument("--chunks", type=int, default=2, help="timed chunks per count (after a warm-up chunk)")
  parser.add_argument("--updates-per-chunk", type=int, default=10, help="PPO updates per chunk")
  parser.add_argument("--rounds", type=int, default=1,
                      help="passes over the seed counts (alternating order); each count keeps its fastest")
  parser.add_argument("--method", default="asga", help="nnrl method (see nnrl.methods.METHODS)")
  parser.add_argument("--preset", default="paper",
                      help="paper: whole runs of the paper protocol; vectorised or tuned: chunks of that preset")
  parser.add_argument("--cpu-devices", type=int, default=0,
                      help="JAX CPU devices the seeds are sharded over, as nnrl.train (0: one per core)")
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  parser.add_argument("--worker", type=int, default=0, help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.quick:
    args.chunks, args.updates_per_chunk = 1, 2
  if args.worker:
    worker(args)
    return
  if args.preset == "paper":
    args.seeds = args.seeds or [5, 32]
    paper_scaling(args)
    return
  args.seeds = args.seeds or [1, 2, 5, 10, 20]

  load_before = load_average()
  best: dict[int, dict] = {}
  for round_index in range(args.rounds):
    order = args.seeds if round_index % 2 == 0 else list(reversed(args.seeds))
    for seeds in order:
      result = run_count(args, seeds)
      if seeds not in best or sum(result["chunk_s"]) < sum(best[seeds]["chunk_s"]):
        best[seeds] = result

  from nnrl.settings.presets import PRESETS  # pylint: disable=g-import-not-at-top
  config = PRESETS[args.preset].config
  base_seeds = min(best)
  base_wall = sum(best[base_seeds]["chunk_s"])
  command = f"python bench/seed_scaling.py --preset {args.preset}" + (" --quick" if args.quick else "") + (
      f" --rounds {args.rounds}" if args.rounds != 1 else "") + (
      f" --cpu-devices {args.cpu_devices}" if args.cpu_devices else "")
  lines = [
      f"### Seed scaling ({'quick' if args.quick else 'full'}): {machine()}", "",
      f"Command: `{command}`. Load average (1 min) before / after: {load_before} / {load_average()}.", "",
      f"Method {args.method}, preset {args.preset}'s agent config ({config.num_envs} envs x {config.rollout_length} "
      f"steps per update, minibatches of {config.minibatch_size}, {config.update_epochs} epochs, "
      f"{config.actor_optimizer}/{config.critic_optimizer}), {args.updates_per_chunk} updates per chunk; "
      f"wall = {args.chunks} timed chunk(s) after a warm-up chunk; one subprocess per seed count"
      + (f", fastest of {args.rounds} rounds" if args.rounds > 1 else "") + ".", "",
      "| seeds | devices (padded runs) | compile s | wall s | env steps/s | per seed s | wall vs 1 seed | per-seed cost vs 1 seed "
      "| peak RSS MiB | RSS after compile MiB | RSS after imports MiB |",
      "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
  for seeds in sorted(best):
    r = best[seeds]
    wall = sum(r["chunk_s"])
    ratio = wall / base_wall
    lines.append(f"| {seeds} | {r['devices']} ({r['padded']}) | {r['compile_s']:.1f} | {wall:.2f} | {r['env_steps'] / wall:,.0f} | "
                 f"{wall / seeds:.3f} | {ratio:.2f} | {ratio / (seeds / base_seeds):.2f} | "
                 f"{r['rss_peak_mib']:,.0f} | {r['rss_compiled_mib']:,.0f} | {r['rss_start_mib']:,.0f} |")
  if base_seeds == 1 and max(best) >= 20:
    verdict = "met" if sum(best[max(best)]["chunk_s"]) / base_wall <= 8 else "NOT met"
    lines += ["", f"Target ({max(best)} seeds cost at most 8x the wall time of 1 seed): {verdict}."]
  publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
