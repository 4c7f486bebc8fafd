"""Does a run's arithmetic depend on the runs beside it? And what does the fix cost?

For each agent (the paper's Algorithm 1, the vectorised PPO, the DQN), trains one short chunk
of runs 0 and 1 inside vmapped batches of several sizes and counts the elements of their
parameters that differ from the same runs in the smallest batch; then times one Algorithm 1
chunk at 1, 5 and 32 runs. Each in a child process of its own, once with nnrl's vector-ISA cap
in ``XLA_FLAGS`` (``nnrl.training.devices.cap_vector_isa``, what nnrl's command lines do) and
once with ``--xla_cpu_max_isa`` set to each of ``--isas`` (default: none, XLA's choice for
this CPU; ``AVX2`` shows an AVX-512 CPU taking the AVX2 code path). The cap is a process
setting: XLA:CPU reads it when its backend starts, and ignores it as a per-program option.

  python bench/batch_invariance.py            # prints, and appends to bench/RESULTS.md
  python bench/batch_invariance.py --quick    # fewer batch sizes, no timing
"""

import dataclasses
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import _common
from nnrl.agents import HParams, make_dqn, make_episodic_ppo, make_vectorised_ppo
from nnrl.envs import WheeledCartPole
from nnrl.methods import METHODS
from nnrl.training import devices
from nnrl.settings.presets import PRESETS

# An agent config's values are a preset's.
PAPER, VECTORISED, DQN = (PRESETS["paper"].config, PRESETS["vectorised"].config, PRESETS["dqn"].config)


def agents(env):
  return {
      "episodic-ppo (paper)": make_episodic_ppo(
          dataclasses.replace(PAPER, episode_length=60, episodes=200, updates_per_chunk=4), env, METHODS["asga"]),
      "vectorised-ppo (adam)": make_vectorised_ppo(
          dataclasses.replace(VECTORISED, num_envs=8, rollout_length=32, minibatch_size=128, update_epochs=2,
                              episodes=1000, updates_per_chunk=2, actor_optimizer="adam", critic_optimizer="adam"),
          env, METHODS["asga"]),
      "dqn": make_dqn(dataclasses.replace(DQN, num_envs=4, buffer_size=512, learning_starts=64, minibatch_size=32,
                                          episodes=100, updates_per_chunk=40, episode_length=60), env, METHODS["dqn-asga"]),
  }


def _state(agent, num_runs):
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(num_runs))
  hparams = HParams(jnp.full((num_runs,), 0.1 if agent.config.family == "ppo" else 3e-4), jnp.full((num_runs,), 0.003),
                    jnp.full((num_runs,), 100.0))
  return jax.jit(jax.vmap(agent.init))(keys, hparams)


def first_two(agent, num_runs, options):
  state, _ = jax.jit(jax.vmap(agent.run_chunk), compiler_options=options)(_state(agent, num_runs))
  return [np.asarray(x)[:2] for x in jax.tree.leaves(agent.saved_params(state))]


def differing(agent, sizes, options) -> dict[int, int]:
  reference = first_two(agent, sizes[0], options)
  return {n: sum(int((a != b).sum()) for a, b in zip(reference, first_two(agent, n, options))) for n in sizes[1:]}


def chunk_seconds(agent, num_runs, options, repeats=3) -> float:
  chunk = jax.jit(jax.vmap(agent.run_chunk), compiler_options=options).lower(_state(agent, num_runs)).compile()
  state, _ = chunk(_state(agent, num_runs))
  jax.block_until_ready(state)
  start = time.perf_counter()
  for _ in range(repeats):
    state, _ = chunk(state)
  jax.block_until_ready(state)
  return (time.perf_counter() - start) / repeats


def child(sizes, timing: bool) -> dict:
  """The measurements of this process (its XLA_FLAGS as it started)."""
  env = WheeledCartPole()
  options = devices.compiler_options()
  result = {"differing": {name: differing(agent, sizes, options) for name, agent in agents(env).items()}}
  if timing:
    paper = make_episodic_ppo(dataclasses.replace(PAPER, updates_per_chunk=20, episodes=1000), env, METHODS["asga"])
    result["seconds"] = {n: chunk_seconds(paper, n, options) for n in (1, 5, 32)}
  return result


def run_child(flags: str, args) -> dict:
  command = [sys.executable, __file__, "--child", *(["--quick"] if args.quick else [])]
  done = subprocess.run(command, env={**os.environ, "XLA_FLAGS": flags}, capture_output=True, text=True, check=True)
  return json.loads(done.stdout.strip().splitlines()[-1])


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--quick", action="store_true", help="batch sizes 2, 3, 5, 32 and no timing")
  parser.add_argument("--isas", nargs="*", default=[""], help="uncapped settings to compare ('' = XLA's own choice)")
  parser.add_argument("--no-append", action="store_true", help="print only, do not append to bench/RESULTS.md")
  parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
  args = parser.parse_args()
  sizes = [2, 3, 5, 32] if args.quick else [2, 3, 4, 5, 7, 8, 16, 17, 32]
  if args.child:
    print(json.dumps(child(sizes, not args.quick)))
    return
  user = os.environ.get("XLA_FLAGS", "")
  settings = {f"nnrl's cap ({devices.MAX_ISA})": devices.capped_xla_flags(user)}
  for isa in args.isas:
    settings[f"max ISA {isa}" if isa else "XLA's choice"] = (user + (f" --xla_cpu_max_isa={isa}" if isa else "")).strip()
  results = {label: run_child(flags, args) for label, flags in settings.items()}
  lines = [f"### Batch invariance: {_common.machine()}", "",
           f"`python bench/batch_invariance.py{' --quick' if args.quick else ''}`, load {_common.load_average()}. "
           f"Elements of runs 0 and 1's parameters after one chunk that differ from the same runs in a batch "
           f"of {sizes[0]}:", "",
           "| agent | XLA_FLAGS | " + " | ".join(f"{n} runs" for n in sizes[1:]) + " |",
           "| --- | --- | " + " | ".join("---:" for _ in sizes[1:]) + " |"]
  for name in results[next(iter(results))]["differing"]:
    for label, result in results.items():
      counts = result["differing"][name]
      lines.append(f"| {name} | {label}: `{settings[label]}` | " + " | ".join(str(counts[str(n)]) for n in sizes[1:])
                   + " |")
  if not args.quick:
    labels = list(results)
    lines += ["", "One Algorithm 1 chunk (20 episodes of the `paper` preset, asga), seconds:", "",
              "| runs | " + " | ".join(labels) + " | ratio |", "| ---: |" + " ---: |" * (len(labels) + 1)]
    for n in ("1", "5", "32"):
      times = [results[label]["seconds"][n] for label in labels]
      lines.append(f"| {n} | " + " | ".join(f"{t:.3f}" for t in times) + f" | {times[0] / times[-1]:.2f} |")
  _common.publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
