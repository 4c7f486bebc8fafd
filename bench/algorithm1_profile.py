"""Algorithm 1's speed, before and after a change: env steps/s and ops per loop body, per cell.

``python bench/algorithm1_profile.py [--trees OLD NEW] [--seeds 32] [--episodes 200] [--repeats 3] [--method asga]
[--trained RUN_DIR] [--no-append]``

For the ``base`` cell (the ``paper`` preset) and the ``authors-guess`` cell of
studies/readings.toml (Monte-Carlo advantage, the whole episode as one minibatch, rest starts,
zero actor biases), one method (``--method``, asga) and ``--seeds`` runs on one device: compiles
one chunk of ``--episodes`` episodes from each run's initial state, runs it twice, and reports

* env steps/s of the second call (the first warms the caches);
* the instructions of the rollout's and the minibatch step's while bodies in the compiled
  HLO (the two loops whose fixed cost per op bounds Algorithm 1 on a CPU), and their copies;
* the mean episode length of the chunk;
* the time split: the same chunk with the update left out (``learn`` returns its input) gives
  the cost of an executed env step; the rest of the chunk, over its executed minibatch steps,
  the cost of one minibatch step (with its share of the advantages and the bookkeeping);
* the work the vmapped loops waste: a device's rollout runs until its longest episode ends,
  and its update until its longest episode's minibatch steps are done, so useful / executed
  = the runs' own steps over (the longest run's steps x the runs), per episode, summed;
* the arithmetic of a minibatch step (multiply-adds of both networks' forward and backward
  passes, 3x the forward's, for every run) and the rate it achieves;
* the latency floor: one iteration of an empty vmapped ``lax.while_loop`` over the same runs.

A chunk from the initial state measures a young policy's short episodes. ``--trained RUN_DIR``
starts it from the actors and critics that run trained instead (``RUN_DIR/params/<method>.msgpack``,
its first ``--seeds`` runs): the late phase of a run, whose episodes are as long as it learned
to balance. Give a run of the same cell.

Each tree (a checkout of nnrl: by default this one and, with ``--trees``, others such as a
``git worktree`` of an earlier commit) runs in a child process of its own, its nnrl first on
``sys.path``, with that tree's own process set-up (its vector-ISA cap, if it has one), so
the ratio is of the code as a user would run each. Children run one after another, never
two at once (2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
CELLS = {
    "base": {},
    "authors-guess": {"advantage": "mc", "minibatch_size": 195, "reset_noise": 0.0, "actor_bias_init": 0.0},
}


def child(cell: str, seeds: int, episodes: int, repeats: int = 1, method: str = "asga",
          trained: str | None = None) -> dict:
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  if hasattr(devices, "cap_vector_isa"):
    devices.cap_vector_isa()
  import dataclasses  # pylint: disable=g-import-not-at-top
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from nnrl.agents import make_episodic_ppo  # pylint: disable=g-import-not-at-top
  from nnrl.envs import WheeledCartPole  # pylint: disable=g-import-not-at-top
  from nnrl.methods import METHODS  # pylint: disable=g-import-not-at-top
  from nnrl.settings.presets import PRESETS  # pylint: disable=g-import-not-at-top
  settings = dict(CELLS[cell])
  reset_noise = settings.pop("reset_noise", None)
  preset = PRESETS["paper"]
  config = dataclasses.replace(preset.config, **settings, episodes=10_000, updates_per_chunk=episodes)
  env = WheeledCartPole(**({} if reset_noise is None else {"reset_noise": reset_noise}))
  agent = make_episodic_ppo(config, env, METHODS[method])
  layout = devices.run_layout(seeds, jax.devices()[:1])
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds))
  hparams = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), preset.hparams())
  state = jax.jit(jax.vmap(agent.init))(keys, hparams)
  if trained:
    import flax.serialization  # pylint: disable=g-import-not-at-top
    with open(os.path.join(trained, "params", f"{method}.msgpack"), "rb") as f:
      params = flax.serialization.msgpack_restore(f.read())
    first_runs = lambda tree: jax.tree.map(lambda x: jnp.asarray(x[:seeds], jnp.float32), tree)
    state = state.replace(actor_params=first_runs(params["actor"]), critic_params=first_runs(params["critic"]))
  state = layout.place(state)
  compiled = jax.jit(layout.vmap(agent.run_chunk), compiler_options=devices.compiler_options()).lower(state).compile()
  hlo = compiled.as_text()
  first, _ = jax.block_until_ready(compiled(state))

  def timed(program, start_state):  # the fastest of `repeats` calls from the same state: the least disturbed
    best = float("inf")
    for _ in range(repeats):
      start = time.perf_counter()
      out, _ = jax.block_until_ready(program(start_state))
      best = min(best, time.perf_counter() - start)
    return out, best

  second, seconds = timed(compiled, first)
  steps = int(jnp.sum(second.env_steps - first.env_steps))
  lengths = np.asarray(second.episode_log)[:seeds, episodes:2 * episodes, 1]  # the second call's episodes
  minibatch_steps = config.update_epochs * np.ceil(lengths / config.minibatch_size)
  executed_env_steps, executed_minibatch_steps = lengths.max(axis=0).sum(), minibatch_steps.max(axis=0).sum()

  class Rollouts(type(agent)):  # the same chunk with the update left out
    def learn(self, state, episode, key):
      del episode, key
      return [state.actor_params, state.critic_params, state.actor_opt_state, state.critic_opt_state], \
          (jnp.float32(0),) * 4

  rollouts = Rollouts(*(getattr(agent, f.name) for f in dataclasses.fields(agent)))
  rollout_chunk = jax.jit(layout.vmap(rollouts.run_chunk), compiler_options=devices.compiler_options()).lower(
      first).compile()
  jax.block_until_ready(rollout_chunk(first))
  rolled, rollout_seconds = timed(rollout_chunk, first)
  rolled_lengths = np.asarray(rolled.episode_log)[:seeds, episodes:2 * episodes, 1]
  env_step_s = rollout_seconds / rolled_lengths.max(axis=0).sum()
  minibatch_step_s = (seconds - env_step_s * executed_env_steps) / executed_minibatch_steps
  sizes = (env.observation_size, 10, 10)
  macs = sum(a * b for a, b in zip(sizes, sizes[1:] + (2,))) + sum(a * b for a, b in zip(sizes, sizes[1:] + (1,)))
  if config.advantage == "mc":
    macs += sum(a * b for a, b in zip(sizes, sizes[1:] + (1,))) / 3  # the critic's forward for G_t - V(s_t)
  flops = 2 * 3 * macs * config.minibatch_size * seeds

  def empty_loop(x):
    return jax.lax.while_loop(lambda c: c[0] < 1000, lambda c: (c[0] + 1, c[1] * 1.0000001), (jnp.int32(0), x))

  floor = jax.jit(jax.vmap(empty_loop)).lower(jnp.ones((seeds, 4))).compile()
  jax.block_until_ready(floor(jnp.ones((seeds, 4))))
  start = time.perf_counter()
  jax.block_until_ready(floor(jnp.ones((seeds, 4))))
  floor_s = (time.perf_counter() - start) / 1000
  result = {"steps_per_s": steps / seconds, "seconds": seconds, "mean_length": steps / (seeds * episodes),
          "env_step_us": env_step_s * 1e6, "minibatch_step_us": minibatch_step_s * 1e6,
          "rollout_share": env_step_s * executed_env_steps / seconds,
          "useful_env_steps": float(lengths.sum() / (executed_env_steps * seeds)),
          "useful_minibatch_steps": float(minibatch_steps.sum() / (executed_minibatch_steps * seeds)),
          "minibatch_flops": flops, "gflops": flops / minibatch_step_s / 1e9, "floor_us": floor_s * 1e6}
  return {"loops": while_bodies(hlo), **{key: float(value) for key, value in result.items()}}


def while_bodies(hlo: str) -> list[dict]:
  """Instructions and copies of every while body of a compiled HLO module, largest first."""
  computations = {}
  for match in re.finditer(r"\n(%[\w.\-]+) [^\n]*\{\n(.*?)\n\}", hlo, re.S):
    computations[match.group(1)] = match.group(2).splitlines()
  bodies = set(re.findall(r"body=(%[\w.\-]+)", hlo))
  rows = []
  for name in bodies:
    lines = computations.get(name, [])
    ops = [l for l in lines if " = " in l and " parameter(" not in l and " get-tuple-element(" not in l
           and " tuple(" not in l and " constant(" not in l and " bitcast(" not in l]
    rows.append({"body": name, "ops": len(ops), "copies": sum(" copy(" in l or "copy_fusion" in l for l in ops),
                 "fusions": sum(" fusion(" in l for l in ops)})
  return sorted(rows, key=lambda r: -r["ops"])


def run_child(tree: str, cell: str, args) -> dict:
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  env["PYTHONPATH"] = os.path.abspath(tree)
  command = [sys.executable, os.path.join(HERE, "algorithm1_profile.py"), "--child", cell, "--seeds", str(args.seeds),
             "--episodes", str(args.episodes), "--repeats", str(args.repeats), "--method", args.method]
  if args.trained:
    command += ["--trained", os.path.abspath(args.trained)]
  done = subprocess.run(command, cwd=tree, env=env, capture_output=True, text=True)
  if done.returncode:
    raise RuntimeError(f"{tree} {cell}: {done.stderr[-2000:]}")
  return json.loads(done.stdout.strip().splitlines()[-1])


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--trees", nargs="+", default=[os.path.dirname(HERE)], help="nnrl checkouts, the baseline first")
  parser.add_argument("--cells", nargs="+", default=list(CELLS), choices=list(CELLS))
  parser.add_argument("--seeds", type=int, default=32)
  parser.add_argument("--episodes", type=int, default=200)
  parser.add_argument("--repeats", type=int, default=1, help="time each chunk this many times, keep the fastest")
  parser.add_argument("--method", default="asga", help="the method whose runs are timed")
  parser.add_argument("--trained", help="start from this run's trained actors and critics (the late phase)")
  parser.add_argument("--no-append", action="store_true")
  parser.add_argument("--child", help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.child:
    print(json.dumps(child(args.child, args.seeds, args.episodes, args.repeats, args.method, args.trained)))
    return
  import _common  # pylint: disable=g-import-not-at-top
  results = {(tree, cell): run_child(tree, cell, args) for cell in args.cells for tree in args.trees}
  lines = [f"### Algorithm 1 profile: {_common.machine()}", "",
           f"`python bench/algorithm1_profile.py --trees {' '.join(args.trees)} --seeds {args.seeds} --episodes "
           f"{args.episodes} --repeats {args.repeats} --method {args.method}"
           + (f" --trained {args.trained}`, from that run's trained actors and critics" if args.trained else "`")
           + f", one device, load {_common.load_average()}; ops = instructions of a while "
           "body of the compiled chunk (the rollout's is the one with the env step; the largest two listed):", "",
           "| cell | tree | env steps/s | ratio to the first tree | mean episode | largest while bodies: ops (fusions, copies) |",
           "| --- | --- | ---: | ---: | ---: | --- |"]
  for cell in args.cells:
    baseline = results[(args.trees[0], cell)]["steps_per_s"]
    for tree in args.trees:
      r = results[(tree, cell)]
      bodies = ", ".join(f"{b['ops']} ({b['fusions']}, {b['copies']})" for b in r["loops"][:2])
      lines.append(f"| {cell} | `{tree}` | {r['steps_per_s']:,.0f} | {r['steps_per_s'] / baseline:.2f} | "
                   f"{r['mean_length']:.1f} | {bodies} |")
  lines += ["", "Where the time goes (an executed step runs every run of the device; useful / executed: the runs' own "
            "steps over the steps the vmapped loop ran; floor: one iteration of an empty vmapped while loop):", "",
            "| cell | tree | us per env step | rollout share | useful / executed env steps | us per minibatch step "
            "| useful / executed minibatch steps | MFLOP per minibatch step | GFLOP/s | floor us | minibatch step / floor |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
  for cell in args.cells:
    for tree in args.trees:
      r = results[(tree, cell)]
      lines.append(f"| {cell} | `{tree}` | {r['env_step_us']:.0f} | {r['rollout_share']:.2f} | "
                   f"{r['useful_env_steps']:.2f} | {r['minibatch_step_us']:.0f} | {r['useful_minibatch_steps']:.2f} | "
                   f"{r['minibatch_flops'] / 1e6:.2f} | {r['gflops']:.2f} | {r['floor_us']:.1f} | "
                   f"{r['minibatch_step_us'] / r['floor_us']:.0f} |")
  _common.publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
