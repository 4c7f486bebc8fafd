"""nnrl's Algorithm 1 against the same algorithm written the way the paper's stack runs it.

The paper trained with the Deepbots PPO agent: PyTorch networks, one environment stepped from
Python, an update after every episode. This script writes that agent out (``TorchPPO``: the
same actor 4-10-10-2 with ReLU capped at 2 and exponential init + ASGA, the same critic, SGD
0.1 / 0.003, GAE, 5 passes of ``BatchSampler(SubsetRandomSampler(range(n)), 8,
drop_last=False)`` minibatches, each an actor step, ``clip_grad_norm_(0.5)``, ``|.|``, then a
critic step) on the same MJCF stepped by MuJoCo's C library from Python
(``nnrl.envs.gymnasium_env.WheeledCartPoleEnv``, the Gymnasium env with the physics of
``nnrl.envs.WheeledCartPole``: two 16 ms substeps per action, the same observations,
terminations and start noise; used bare, without ``gymnasium.make``'s wrappers, since this
loop applies the 195-step limit itself), in this one process. It times the first
``--episodes`` training episodes of one run of it, then nnrl's ``paper`` preset
(``nnrl.agents.episodic_ppo``, ``--seeds`` runs vmapped and sharded over one CPU device per
core, as ``nnrl.train`` runs them) on as many episodes, in the same invocation.

Reported: episodes per second per run and in all (every run together), env steps per second,
the mean episode length (both policies start random, so episodes are comparably short),
and the ratios nnrl / PyTorch. Compile time is reported apart from run time.

Needs PyTorch and Gymnasium: ``pip install '.[bench,gymnasium]'`` (torch 2.13.0, the CPU build).

Usage:
  python bench/vs_pytorch.py                 # 300 episodes each, 5 nnrl seeds
  python bench/vs_pytorch.py --episodes 100 --no-append
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

import jax

jax.config.update("jax_num_cpu_devices", len(os.sched_getaffinity(0)))  # as nnrl.train does

import numpy as np  # noqa: E402

from _common import load_average, machine, publish, time_one_chunk  # noqa: E402  (bench/ is on sys.path)

from nnrl.agents import HParams, make_episodic_ppo  # noqa: E402
from nnrl.envs import WheeledCartPole  # noqa: E402
from nnrl.envs.gymnasium_env import WheeledCartPoleEnv  # noqa: E402
from nnrl.methods import METHODS  # noqa: E402
from nnrl.settings.presets import PRESETS  # noqa: E402


class TorchPPO:
  """The Deepbots-style PPO agent with the paper's settings and ASGA (module docstring)."""

  def __init__(self, seed: int = 0):
    import torch
    from torch import nn
    self.torch = torch
    torch.manual_seed(seed)

    class ReLU2(nn.Module):
      def forward(self, x):
        return torch.clamp(x, 0.0, 2.0)

    self.actor = nn.Sequential(nn.Linear(4, 10), ReLU2(), nn.Linear(10, 10), ReLU2(), nn.Linear(10, 2))
    self.critic = nn.Sequential(nn.Linear(4, 10), nn.ReLU(), nn.Linear(10, 10), nn.ReLU(), nn.Linear(10, 1))
    with torch.no_grad():
      for parameter in self.actor.parameters():
        parameter.exponential_(100.0)  # Exp(rate 100), mean 0.01
    self.actor_opt = torch.optim.SGD(self.actor.parameters(), lr=0.1)
    self.critic_opt = torch.optim.SGD(self.critic.parameters(), lr=0.003)
    self.buffer = []

  def act(self, obs: np.ndarray) -> tuple[int, float]:
    torch = self.torch
    with torch.no_grad():
      probs = torch.softmax(self.actor(torch.from_numpy(obs)), -1)
    action = int(torch.multinomial(probs, 1))
    return action, float(probs[action])

  def train_episode(self, gamma=0.99, lam=0.95, epochs=5, batch_size=8, clip=0.2, max_norm=0.5):
    """One update on the episode's transitions (the Deepbots agent's ``train_step``)."""
    torch = self.torch
    from torch.utils.data import BatchSampler, SubsetRandomSampler
    obs = torch.from_numpy(np.stack([t[0] for t in self.buffer]))
    action = torch.tensor([t[1] for t in self.buffer])
    old_prob = torch.tensor([t[2] for t in self.buffer])
    reward = torch.tensor([t[3] for t in self.buffer])
    next_obs = torch.from_numpy(np.stack([t[4] for t in self.buffer]))
    failed = torch.tensor([float(t[5]) for t in self.buffer])
    with torch.no_grad():
      values, next_values = self.critic(obs)[:, 0], self.critic(next_obs)[:, 0]
      deltas = reward + gamma * (1.0 - failed) * next_values - values
      advantages, running = torch.zeros_like(deltas), 0.0
      for t in reversed(range(len(deltas))):
        running = deltas[t] + gamma * lam * running
        advantages[t] = running
      returns = advantages + values
    for _ in range(epochs):
      for index in BatchSampler(SubsetRandomSampler(range(len(self.buffer))), batch_size, False):
        probs = torch.softmax(self.actor(obs[index]), -1).gather(1, action[index, None])[:, 0]
        ratio = probs / old_prob[index]
        surrogate = torch.min(ratio * advantages[index], torch.clamp(ratio, 1 - clip, 1 + clip) * advantages[index])
        self.actor_opt.zero_grad()
        (-surrogate.mean()).backward()
        torch.nn.utils.clip_grad_norm_(self.actor.parameters(), max_norm)
        self.actor_opt.step()
        with torch.no_grad():  # ASGA: theta <- |theta + eta * grad|
          for parameter in self.actor.parameters():
            parameter.abs_()
        value_loss = ((self.critic(obs[index])[:, 0] - returns[index]) ** 2).mean()
        self.critic_opt.zero_grad()
        value_loss.backward()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), max_norm)
        self.critic_opt.step()
    self.buffer = []


def run_torch(episodes: int, max_steps: int = 195) -> dict:
  env, agent = WheeledCartPoleEnv(), TorchPPO()
  steps, env_s = 0, 0.0
  start = time.perf_counter()
  for episode in range(episodes):
    obs, _ = env.reset(seed=0 if episode == 0 else None)
    for t in range(max_steps):
      action, prob = agent.act(obs)
      tick = time.perf_counter()
      next_obs, reward, failed, _, _ = env.step(action)
      env_s += time.perf_counter() - tick
      agent.buffer.append((obs, action, prob, reward, next_obs, failed))
      obs = next_obs
      steps += 1
      if failed:
        break
    agent.train_episode()
  wall = time.perf_counter() - start
  return {"runs": 1, "episodes": episodes, "steps": steps, "wall": wall, "compile": 0.0, "env_share": env_s / wall}


def run_nnrl(episodes: int, seeds: int) -> dict:
  preset = PRESETS["paper"]
  config = dataclasses.replace(preset.config, episodes=episodes, updates_per_chunk=episodes)
  agent = make_episodic_ppo(config, WheeledCartPole(), METHODS["asga"])
  state, wall, compile_s, num_devices = time_one_chunk(agent, preset, seeds)
  return {"runs": seeds, "episodes": episodes, "steps": int(np.asarray(state.env_steps).sum()), "wall": wall,
          "compile": compile_s, "devices": num_devices}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--episodes", type=int, default=300, help="training episodes per run, both sides")
  parser.add_argument("--seeds", type=int, default=5, help="nnrl runs vmapped")
  parser.add_argument("--torch-threads", type=int, default=1,
                      help="PyTorch's intra-op threads; 1 is the fastest for these tiny networks (about 2x "
                           "faster here than the default 2): PyTorch gets its best setting")
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  args = parser.parse_args()
  import torch
  torch.set_num_threads(args.torch_threads)
  load = load_average()
  torch_result = run_torch(args.episodes)
  nnrl_result = run_nnrl(args.episodes, args.seeds)
  rows, rates = [], []
  names = ("PyTorch + MuJoCo C (Deepbots-style, 1 run)",
           f"nnrl paper preset ({nnrl_result['runs']} runs vmapped, {nnrl_result['devices']} CPU devices)")
  for name, r in zip(names, (torch_result, nnrl_result)):
    per_run = r["episodes"] / r["wall"]
    rates.append((per_run, per_run * r["runs"], r["steps"] / r["wall"]))
    rows.append(f"| {name} | {per_run:,.0f} | {per_run * r['runs']:,.0f} | {r['steps'] / r['wall']:,.0f} | "
                f"{r['steps'] / (r['episodes'] * r['runs']):.1f} | {r['wall']:.2f} | {r['compile']:.1f} |")
  (t_run, t_all, t_steps), (n_run, n_all, n_steps) = rates
  lines = [f"### nnrl vs PyTorch (Algorithm 1): {machine()}, torch {torch.__version__} "
           f"({torch.get_num_threads()} threads)", "",
           f"Command: `python bench/vs_pytorch.py --episodes {args.episodes} --seeds {args.seeds} "
           f"--torch-threads {args.torch_threads}`. "
           f"Load average (1 min) before / after: {load} / {load_average()}. The first {args.episodes} "
           "training episodes of asga with the paper's settings on each side; PyTorch's env stepping took "
           f"{100 * torch_result['env_share']:.0f}% of its time.", "",
           "| implementation | episodes/s per run | episodes/s, all runs | env steps/s | mean episode length | "
           "run s | compile s |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |", *rows, "",
           f"nnrl / PyTorch: {n_run / t_run:.1f}x per run, {n_all / t_all:.1f}x over all runs, "
           f"{n_steps / t_steps:.1f}x in env steps/s (target: 20x).", ""]
  publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
