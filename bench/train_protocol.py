"""The trainer's targets, measured: the default command, the tuned preset, and throughput.

1. The default command, ``python -m nnrl.train`` (asga, csga-kaiming, csga-xavier x 5 seeds,
   the ``paper`` preset: Algorithm 1, 10^4 episodes per seed), timed end to end as a user runs
   it (compile, evaluation, explanations and videos included). Target: 5 minutes on this
   2-core CPU, at most one compile of the training program per method (counted from JAX's
   compile log, ``JAX_LOG_COMPILES=1``). The wall time of each phase comes from the run's
   results and from the time stamps of its outputs.
2. ``python -m nnrl.train --preset tuned`` on all four methods: per-seed training score (mean
   of the last 100 training episodes) and evaluation (100 greedy episodes from random
   starts), and the smallest actor parameter. Target for asga: every seed >= 180 training
   and >= 190 evaluation, every actor parameter >= 0.
3. ``python -m nnrl.train --preset dqn`` on the four DQN methods x 5 seeds, end to end as the
   default command. Targets (issue 12): within 5 minutes; every dqn-asga seed evaluates at
   >= 190 (100 greedy episodes).
4. Training throughput of the vectorised presets (env steps/s while training, from each
   run's results) against the env alone at the same batch (the same number of seeds x envs,
   ``wrap_for_training``, random actions, jitted ``lax.scan``, sharded over the same CPU
   devices as the trainer), measured in this same process right after.

Prints a markdown table and appends it, with the machine description, to bench/RESULTS.md.

The videos' share of the wall time (issue 13: at most 20%) is read from the outputs' time
stamps: from the last explanation file to the last video.

Usage:
  python bench/train_protocol.py                   # everything (about 15 minutes on 2 cores)
  python bench/train_protocol.py --parts paper dqn # the default command and the DQN preset
  python bench/train_protocol.py --quick           # 1000 episodes, one method each: a smoke test
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

import jax

# As nnrl.train does by default: one CPU device per core, the runs sharded over them.
jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _common import load_average, machine, publish  # noqa: E402  (bench/ is on sys.path)

from nnrl.training import devices  # noqa: E402
from nnrl.envs import WheeledCartPole, wrap_for_training  # noqa: E402
from nnrl.settings.presets import PRESETS  # noqa: E402

ALL_METHODS = ("asga", "csga-kaiming", "csga-xavier", "unconstrained")
DQN_METHODS = ("dqn-asga", "dqn-csga-kaiming", "dqn-csga-xavier", "dqn")


def run_command(args: list[str]) -> tuple[float, dict, int]:
  """Runs ``python -m nnrl.train ARGS``; returns (wall s, {method: results}, training compiles)."""
  env = dict(os.environ, JAX_LOG_COMPILES="1")
  start = time.perf_counter()
  done = subprocess.run([sys.executable, "-m", "nnrl.train", *args, "--no-progress"], env=env,
                        capture_output=True, text=True)
  wall = time.perf_counter() - start
  if done.returncode:
    raise RuntimeError(f"nnrl.train {' '.join(args)} failed:\n{done.stderr[-3000:]}")
  # "Compiling jit(...)" is logged when a program is lowered; the XLA compile is the line after.
  # (A method whose program an earlier method compiled is lowered, not compiled: nnrl.training.runner.)
  compiles = len(re.findall(r"Finished XLA compilation of jit\(run_chunk\)", done.stderr))
  out = args[args.index("--out") + 1]
  results = {}
  for name in sorted(os.listdir(os.path.join(out, "results"))):
    with open(os.path.join(out, "results", name)) as f:
      results[name.removesuffix(".json")] = json.load(f)
  return wall, results, compiles


def env_only_steps_per_second(num_runs: int, num_envs: int, steps: int = 256) -> float:
  """Control steps/s of the training env alone, vmapped over runs like the trainer."""
  env = wrap_for_training(WheeledCartPole(), 195)

  def rollout(key):
    state = env.reset(jax.random.split(key, num_envs))

    def step(state, key):
      action = jax.random.bernoulli(key, 0.5, (num_envs,)).astype(jnp.int32)
      state = env.step(state, action)
      return state, state.obs.sum() + state.done.sum()  # used, so nothing is optimised away

    _, checksum = jax.lax.scan(step, state, jax.random.split(key, steps))
    return checksum.sum()

  # The same layout as the trainer's: runs padded to the devices and sharded.
  layout = devices.run_layout(num_runs)
  keys = layout.place(jnp.stack([jax.random.PRNGKey(i) for i in range(num_runs)]))
  compiled = jax.jit(layout.vmap(rollout), compiler_options=devices.compiler_options(),
                     **layout.jit_shardings).lower(keys).compile()
  compiled(keys).block_until_ready()
  start = time.perf_counter()
  compiled(keys + 1).block_until_ready()
  return num_runs * num_envs * steps / (time.perf_counter() - start)  # real runs only, as the trainer


def _phases(out: str, results: dict, wall: float) -> str:
  """Seconds of compile / train per method, and of the finishing phase (from file times)."""
  parts = [f"{m}: compile {r['compile_s']:.1f} s + train {r['train_s']:.1f} s" for m, r in results.items()]
  def last_of(folder):
    times = [os.path.getmtime(os.path.join(d, f)) for d, _, files in os.walk(os.path.join(out, folder)) for f in files]
    return max(times, default=float("nan"))
  finished = max(os.path.getmtime(os.path.join(out, "results", f"{m}.json")) for m in results)
  last = max(os.path.getmtime(os.path.join(d, f)) for d, _, files in os.walk(out) for f in files)
  videos = last_of("videos") - last_of("explain")
  return ("; ".join(parts) + f"; after the last method (report, explanations, videos): {last - finished:.0f} s, "
          f"of which the videos {videos:.0f} s = {100 * videos / wall:.0f}% of the wall time (target <= 20%)")


def _command_line(args: list[str]) -> str:
  return " ".join(["python -m nnrl.train", *args])


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--quick", action="store_true", help="1000 episodes, one method each")
  parser.add_argument("--seeds", type=int, default=5)
  parser.add_argument("--parts", nargs="+", choices=("paper", "tuned", "dqn"), default=("paper", "tuned", "dqn"))
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  args = parser.parse_args()
  extra = ["--episodes", "1000"] if args.quick else []
  lines = [f"## bench/train_protocol.py{' --quick' if args.quick else ''} (parts: {' '.join(args.parts)})", "",
           f"{machine()}; load average at start {load_average()}.", ""]
  runs = {}  # preset -> results
  with tempfile.TemporaryDirectory() as tmp:
    if "paper" in args.parts:
      out = os.path.join(tmp, "paper")
      paper_args = ["--seeds", str(args.seeds), *extra] + (["--methods", "asga"] if args.quick else [])
      wall, runs["paper"], compiles = run_command(["--out", out, *paper_args])
      lines += [f"Default command (`{_command_line(paper_args)}`): **{wall:.0f} s** wall, target <= 300 s; "
                f"{compiles} compile(s) of the training program for {len(runs['paper'])} method(s) (target: one "
                f"each). {_phases(out, runs['paper'], wall)}.", ""]
    if "dqn" in args.parts:
      out = os.path.join(tmp, "dqn")
      dqn_args = ["--preset", "dqn", "--methods", *(DQN_METHODS[:1] if args.quick else DQN_METHODS), "--seeds",
                  str(args.seeds), *extra]
      wall, runs["dqn"], compiles = run_command(["--out", out, *dqn_args])
      lines += [f"DQN preset (`{_command_line(dqn_args)}`): **{wall:.0f} s** wall, target <= 300 s; {compiles} "
                f"compile(s) of the training program for {len(runs['dqn'])} method(s). "
                f"{_phases(out, runs['dqn'], wall)}.", ""]
    if "tuned" in args.parts:
      tuned_args = ["--preset", "tuned", "--methods", *(("asga",) if args.quick else ALL_METHODS), "--seeds",
                    str(args.seeds), "--no-explain", "--no-render", *extra]
      wall, runs["tuned"], _ = run_command(["--out", os.path.join(tmp, "tuned"), *tuned_args])
      lines += [f"Tuned preset (`{_command_line(tuned_args)}`): {wall:.0f} s wall.", ""]
  lines += ["| preset | method | training per seed | evaluation per seed | min param of the acting network | "
            "train s | env steps/s |", "| --- | --- | --- | --- | --- | ---: | ---: |"]
  show = lambda values: " ".join("failed" if x is None else f"{x:.1f}" for x in values)
  for preset, results in runs.items():
    for method, r in results.items():
      lines.append(f"| {preset} | {method} | {show(r['training'])} | {show(r['evaluation'])} | "
                   f"{r['min_actor_param']:.3g} | {r['train_s']:.1f} | {r['steps_per_s']:,.0f} |")
  scores = lambda values: [x if x is not None else float("-inf") for x in values]
  lines.append("")
  if "tuned" in runs:
    asga = runs["tuned"]["asga"]
    met = (min(scores(asga["training"])) >= 180 and min(scores(asga["evaluation"])) >= 190
           and asga["min_actor_param"] >= 0)
    lines += [f"asga with the tuned preset: min training {min(scores(asga['training'])):.1f} (target 180), "
              f"min evaluation {min(scores(asga['evaluation'])):.1f} (target 190), min actor param "
              f"{asga['min_actor_param']:.3g}: target {'met' if met else 'NOT met'}.", ""]
  if "dqn" in runs:
    dqn_asga = runs["dqn"]["dqn-asga"]
    lowest = min(scores(dqn_asga["evaluation"]))
    met = lowest >= 190 and dqn_asga["min_actor_param"] >= 0
    lines += [f"dqn-asga: min evaluation over seeds {lowest:.1f} (target: every seed >= 190), min Q-network "
              f"param {dqn_asga['min_actor_param']:.3g}: target {'met' if met else 'NOT met'} (seeds "
              f"0-{args.seeds - 1}; the preset was chosen on seeds 0-4, see the README for 32 seeds).", ""]
  if "tuned" in runs:
    lines += ["| preset | batch (runs x envs) | training env steps/s | env alone steps/s | ratio |",
              "| --- | --- | ---: | ---: | ---: |"]
    num_envs = PRESETS["tuned"].config.num_envs
    alone = env_only_steps_per_second(args.seeds, num_envs)
    training = np.mean([r["steps_per_s"] for r in runs["tuned"].values()])
    lines.append(f"| tuned | {args.seeds} x {num_envs} | {training:,.0f} | {alone:,.0f} | {training / alone:.2f} |")
  publish("\n".join(lines) + "\n", append=not args.no_append)


if __name__ == "__main__":
  main()
