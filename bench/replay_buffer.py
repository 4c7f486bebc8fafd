"""Why the DQN's replay buffer is nnrl's own ring buffer and not flashbax's item buffer.

A DQN run that has finished (or gone non-finite) must stop changing while the other runs vmapped
beside it go on, so every update's write into the buffer is conditional on a per-run flag.
nnrl's ``Replay.add`` makes that a scatter whose index points past the end when the run is done
(``mode="drop"``). flashbax's ``add`` has no such flag: under vmap the only way to skip it for
one run is to compute it and select the old buffer back, a select over every slot.

Timed here, per update, in one jitted ``lax.scan`` of ``--updates`` updates vmapped over
``--runs`` runs, with the ``dqn`` preset's sizes (50,000 slots, 16 transitions per update,
every seventh update skipped):

* nnrl's masked scatter (``nnrl.agents.dqn.Replay.add``);
* flashbax's ``add``, unmasked (what it costs when nothing needs skipping);
* flashbax's ``add`` followed by ``jnp.where(running, new, old)`` (what nnrl would need).

Needs flashbax: ``pip install '.[bench]'`` (flashbax 0.1.3, with chex and toolz).

Usage:
  python bench/replay_buffer.py
  python bench/replay_buffer.py --updates 200 --no-append
"""

from __future__ import annotations

import argparse
import importlib.metadata
import time

import jax
import jax.numpy as jnp

from _common import load_average, machine, publish  # (bench/ is on sys.path)

from nnrl.agents.replay import Replay, ReplayBatch
from nnrl.settings.presets import PRESETS


def time_per_update(step, init, updates: int, runs: int) -> float:
  """Microseconds per update of ``step(state, running) -> state``, vmapped over ``runs``."""
  def run(state):
    def body(state, i):
      return step(state, i % 7 != 0), None
    return jax.lax.scan(body, state, jnp.arange(updates))[0]

  program = jax.jit(jax.vmap(run))
  state = jax.block_until_ready(program(jax.vmap(lambda _: init())(jnp.arange(runs))))  # compiles
  start = time.perf_counter()
  jax.block_until_ready(program(state))
  return (time.perf_counter() - start) / updates * 1e6


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--updates", type=int, default=1000)
  parser.add_argument("--runs", type=int, default=5)
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  args = parser.parse_args()
  import flashbax  # pylint: disable=g-import-not-at-top

  cfg = PRESETS["dqn"].config
  size, count = cfg.buffer_size, cfg.num_envs
  batch = ReplayBatch(jnp.ones((count, 4)), jnp.ones((count,), jnp.int32), jnp.ones((count,)), jnp.ones((count, 4)),
                      jnp.ones((count,)))
  item = jax.tree.map(lambda x: x[0], batch)._asdict()
  buffer = flashbax.make_item_buffer(max_length=size, min_length=1, sample_batch_size=cfg.minibatch_size,
                                     add_batches=True)

  def flashbax_masked(state, running):
    new = buffer.add(state, batch._asdict())
    return jax.tree.map(lambda n, o: jnp.where(running, n, o), new, state)

  load_before = load_average()
  rows = [
      ("nnrl Replay.add (masked scatter)",
       time_per_update(lambda s, r: s.add(batch, r), lambda: Replay.empty(size, 4), args.updates, args.runs)),
      ("flashbax add, unmasked (finished runs keep writing)",
       time_per_update(lambda s, r: buffer.add(s, batch._asdict()), lambda: buffer.init(item), args.updates,
                       args.runs)),
      ("flashbax add, then where(running, new, old)",
       time_per_update(flashbax_masked, lambda: buffer.init(item), args.updates, args.runs)),
  ]
  lines = [f"### Replay buffer writes: {machine()}, flashbax {importlib.metadata.version('flashbax')}", "",
           f"Command: `python bench/replay_buffer.py --updates {args.updates} --runs {args.runs}`. Load average "
           f"(1 min) before / after: {load_before} / {load_average()}. {size:,} slots, {count} transitions per "
           f"update, {args.runs} runs vmapped, every seventh update skipped.", "",
           "| write | us per update |", "| --- | ---: |"]
  lines += [f"| {name} | {us:,.1f} |" for name, us in rows]
  publish("\n".join(lines) + "\n", append=not args.no_append)


if __name__ == "__main__":
  main()
