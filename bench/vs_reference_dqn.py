"""nnrl's DQN against a plain DQN loop written in the same JAX, without nnrl's machinery.

The reference (``ReferenceDQN``) is DQN as CleanRL's ``dqn_jax.py`` writes it: a Python loop
over env steps, each one a jitted epsilon-greedy action and a jitted step of the same batched,
auto-resetting MJX cart-pole (``nnrl.envs.wrap_for_training``), the transitions copied into a
NumPy replay buffer on the host, and a jitted gradient step on a NumPy-sampled minibatch. It
trains what the ``dqn`` preset trains, with the same sizes and choices (16 envs, dueling
network 4-10-10-2 with the non-negative advantage stream and an unconstrained value stream,
double-DQN targets, Huber loss, target refresh every 50 updates, and
``optax.chain(clip_by_global_norm(10), adam(3e-4), nnrl.asga())``: ASGA used as another
project would use it). nnrl's side is ``nnrl.agents.dqn`` as ``nnrl.train`` runs it: chunks of
updates in one ``lax.scan``, the buffer in the training state, runs vmapped and sharded over
one CPU device per core.

Both are timed in this one process on the same number of updates after learning has started
(each update = 16 env steps + 1 gradient step of 512), excluding compilation: the reference
with one run (it has no other way), nnrl with one run and with ``--seeds`` runs vmapped.
Reported: env steps per second (per run and all runs together) and the ratios to the
reference. Target (issue 12): nnrl at least 1.5x the reference.

Usage:
  python bench/vs_reference_dqn.py               # 2000 timed updates, nnrl with 1 and 5 runs
  python bench/vs_reference_dqn.py --updates 500 --no-append
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax

jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))  # as nnrl.train does

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402

from _common import load_average, machine, publish  # noqa: E402  (bench/ is on sys.path)

import nnrl  # noqa: E402
from nnrl.training import devices  # noqa: E402
from nnrl.agents import HParams, make_dqn  # noqa: E402
from nnrl.envs import WheeledCartPole, wrap_for_training  # noqa: E402
from nnrl.methods import METHODS, init_actor  # noqa: E402
from nnrl.networks import Actor, Critic  # noqa: E402
from nnrl.settings.presets import PRESETS  # noqa: E402

PRESET = PRESETS["dqn"]


class ReferenceDQN:
  """Plain DQN (CleanRL-style): a Python loop, jitted pieces, a NumPy replay buffer."""

  def __init__(self, seed: int = 0):
    cfg = self.cfg = PRESET.config
    self.env = wrap_for_training(WheeledCartPole(), cfg.episode_length)
    self.advantage, self.value = Actor(num_actions=2), Critic()
    key = jax.random.PRNGKey(seed)
    a_key, v_key, env_key, self.key = jax.random.split(key, 4)
    self.params = (init_actor(METHODS["dqn-asga"], a_key, 4, 2, PRESET.exponential_rate),
                   self.value.init(v_key, jnp.zeros((4,)))["params"])
    self.target = self.params
    # The non-negative stream as another project would train it: ASGA chained last.
    self.tx = (optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(PRESET.actor_lr), nnrl.asga()),
               optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(PRESET.critic_lr)))
    self.opt = (self.tx[0].init(self.params[0]), self.tx[1].init(self.params[1]))
    self.state = self.env.reset(jax.random.split(env_key, cfg.num_envs))
    n = cfg.buffer_size
    self.buffer = {"obs": np.zeros((n, 4), np.float32), "action": np.zeros(n, np.int32),
                   "reward": np.zeros(n, np.float32), "next_obs": np.zeros((n, 4), np.float32),
                   "terminated": np.zeros(n, np.float32)}
    self.position, self.filled, self.env_steps, self.updates = 0, 0, 0, 0
    self.rng = np.random.default_rng(seed)
    self._act, self._step, self._train = jax.jit(self._act_fn), jax.jit(self.env.step), jax.jit(self._train_fn)

  def q_values(self, params, obs):
    advantages = self.advantage.apply({"params": params[0]}, obs)
    value = self.value.apply({"params": params[1]}, obs)
    return value[..., None] + advantages - advantages.mean(-1, keepdims=True)

  def _act_fn(self, params, obs, key, epsilon):
    explore_key, random_key = jax.random.split(key)
    greedy = jnp.argmax(self.advantage.apply({"params": params[0]}, obs), axis=-1)
    random_action = jax.random.randint(random_key, greedy.shape, 0, 2)
    return jnp.where(jax.random.uniform(explore_key, greedy.shape) < epsilon, random_action, greedy).astype(jnp.int32)

  def _train_fn(self, params, target, opt, obs, action, reward, next_obs, terminated):
    cfg = self.cfg

    def loss_fn(params):
      q = jnp.take_along_axis(self.q_values(params, obs), action[:, None], axis=-1)[:, 0]
      next_action = jnp.argmax(self.q_values(params, next_obs), axis=-1)
      next_q = jnp.take_along_axis(self.q_values(target, next_obs), next_action[:, None], axis=-1)[:, 0]
      td_target = jax.lax.stop_gradient(reward + cfg.gamma * (1.0 - terminated) * next_q)
      return optax.losses.huber_loss(q - td_target, delta=cfg.huber_delta).mean()

    loss, grads = jax.value_and_grad(loss_fn)(params)
    new_params, new_opt = [], []
    for tx, g, o, p in zip(self.tx, grads, opt, params):
      updates, o = tx.update(g, o, p)
      new_params.append(optax.apply_updates(p, updates))
      new_opt.append(o)
    return tuple(new_params), tuple(new_opt), loss

  def epsilon(self) -> float:
    cfg = self.cfg
    progress = min(self.env_steps / cfg.epsilon_decay_steps, 1.0)
    return cfg.epsilon_start + (cfg.epsilon_end - cfg.epsilon_start) * progress

  def update(self) -> None:
    """One update: a step of every env into the buffer, then (once learning) one gradient step."""
    cfg = self.cfg
    self.key, act_key = jax.random.split(self.key)
    obs = self.state.obs
    action = self._act(self.params, obs, act_key, self.epsilon())
    self.state = self._step(self.state, action)
    done, truncation = np.asarray(self.state.done), np.asarray(self.state.info["truncation"])
    slots = (self.position + np.arange(cfg.num_envs)) % cfg.buffer_size
    self.buffer["obs"][slots] = np.asarray(obs)
    self.buffer["action"][slots] = np.asarray(action)
    self.buffer["reward"][slots] = cfg.reward_scale * np.asarray(self.state.reward)
    self.buffer["next_obs"][slots] = np.asarray(self.state.info["last_obs"])
    self.buffer["terminated"][slots] = done * (1.0 - truncation)
    self.position = (self.position + cfg.num_envs) % cfg.buffer_size
    self.filled = min(self.filled + cfg.num_envs, cfg.buffer_size)
    self.env_steps += cfg.num_envs
    if self.filled >= cfg.learning_starts:
      index = self.rng.integers(0, self.filled, cfg.minibatch_size)
      batch = [self.buffer[k][index] for k in ("obs", "action", "reward", "next_obs", "terminated")]
      self.params, self.opt, loss = self._train(self.params, self.target, self.opt, *batch)
    self.updates += 1
    if self.updates % cfg.target_update_period == 0:
      self.target = self.params

  def run(self, updates: int) -> float:
    """Runs ``updates`` updates; returns their seconds (the parameters waited for)."""
    start = time.perf_counter()
    for _ in range(updates):
      self.update()
    jax.block_until_ready(self.params)
    return time.perf_counter() - start


def time_nnrl(seeds: int, warmup_updates: int, updates: int) -> tuple[float, float, int]:
  """nnrl's DQN as nnrl.train runs it; returns (run s of ``updates`` updates, compile s, devices)."""
  config = dataclasses.replace(PRESET.config, episodes=10**6, updates_per_chunk=updates)
  agent = make_dqn(config, WheeledCartPole(), METHODS["dqn-asga"])
  layout = devices.run_layout(seeds)
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds))
  hparams = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), PRESET.hparams())
  state = layout.place(jax.jit(jax.vmap(agent.init))(keys, hparams))
  start = time.perf_counter()
  chunk = jax.jit(layout.vmap(agent.run_chunk), donate_argnums=0, compiler_options=devices.compiler_options(),
                  **layout.jit_shardings).lower(state).compile()
  compile_s = time.perf_counter() - start
  # Warm-up to past learning_starts, as the reference's (the chunk's length is its timed length).
  for _ in range(-(-warmup_updates // updates)):
    state, _ = chunk(state)
  jax.block_until_ready(state)
  start = time.perf_counter()
  state, _ = jax.block_until_ready(chunk(state))
  return time.perf_counter() - start, compile_s, layout.num_devices


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--updates", type=int, default=2000, help="timed updates (16 env steps each)")
  parser.add_argument("--seeds", type=int, default=5, help="nnrl runs vmapped in the second nnrl row")
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  args = parser.parse_args()
  cfg = PRESET.config
  warmup = -(-cfg.learning_starts // cfg.num_envs) + 10  # past learning_starts, compiled everything
  load_before = load_average()

  reference = ReferenceDQN()
  reference.run(warmup)  # compiles the three jitted pieces, fills the buffer past learning_starts
  reference_s = reference.run(args.updates)
  rows = [("reference: Python loop, jitted act / env step / gradient step, NumPy buffer (1 run)", 1, reference_s,
           0.0, 1)]
  for seeds in (1, args.seeds):
    run_s, compile_s, num_devices = time_nnrl(seeds, warmup, args.updates)
    rows.append((f"nnrl dqn ({seeds} run{'s' if seeds > 1 else ''} vmapped, {num_devices} CPU device"
                 f"{'s' if num_devices > 1 else ''})", seeds, run_s, compile_s, num_devices))

  steps = args.updates * cfg.num_envs
  per_run = lambda row: steps / row[2]
  lines = [f"### nnrl DQN vs a plain JAX DQN loop: {machine()}", "",
           f"Command: `python bench/vs_reference_dqn.py --updates {args.updates} --seeds {args.seeds}`. "
           f"Load average (1 min) before / after: {load_before} / {load_average()}. The `dqn` preset's "
           f"dqn-asga, {args.updates} updates after learning started (each: {cfg.num_envs} env steps, one "
           f"gradient step of {cfg.minibatch_size}), compile excluded.", "",
           "| implementation | env steps/s per run | env steps/s, all runs | vs reference (per run) | "
           "vs reference (all runs) | run s | compile s |",
           "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
  base = per_run(rows[0])
  for name, seeds, run_s, compile_s, _ in rows:
    r = steps / run_s
    lines.append(f"| {name} | {r:,.0f} | {r * seeds:,.0f} | {r / base:.1f}x | {r * seeds / base:.1f}x | "
                 f"{run_s:.2f} | {compile_s:.1f} |")
  one, many = per_run(rows[1]) / base, per_run(rows[2]) * args.seeds / base
  lines += ["", f"nnrl / reference: {one:.1f}x with one run, {many:.1f}x over {args.seeds} runs "
            f"(target: 1.5x): {'met' if one >= 1.5 else 'NOT met'} for one run, "
            f"{'met' if many >= 1.5 else 'NOT met'} over {args.seeds}."]
  publish("\n".join(lines) + "\n", append=not args.no_append)


if __name__ == "__main__":
  main()
