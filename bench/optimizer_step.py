"""Would flat parameter vectors pay? The optimiser steps of Algorithm 1, per leaf and flat.

``python bench/optimizer_step.py [--seeds 32] [--steps 500] [--repeats 5] [--method asga] [--no-append]``

Issue 26 proposes carrying each network's parameters as one flat vector
(``jax.flatten_util.ravel_pytree``) inside the minibatch loop, so that clipping, SGD or Adam
and the projection are a few elementwise ops instead of a few per leaf. This measures the
most that can save before anyone rewrites the loop for it: the `paper` preset's actor and
critic optimiser steps alone (``tx.update`` then ``optax.apply_updates``, the chains
``nnrl.agents.optimizers.make_optimizer`` builds, on the parameters and optimiser states
``agent.init`` makes), ``--steps`` of them in a ``lax.scan``, vmapped over ``--seeds`` runs and
compiled with nnrl's compiler options, once on the parameter trees and once on their raveled
vectors (the optimiser state initialised on the vector). The fastest of ``--repeats`` calls,
per step, for each; and the kernels (fusions and copies) of the scan's body.

Compare the sum with the minibatch step's time from bench/algorithm1_profile.py (its
"us per minibatch step"): the difference between the two rows is the ceiling of what
flattening the optimiser saves. (The gradient itself, a forward and backward pass, is the
same computation either way.)
"""

from __future__ import annotations

import argparse
import time

import _common


def measure(seeds: int, steps: int, repeats: int, method: str) -> list[dict]:
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  devices.cap_vector_isa()
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  import optax  # pylint: disable=g-import-not-at-top
  from jax.flatten_util import ravel_pytree  # pylint: disable=g-import-not-at-top
  from nnrl.agents import make_episodic_ppo  # pylint: disable=g-import-not-at-top
  from nnrl.agents.optimizers import init_with_rate  # pylint: disable=g-import-not-at-top
  from nnrl.envs import WheeledCartPole  # pylint: disable=g-import-not-at-top
  from nnrl.methods import METHODS  # pylint: disable=g-import-not-at-top
  from nnrl.settings.presets import PRESETS  # pylint: disable=g-import-not-at-top

  preset = PRESETS["paper"]
  agent = make_episodic_ppo(preset.config, WheeledCartPole(), METHODS[method])
  keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(seeds))
  hparams = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,)), preset.hparams())
  state = jax.jit(jax.vmap(agent.init))(keys, hparams)
  rows = []
  for network, tx, params, lr, optimizer in (
      ("actor", agent.actor_tx, state.actor_params, hparams.actor_lr, preset.config.actor_optimizer),
      ("critic", agent.critic_tx, state.critic_params, hparams.critic_lr, preset.config.critic_optimizer)):
    # A gradient-sized input of either sign, fixed per run: what the optimiser sees is irrelevant
    # to its cost, only its shapes are.
    grads = jax.tree.map(lambda p: jnp.sin(jnp.arange(p.size, dtype=p.dtype).reshape(p.shape) + 1.0) * 0.1,
                         params)

    def tree_steps(p, g, lr):
      def body(carry, _):
        p, s = carry
        u, s = tx.update(g, s, p)
        return (optax.apply_updates(p, u), s), None
      (p, _), _ = jax.lax.scan(body, (p, init_with_rate(tx, p, lr)), None, steps)
      return p

    def flat_steps(p, g, lr):
      flat, unravel = ravel_pytree(p)
      flat_grad, _ = ravel_pytree(g)
      return unravel(tree_steps(flat, flat_grad, lr))

    for form, program in (("per leaf", tree_steps), ("flat", flat_steps)):
      compiled = jax.jit(jax.vmap(program), compiler_options=devices.compiler_options()).lower(
          params, grads, lr).compile()
      hlo = compiled.as_text()
      jax.block_until_ready(compiled(params, grads, lr))
      best = float("inf")
      for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(params, grads, lr))
        best = min(best, time.perf_counter() - start)
      rows.append({"network": network, "optimizer": optimizer, "form": form,
                   "leaves": len(jax.tree.leaves(params)), "us": best / steps * 1e6,
                   "fusions": hlo.count(" fusion("), "copies": hlo.count(" copy(")})
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--seeds", type=int, default=32)
  parser.add_argument("--steps", type=int, default=500)
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--method", default="asga")
  parser.add_argument("--no-append", action="store_true")
  args = parser.parse_args()
  rows = measure(args.seeds, args.steps, args.repeats, args.method)
  lines = [
      f"### Optimiser steps, per leaf and flat: {_common.machine()}", "",
      f"`python bench/optimizer_step.py --seeds {args.seeds} --steps {args.steps} --repeats {args.repeats} "
      f"--method {args.method}`, the paper preset, {args.seeds} runs vmapped on one device, "
      f"load {_common.load_average()}; us per optimiser step (clip, the inner optimiser, the "
      "projection, the apply) of all the runs, the fastest of the repeats; kernels of the compiled "
      "program:", "",
      "| network | optimiser | form | leaves | us per step | fusions | copies |",
      "| --- | --- | --- | ---: | ---: | ---: | ---: |"]
  for row in rows:
    leaves = row["leaves"] if row["form"] == "per leaf" else 1
    lines.append(f"| {row['network']} | {row['optimizer']} | {row['form']} | {leaves} | {row['us']:.1f} | "
                 f"{row['fusions']} | {row['copies']} |")
  per_leaf = sum(r["us"] for r in rows if r["form"] == "per leaf")
  flat = sum(r["us"] for r in rows if r["form"] == "flat")
  lines += ["", f"Both networks: {per_leaf:.1f} us per leaf, {flat:.1f} us flat; flattening saves at most "
            f"{per_leaf - flat:.1f} us of a minibatch step (compare bench/algorithm1_profile.py's us per "
            "minibatch step, measured the same day)."]
  _common.publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
