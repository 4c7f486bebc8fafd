"""Control steps per second of the MJX wheeled cart-pole vs MuJoCo C, on this machine.

For each model ("rolling", the default, contact-free; "contact", wheel-floor friction):

* MJX: ``jit(vmap(lax.scan rollout))`` of ``WheeledCartPole.step`` with a fixed alternating
  action sequence, at several batch sizes; compile time (``lower().compile()``) reported
  apart from run time (second call, ``block_until_ready``). For the rolling model also the
  env as a trainer sees it, through ``wrap_for_training`` (auto-reset, episode bookkeeping).
* MuJoCo C on the same MJCF and the same 32 ms control step (``n_substeps`` physics steps):
  a Python loop of ``mj_step(nstep=n_substeps)`` (single thread, what a Python caller gets),
  and ``mujoco.rollout`` with 1 thread and with all cores (no Python in the loop).

Prints a markdown table and appends it, with the machine description, to bench/RESULTS.md.

Usage:
  python bench/env_throughput.py            # full: B = 1, 16, 256, 1024, 4096
  python bench/env_throughput.py --quick    # under a minute: fewer batch sizes and steps
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import mujoco
from mujoco import rollout
import numpy as np

from nnrl.envs import WheeledCartPole, wrap_for_training
from nnrl.envs import wheeled_cartpole as wc

from _common import append_results, machine  # bench/ is on sys.path when run as a script


def _alternating(steps: int) -> np.ndarray:
  """int32 [steps] actions 0, 0, 1, 1, ...: the cart jiggles in place, the pole stays near up."""
  return (np.arange(steps) // 2 % 2).astype(np.int32)


def _time_compiled(fn, *args) -> tuple[float, float]:
  """(compile seconds, run seconds of a warm call) of jit(fn)(*args)."""
  start = time.perf_counter()
  compiled = jax.jit(fn).lower(*args).compile()
  compile_s = time.perf_counter() - start
  jax.block_until_ready(compiled(*args))  # Warm-up: first-call allocations.
  start = time.perf_counter()
  jax.block_until_ready(compiled(*args))
  return compile_s, time.perf_counter() - start


def mjx_env(env: WheeledCartPole, batch: int, steps: int) -> tuple[float, float]:
  """(control steps/s, compile s) of a batched bare-env rollout."""
  actions = jnp.asarray(_alternating(steps))

  def rollout_one(key):
    state = env.reset(key)
    state, _ = jax.lax.scan(lambda s, a: (env.step(s, a), None), state, actions)
    return state.obs

  keys = jax.random.split(jax.random.PRNGKey(0), batch)
  compile_s, run_s = _time_compiled(jax.vmap(rollout_one), keys)
  return batch * steps / run_s, compile_s


def mjx_training_env(env: WheeledCartPole, batch: int, steps: int) -> tuple[float, float]:
  """(control steps/s, compile s) through wrap_for_training, random actions."""
  training_env = wrap_for_training(env)

  def rollout_batch(key):
    state = training_env.reset(jax.random.split(key, batch))

    def one_step(state, step_key):
      actions = jax.random.bernoulli(step_key, 0.5, (batch,)).astype(jnp.int32)
      return training_env.step(state, actions), None

    state, _ = jax.lax.scan(one_step, state, jax.random.split(key, steps))
    return state.obs

  compile_s, run_s = _time_compiled(rollout_batch, jax.random.PRNGKey(0))
  return batch * steps / run_s, compile_s


def c_python_loop(env: WheeledCartPole, steps: int) -> float:
  """Control steps/s of a single-thread Python loop of mj_step."""
  model, data = env.mj_model, mujoco.MjData(env.mj_model)
  data.qpos[:] = env.rest_qpos
  wheel_speeds = np.where(_alternating(steps) == 0, wc.WHEEL_SPEED, -wc.WHEEL_SPEED)
  start = time.perf_counter()
  for wheel_speed in wheel_speeds:
    data.ctrl[:] = wheel_speed
    mujoco.mj_step(model, data, nstep=env.n_substeps)
  return steps / (time.perf_counter() - start)


def c_rollout(env: WheeledCartPole, batch: int, steps: int, threads: int) -> float:
  """Control steps/s of mujoco.rollout over ``batch`` envs with ``threads`` threads."""
  model = env.mj_model
  data = mujoco.MjData(model)
  data.qpos[:] = env.rest_qpos
  spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
  initial = np.zeros((1, mujoco.mj_stateSize(model, spec)))
  mujoco.mj_getState(model, data, initial[0], spec)
  wheel_speeds = np.where(_alternating(steps) == 0, wc.WHEEL_SPEED, -wc.WHEEL_SPEED)
  control = np.repeat(wheel_speeds, env.n_substeps)[None, :, None] * np.ones((batch, 1, model.nu))
  datas = [mujoco.MjData(model) for _ in range(threads)]
  with rollout.Rollout(nthread=threads) as runner:
    runner.rollout(model, datas, initial, control[:, :2])  # Warm-up: thread pool start.
    start = time.perf_counter()
    runner.rollout(model, datas, initial, control)
    elapsed = time.perf_counter() - start
  return batch * steps / elapsed


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--quick", action="store_true", help="fewer batch sizes and steps (< 1 min)")
  args = parser.parse_args()
  threads = os.cpu_count() or 1
  if args.quick:
    plans = {"rolling": ((256, 1024), 100), "contact": ((256,), 10)}
    c_steps = {"rolling": 20_000, "contact": 1_000}
  else:
    plans = {"rolling": ((1, 16, 256, 1024, 4096), 100), "contact": ((1, 16, 256, 1024, 4096), 20)}
    c_steps = {"rolling": 100_000, "contact": 5_000}

  rows, c_single = [], {}
  for model, (batches, steps) in plans.items():
    env = WheeledCartPole(model)
    label = f"{model} ({env.n_substeps} x {env.mj_model.opt.timestep * 1e3:g} ms)"
    c_single[model] = c_python_loop(env, c_steps[model])
    c_one = c_rollout(env, 64, c_steps[model] // 64, 1)
    c_all = c_rollout(env, 256, max(1, c_steps[model] * threads // 256), threads)
    rows.append((label, "MuJoCo C, Python mj_step loop, 1 thread", "1", c_single[model], None))
    rows.append((label, "MuJoCo C, mujoco.rollout, 1 thread", "64", c_one, None))
    rows.append((label, f"MuJoCo C, mujoco.rollout, {threads} threads", "256", c_all, None))
    for batch in batches:
      rate, compile_s = mjx_env(env, batch, steps)
      rows.append((label, f"MJX, jit(vmap(scan {steps} steps))", str(batch), rate, compile_s))
      print(rows[-1], flush=True)
    if model == "rolling":
      for batch in batches[-1 if args.quick else -3:]:
        rate, compile_s = mjx_training_env(env, batch, steps)
        rows.append((label, f"MJX + wrap_for_training, scan {steps} steps", str(batch), rate, compile_s))

  lines = [f"### Env throughput ({'quick' if args.quick else 'full'}): {machine()}", "",
           "Command: `python bench/env_throughput.py" + (" --quick`" if args.quick else "`"), "",
           "| model | engine | batch | control steps/s | vs C 1 thread (same model) "
           "| vs C 1 thread (contact) | compile s |",
           "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
  for label, engine, batch, rate, compile_s in rows:
    model = label.split()[0]
    lines.append(f"| {label} | {engine} | {batch} | {rate:,.0f} | {rate / c_single[model]:.2f} "
                 f"| {rate / c_single['contact']:.2f} | "
                 f"{'' if compile_s is None else f'{compile_s:.1f}'} |")
  lines.append("")
  lines.append("One control step = 32 ms (both models). \"vs C 1 thread\" divides by the Python "
               "mj_step loop of the same model / of the contact model.")
  table = "\n".join(lines)
  print(table)
  append_results(table)


if __name__ == "__main__":
  main()
