"""The cart-pole's physics substeps as a loop or unrolled: the env step's cost (issue 26).

``python bench/substep_unroll.py [--runs 32 16] [--steps 200] [--repeats 8] [--no-append]``
``python bench/substep_unroll.py --trees OLD NEW [--seeds 32] [--episodes 2000] [--repeats 3] [--no-append]``

One control step of nnrl's rolling cart-pole is ``n_substeps`` MJX steps in a ``lax.scan``
(nnrl.envs.wheeled_cartpole). This compiles, in one process, a vmapped ``lax.while_loop`` of
``--steps`` env steps over ``--runs`` runs (as Algorithm 1's rollout runs them: a young
policy's random actions, from random starts) twice, with the scan as it is and fully unrolled
(``unroll=n_substeps``), and reports each one's compile time, microseconds per env step of all
the runs (the fastest and the median of ``--repeats`` calls, the two programs called in turn, so
that a drift of the machine's speed reaches both), and whether the two give the same bits.

The env step alone. With ``--trees`` (nnrl checkouts, e.g. a ``git worktree`` with the scan
unrolled) it measures what a change buys training as a study cell trains: ``python -m nnrl.train
--methods asga --seeds S --episodes E --no-explain --no-render`` (the ``paper`` preset, a device
per core) in each tree in turn, ``--repeats`` times, each tree's nnrl first on ``PYTHONPATH``; it
reports the ``train_s`` and ``steps_per_s`` of each run's results/asga.json and whether its
params/asga.msgpack and metrics/asga.csv are the first tree's bytes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import _common


def measure(runs: int, steps: int, repeats: int) -> list[dict]:
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from mujoco import mjx  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top

  from nnrl.envs import WheeledCartPole  # pylint: disable=g-import-not-at-top
  from nnrl.envs.wheeled_cartpole import WHEEL_SPEED  # pylint: disable=g-import-not-at-top

  env = WheeledCartPole()

  def program(unroll: int):
    def step(state, action):  # WheeledCartPole.step, with the scan's unroll as given
      speed = jnp.where(action == 0, WHEEL_SPEED, -WHEEL_SPEED).astype(jnp.float32)
      data = state.pipeline_state.replace(ctrl=jnp.full((env.mj_model.nu,), speed, dtype=jnp.float32))
      data, _ = jax.lax.scan(lambda d, _: (mjx.step(env.mjx_model, d), None), data, None, length=env.n_substeps,
                             unroll=unroll)
      return state.replace(pipeline_state=data, obs=env.observe(data.qpos, data.qvel),
                           done=env.terminated(data.qpos))

    def one(key):
      def body(carry):
        state, t, total = carry
        action = jax.random.bernoulli(jax.random.fold_in(key, t)).astype(jnp.int32)
        state = step(state, action)
        return state, t + 1, total + state.obs
      _, _, total = jax.lax.while_loop(lambda c: c[1] < steps, body, (env.reset(key), 0, jnp.zeros(4)))
      return total

    return jax.jit(jax.vmap(one))

  keys = jax.random.split(jax.random.PRNGKey(0), runs)
  variants = {"a loop (nnrl's)": 1, f"unrolled ({env.n_substeps} substeps)": env.n_substeps}
  compiled, compile_s, outputs = {}, {}, {}
  for name, unroll in variants.items():
    start = time.perf_counter()
    compiled[name] = program(unroll).lower(keys).compile()
    compile_s[name] = time.perf_counter() - start
    outputs[name] = np.asarray(jax.block_until_ready(compiled[name](keys)))
  times = {name: [] for name in variants}
  for _ in range(repeats):
    for name in variants:
      start = time.perf_counter()
      jax.block_until_ready(compiled[name](keys))
      times[name].append((time.perf_counter() - start) / steps * 1e6)
  first = next(iter(variants))
  return [{"runs": runs, "form": name, "compile_s": compile_s[name], "fastest_us": min(times[name]),
           "median_us": float(np.median(times[name])), "same": bool(np.array_equal(outputs[name], outputs[first]))}
          for name in variants]


def train_in_trees(trees: list[str], seeds: int, episodes: int, repeats: int) -> list[dict]:
  """Trains the same run in each tree in turn, ``repeats`` times (module docstring)."""
  import json  # pylint: disable=g-import-not-at-top
  rows = []
  with tempfile.TemporaryDirectory() as scratch:
    for repeat in range(repeats):
      for i, tree in enumerate(trees):
        out = os.path.join(scratch, f"{i}-{repeat}")
        command = [sys.executable, "-m", "nnrl.train", "--methods", "asga", "--seeds", str(seeds), "--episodes",
                   str(episodes), "--no-explain", "--no-render", "--no-progress", "--out", out]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [tree, os.environ.get("PYTHONPATH")])))
        subprocess.run(command, cwd=tree, env=env, check=True, capture_output=True)
        with open(os.path.join(out, "results", "asga.json")) as f:
          results = json.load(f)
        same = all(open(os.path.join(out, name), "rb").read() ==
                   open(os.path.join(scratch, f"0-{repeat}", name), "rb").read()
                   for name in ("params/asga.msgpack", "metrics/asga.csv"))
        rows.append({"tree": tree, "train_s": results["train_s"], "steps_per_s": results["steps_per_s"],
                     "same": same})
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--runs", type=int, nargs="+", default=[32, 16], help="vmapped runs (16: a device's of 32 on 2)")
  parser.add_argument("--steps", type=int, default=200)
  parser.add_argument("--repeats", type=int, default=8)
  parser.add_argument("--trees", nargs="+", help="nnrl checkouts to train in, the baseline first (see above)")
  parser.add_argument("--seeds", type=int, default=32)
  parser.add_argument("--episodes", type=int, default=2000)
  parser.add_argument("--no-append", action="store_true", help="print only, do not append to bench/RESULTS.md")
  args = parser.parse_args()
  if args.trees:
    rows = train_in_trees(args.trees, args.seeds, args.episodes, args.repeats)
    lines = [f"### The same run in each tree in turn: {_common.machine()}", "",
             f"`python bench/substep_unroll.py --trees {' '.join(args.trees)} --seeds {args.seeds} --episodes "
             f"{args.episodes} --repeats {args.repeats}`, load {_common.load_average()}; `python -m nnrl.train "
             f"--methods asga --seeds {args.seeds} --episodes {args.episodes} --no-explain --no-render` (the paper "
             "preset, a device per core), its results/asga.json:", "",
             "| tree | train s | env steps/s | params and metrics as the first tree's |", "| --- | ---: | ---: | --- |"]
    lines += [f"| `{r['tree']}` | {r['train_s']:.2f} | {r['steps_per_s']:,.0f} | {'same' if r['same'] else 'differ'} |"
              for r in rows]
    _common.publish("\n".join(lines), append=not args.no_append)
    return
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  devices.cap_vector_isa()  # as nnrl's command lines compute
  rows = [row for runs in args.runs for row in measure(runs, args.steps, args.repeats)]
  lines = [f"### The cart-pole's substeps, a loop or unrolled: {_common.machine()}", "",
           f"`python bench/substep_unroll.py --runs {' '.join(map(str, args.runs))} --steps {args.steps} "
           f"--repeats {args.repeats}`, load {_common.load_average()}; the rolling model, {args.steps} env steps "
           "of random actions in a vmapped while loop; us per env step of all the runs:", "",
           "| runs | substeps | compile s | fastest us | median us | bits as the loop's |",
           "| ---: | --- | ---: | ---: | ---: | --- |"]
  lines += [f"| {r['runs']} | {r['form']} | {r['compile_s']:.1f} | {r['fastest_us']:.0f} | {r['median_us']:.0f} | "
            f"{'same' if r['same'] else 'differ'} |" for r in rows]
  _common.publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
