"""What one Algorithm 1 episode costs: nnrl's while loops against a masked fixed-length scan.

The paper's protocol updates after every episode, and an episode lasts from a few steps to
195. ``nnrl.agents.episodic_ppo`` runs the rollout as a ``lax.while_loop`` that stops at the
episode's end and the update as a ``lax.while_loop`` over ``5 * ceil(n / 8)`` minibatch
steps. The alternative is a fixed shape: a ``lax.scan`` of all 195 steps with the finished
ones masked, and a scan of all ``5 * 25`` minibatch steps with the missing ones masked. This
script builds that alternative (``MaskedScanPPO``, below: the same agent with its
``loop`` replaced) and times both on the same episodes, from the same initial state: the
first ``--episodes`` episodes of asga with the paper preset, ``--seeds`` runs vmapped and
sharded as ``nnrl.train`` does. Both give the same parameters (checked), so the comparison
is of cost alone. Early in training the episodes are short (about 20 steps), which is where
the choice matters; a policy that balances for 195 steps costs the same either way.

Usage:
  python bench/episode_cost.py [--episodes 400] [--seeds 5] [--no-append]
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import jax

jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))  # as nnrl.train does

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from _common import load_average, machine, publish, time_one_chunk  # noqa: E402  (bench/ is on sys.path)

from nnrl.agents import episodic_ppo  # noqa: E402
from nnrl.envs import WheeledCartPole  # noqa: E402
from nnrl.methods import METHODS  # noqa: E402
from nnrl.settings.presets import PRESETS  # noqa: E402


@dataclasses.dataclass(frozen=True)
class MaskedScanPPO(episodic_ppo.EpisodicPPO):
  """Algorithm 1 with fixed-length loops: every episode costs 195 steps and 125 minibatch steps."""

  def loop(self, cond, body, carry, max_trips: int):
    def step(carry, _):
      going = cond(carry)
      return jax.tree.map(lambda new, old: jnp.where(going, new, old), body(carry), carry), None
    return jax.lax.scan(step, carry, None, length=max_trips)[0]


def time_agent(agent_class, episodes: int, seeds: int):
  preset = PRESETS["paper"]
  config = dataclasses.replace(preset.config, episodes=episodes, updates_per_chunk=episodes)
  agent = agent_class.make(config, WheeledCartPole(), METHODS["asga"], critic=episodic_ppo.Critic())
  return time_one_chunk(agent, preset, seeds)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--episodes", type=int, default=400)
  parser.add_argument("--seeds", type=int, default=5)
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  args = parser.parse_args()
  load = load_average()
  rows, states = [], []
  for name, agent_class in (("while loops (nnrl)", episodic_ppo.EpisodicPPO),
                            ("masked fixed-length scans", MaskedScanPPO)):
    state, wall, compile_s, num_devices = time_agent(agent_class, args.episodes, args.seeds)
    states.append(state)
    steps = int(np.asarray(state.env_steps).sum())
    rows.append((name, wall, compile_s, steps))
  same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(states[0].actor_params),
                                                   jax.tree.leaves(states[1].actor_params)))
  mean_length = rows[0][3] / (args.episodes * args.seeds)
  lines = [f"### Cost of an Algorithm 1 episode: {machine()}", "",
           f"Command: `python bench/episode_cost.py --episodes {args.episodes} --seeds {args.seeds}`. "
           f"Load average (1 min) before / after: {load} / {load_average()}. The first {args.episodes} episodes "
           f"of asga, paper preset, {args.seeds} runs vmapped over {num_devices} CPU devices; mean episode "
           f"length {mean_length:.1f} steps; both variants give {'the same' if same else 'DIFFERENT'} parameters.",
           "", "| loops | ms per episode (all runs) | env steps/s | run s | compile s |",
           "| --- | ---: | ---: | ---: | ---: |"]
  for name, wall, compile_s, steps in rows:
    lines.append(f"| {name} | {1e3 * wall / args.episodes:.2f} | {steps / wall:,.0f} | {wall:.2f} | {compile_s:.1f} |")
  lines += ["", f"The while loops cost {rows[1][1] / rows[0][1]:.1f}x less than fixed 195-step scans here.", ""]
  publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
