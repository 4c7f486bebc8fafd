"""Training throughput of nnrl's PPO vs Brax's PPO on the same MJX wheeled cart-pole.

Three trainers, one seed each, on ``nnrl.envs.WheeledCartPole`` ("rolling" model) with the
same data per update: ``num_envs`` envs x ``rollout`` control steps, ``epochs`` passes in
minibatches of ``minibatch`` transitions, the same number of updates, Adam at one learning
rate, clip 0.2, gamma 0.99, GAE lambda 0.95, grad-norm clip 0.5, no entropy bonus,
advantages standardised, the paper's 4-10-10-2 ReLU2 actor and 4-10-10-1 ReLU critic:

* ``brax.training.agents.ppo.train.train`` (brax 0.14.2) with a 2-logit categorical policy:
  Brax's network factories only build Gaussian policies, but ``train`` takes any
  ``network_factory``, so this script passes ``nnrl.envs.brax_interop``'s, whose
  ``parametric_action_distribution`` is a categorical over the env's two discrete actions
  (int32 0 forward / 1 backward go straight to the env: no continuous-action adapter), and
  runs it inside ``brax_interop.jax_patched_for_brax()`` (jax 0.10 has no
  ``device_put_replicated``). Brax's layout for the same data:
  ``unroll_length = rollout``, ``batch_size = minibatch / rollout`` unrolls per minibatch,
  ``num_minibatches = num_envs * rollout / minibatch``, ``num_updates_per_batch = epochs``.
* nnrl ``unconstrained`` and ``asga`` (``nnrl.agents.make_vectorised_ppo``, vmapped over one seed, the
  way ``nnrl.train`` runs it; ``run_chunk`` jitted with the state donated, as the runner does).

What still differs (algorithm, not speed): Brax shuffles whole ``rollout``-step unrolls and
recomputes values and GAE inside every minibatch's loss with the current critic (nnrl: GAE
once per rollout, transitions shuffled one by one); Brax standardises advantages per
minibatch (nnrl: per rollout); Brax drops time-limit steps from the loss
(``bootstrap_on_timeout=False``; nnrl bootstraps them from the value of the state
reached); Brax takes one Adam step on actor + critic loss with one global grad-norm clip
(nnrl: one optimiser and clip per network; ``vf_loss_coefficient=2`` makes Brax's value
loss the same mean squared error). Brax's training ``wrap`` auto-resets an env to the
*first* state it had (``info['first_pipeline_state']``), so every episode of one env slot
starts from the same state; nnrl's ``wrap_for_training`` draws a fresh random start each
episode (a little more work per step). ``--brax-reset random`` gives Brax nnrl's wrapper
instead, through ``train(wrap_env_fn=...)``.

Timing. Brax's ``train`` runs ``num_evals - 1`` jitted training epochs and calls
``progress_fn`` after each (evaluation off: ``run_evals=False``). nnrl runs as many chunks
of the same number of updates. To compare under the same background load, the nnrl
chunks run *inside* Brax's ``progress_fn``: Brax epoch, then one chunk of each other row in
an order that rotates every chunk (no row always runs right after Brax), Brax epoch, ...
Each trainer's time excludes the others'. Reported per trainer:

* env steps/s: median over chunks after the first (steady state) of chunk steps / chunk time;
* startup s: everything before steady training = setup + trace + compile (time from the
  start of its set-up to the end of its first chunk, minus one steady chunk);
* XLA compile s: lowering + backend compile durations reported by ``jax.monitoring``;
* wall s: set-up to the end of the last chunk (its own time only), and the training env steps/s
  over that wall time;
* greedy eval: mean return of 100 greedy episodes (most probable action) from the same
  random starts on the unwrapped env, ``nnrl.policy.evaluate`` for nnrl and the same loop
  with Brax's deterministic inference fn for Brax; time limit 195.

Also timed, interleaved the same way: "env only", the same env steps through
``wrap_for_training`` with random actions and no learning (the physics floor every trainer
pays).

jax caches are cleared before each trainer's set-up so no trainer reuses another's traces.
Prints a markdown table and appends it, with the machine description, to bench/RESULTS.md.

Usage:
  python bench/vs_brax.py            # 10 chunks x 49 updates x 2048 steps ~ 1.0M steps each
  python bench/vs_brax.py --quick    # 5 chunks x 10 updates ~ 0.1M steps each, < 3 min
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from typing import Any

from brax.training.agents.ppo import train as brax_ppo
import jax
import jax.numpy as jnp
import numpy as np

from nnrl.training import devices
from nnrl.agents import HParams, VectorisedPPOConfig as PPOConfig, make_vectorised_ppo
from nnrl.envs import WheeledCartPole, wrap_for_training
from nnrl.envs.brax_interop import jax_patched_for_brax, make_categorical_ppo_networks
from nnrl.methods import METHODS
from nnrl.policy import evaluate

from _common import publish, load_average, machine  # bench/ is on sys.path

NNRL_METHODS = ("unconstrained", "asga")
EVAL_KEY = 10**6
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")


def greedy_returns(env: WheeledCartPole, policy, key: jax.Array, num_episodes: int,
                   episode_length: int) -> jax.Array:
  """nnrl.policy.evaluate's loop with any ``policy(obs [N, 4]) -> actions [N]``."""
  states = jax.vmap(env.reset)(jax.random.split(key, num_episodes))

  def step(carry, _):
    state, alive, episode_return = carry
    state = jax.vmap(env.step)(state, policy(state.obs))
    episode_return = episode_return + alive * state.reward
    return (state, alive * (1.0 - state.done), episode_return), None

  ones = jnp.ones((num_episodes,))
  (_, _, episode_return), _ = jax.lax.scan(step, (states, ones, 0.0 * ones), None, length=episode_length)
  return episode_return


# -- timing bookkeeping ----------------------------------------------------------------------
class CompileClock:
  """Sums jax.monitoring's lowering + XLA compile durations while ``active``."""

  def __init__(self):
    self.active: str | None = None
    self.seconds: dict[str, float] = {}
    jax.monitoring.register_event_duration_secs_listener(self._listen)

  def _listen(self, event: str, duration: float, **kwargs) -> None:
    del kwargs
    if self.active is not None and event in _COMPILE_EVENTS:
      self.seconds[self.active] = self.seconds.get(self.active, 0.0) + duration


class Record:
  """One trainer's timings: set-up seconds, then one entry per chunk."""

  def __init__(self, name: str, steps_per_chunk: int):
    self.name = name
    self.steps_per_chunk = steps_per_chunk
    self.setup_s = 0.0
    self.chunk_s: list[float] = []
    self.eval_return = float("nan")
    self.note = ""

  @property
  def steady_s(self) -> float:
    later = self.chunk_s[1:] or self.chunk_s
    return statistics.median(later)

  @property
  def steps_per_s(self) -> float:
    return self.steps_per_chunk / self.steady_s

  @property
  def startup_s(self) -> float:
    return self.setup_s + self.chunk_s[0] - self.steady_s

  @property
  def wall_s(self) -> float:
    return self.setup_s + sum(self.chunk_s)


class NnrlRun:
  """One nnrl method: set-up and compile, then one chunk per ``chunk()`` call."""

  def __init__(self, method: str, config: PPOConfig, lr: float, seed: int, clock: CompileClock):
    self.record = Record(f"nnrl {method}", config.batch_size * config.updates_per_chunk)
    self.config = config
    jax.clear_caches()
    clock.active = self.record.name
    start = time.perf_counter()
    self.env = WheeledCartPole()
    self.trainer = make_vectorised_ppo(config, self.env, METHODS[method])
    keys = jax.random.PRNGKey(seed)[None]
    hparams = jax.tree.map(lambda x: x[None], HParams.create(lr, lr))
    self.state = jax.block_until_ready(jax.jit(jax.vmap(self.trainer.init))(keys, hparams))
    # As nnrl.train compiles it (one seed: one device, no sharding).
    self._chunk = jax.jit(jax.vmap(self.trainer.run_chunk), donate_argnums=0,
                          compiler_options=devices.compiler_options()).lower(self.state).compile()
    self.record.setup_s = time.perf_counter() - start
    clock.active = None
    self.applied: list[np.ndarray] = []

  def chunk(self) -> None:
    tick = time.perf_counter()
    self.state, metrics = self._chunk(self.state)
    jax.block_until_ready((self.state, metrics))
    self.record.chunk_s.append(time.perf_counter() - tick)
    self.applied.append(np.asarray(metrics.applied))

  def evaluate(self, num_episodes: int) -> None:
    params = jax.tree.map(lambda x: x[0], self.state.actor_params)
    returns = jax.jit(functools.partial(evaluate, self.env, self.trainer.network, num_episodes=num_episodes,
                                        max_steps=self.config.episode_length))(
                                            params, jax.random.PRNGKey(EVAL_KEY))
    self.record.eval_return = float(jnp.mean(returns))
    applied = np.concatenate(self.applied, axis=-1)
    episodes = int(self.state.episodes[0])
    self.record.note = f"{episodes:,} training episodes"
    if not applied.all():
      self.record.note += f"; {int((~applied).sum())} updates masked (episode cap or non-finite)"


class EnvOnlyRun:
  """The physics floor: the same env steps through wrap_for_training, random actions, no learning."""

  def __init__(self, num_envs: int, steps: int, clock: CompileClock):
    self.record = Record(f"env only ({num_envs} envs, wrap_for_training, no learning)", num_envs * steps)
    jax.clear_caches()
    clock.active = self.record.name
    start = time.perf_counter()
    env = wrap_for_training(WheeledCartPole(), 195)

    def roll(state, key):
      def step(state, step_key):
        actions = jax.random.bernoulli(step_key, 0.5, (num_envs,)).astype(jnp.int32)
        return env.step(state, actions), None
      return jax.lax.scan(step, state, jax.random.split(key, steps))[0]

    self.state = env.reset(jax.random.split(jax.random.PRNGKey(0), num_envs))
    self.key = jax.random.PRNGKey(1)
    self._roll = jax.jit(roll).lower(self.state, self.key).compile()
    self.record.setup_s = time.perf_counter() - start
    clock.active = None
    self.record.note = "not a trainer: what every trainer here pays for physics + auto-reset"

  def chunk(self) -> None:
    tick = time.perf_counter()
    self.key, key = jax.random.split(self.key)
    self.state = jax.block_until_ready(self._roll(self.state, key))
    self.record.chunk_s.append(time.perf_counter() - tick)

  def evaluate(self, num_episodes: int) -> None:
    del num_episodes


def run(args) -> tuple[list[Record], dict[str, float], dict[str, Any]]:
  chunks, updates = (5, 10) if args.quick else (args.chunks, args.updates_per_chunk)
  steps_per_update = args.num_envs * args.rollout
  total_steps = chunks * updates * steps_per_update
  if (steps_per_update % args.minibatch or args.minibatch % args.rollout):
    raise SystemExit("--minibatch must divide num-envs x rollout and be a multiple of --rollout "
                     "(Brax minibatches whole unrolls)")
  config = PPOConfig(
      num_envs=args.num_envs, rollout_length=args.rollout, minibatch_size=args.minibatch,
      update_epochs=args.epochs, actor_optimizer="adam", critic_optimizer="adam", gamma=0.99,
      gae_lambda=0.95, clip_eps=0.2, max_grad_norm=0.5, entropy_coef=0.0, normalize_advantages=True, anneal_lr=False,
      # An episode lasts >= ~10 control steps from the reset noise: this cap is never reached.
      episodes=max(1, total_steps // 8), episode_length=195, updates_per_chunk=updates)
  clock = CompileClock()
  nnrl_runs = [NnrlRun(m, config, args.lr, args.seed, clock) for m in NNRL_METHODS]
  nnrl_runs.append(EnvOnlyRun(args.num_envs, updates * args.rollout, clock))
  for nnrl_run in nnrl_runs:
    print(f"{nnrl_run.record.name}: set-up + compile {nnrl_run.record.setup_s:.1f} s", flush=True)

  brax_record = Record(f"brax ppo ({args.brax_reset} reset)", steps_per_update * updates)
  brax_env = WheeledCartPole()
  marks: list[float] = []  # perf_counter at the start of train() and at the end of each epoch

  def progress(step: int, metrics) -> None:
    del metrics
    now = time.perf_counter()
    brax_record.chunk_s.append(now - marks[-1])
    clock.active = None
    # The order rotates every chunk, so that no trainer always runs first after
    # Brax's epoch (whose memory traffic slows whatever comes next).
    turn = len(brax_record.chunk_s) % len(nnrl_runs)
    for nnrl_run in nnrl_runs[turn:] + nnrl_runs[:turn]:
      nnrl_run.chunk()
    print(f"chunk {len(brax_record.chunk_s)}/{chunks} ({step:,} steps): "
          + ", ".join(f"{r.name} {r.chunk_s[-1]:.2f} s" for r in [brax_record] + [n.record for n in nnrl_runs]),
          flush=True)
    clock.active = brax_record.name
    marks.append(time.perf_counter())

  wrap_env_fn = None
  if args.brax_reset == "random":
    wrap_env_fn = lambda env, episode_length, action_repeat, randomization_fn: wrap_for_training(env, episode_length)
  jax.clear_caches()
  clock.active = brax_record.name
  marks.append(time.perf_counter())
  with jax_patched_for_brax():  # brax 0.14.2 calls jax.device_put_replicated, gone in jax 0.10
    make_policy, params, _ = brax_ppo.train(
        environment=brax_env, num_timesteps=total_steps, num_envs=args.num_envs, episode_length=195,
        wrap_env_fn=wrap_env_fn, learning_rate=args.lr, entropy_cost=0.0, discounting=0.99,
        unroll_length=args.rollout, batch_size=args.minibatch // args.rollout,
        num_minibatches=steps_per_update // args.minibatch, num_updates_per_batch=args.epochs,
        normalize_observations=False, reward_scaling=1.0, clipping_epsilon=0.2, gae_lambda=0.95,
        max_grad_norm=0.5, normalize_advantage=True, vf_loss_coefficient=2.0,
        network_factory=make_categorical_ppo_networks, seed=args.seed, num_evals=chunks + 1,
        run_evals=False, progress_fn=progress)
  clock.active = None
  if len(brax_record.chunk_s) != chunks:
    raise RuntimeError(f"brax ran {len(brax_record.chunk_s)} epochs, expected {chunks}")
  # Brax's set-up (env wrap, reset, network init) happens inside train() before its first
  # epoch: it is counted in its first chunk, so startup_s is computed the same way as nnrl's.
  policy = make_policy(params, deterministic=True)
  brax_returns = jax.jit(lambda key: greedy_returns(
      brax_env, lambda obs: policy(obs, key)[0], key, args.eval_episodes, 195))(jax.random.PRNGKey(EVAL_KEY))
  brax_record.eval_return = float(jnp.mean(brax_returns))
  for nnrl_run in nnrl_runs:
    nnrl_run.evaluate(args.eval_episodes)
  layout = dict(chunks=chunks, updates=updates, total_steps=total_steps,
                brax=f"unroll_length={args.rollout}, batch_size={args.minibatch // args.rollout}, "
                     f"num_minibatches={steps_per_update // args.minibatch}, "
                     f"num_updates_per_batch={args.epochs}, num_evals={chunks + 1}")
  return [brax_record] + [n.record for n in nnrl_runs], clock.seconds, layout


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog="\n".join(__doc__.splitlines()[2:]))
  parser.add_argument("--quick", action="store_true",
                      help="5 chunks x 10 updates (~0.1M env steps per trainer, < 3 min)")
  parser.add_argument("--chunks", type=int, default=10, help="chunks (= Brax epochs, num_evals - 1)")
  parser.add_argument("--updates-per-chunk", type=int, default=49, help="PPO updates per chunk")
  parser.add_argument("--num-envs", type=int, default=64)
  parser.add_argument("--rollout", type=int, default=32, help="control steps per env per update")
  parser.add_argument("--minibatch", type=int, default=256, help="transitions per gradient step")
  parser.add_argument("--epochs", type=int, default=4, help="passes over each rollout")
  parser.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate (all networks)")
  parser.add_argument("--eval-episodes", type=int, default=100)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--brax-reset", choices=("first", "random"), default="first",
                      help="Brax's own wrap (reset to each env's first state) or nnrl's "
                           "wrap_for_training (fresh random start per episode)")
  parser.add_argument("--no-append", action="store_true", help="print only; leave RESULTS.md alone")
  args = parser.parse_args()

  load_before = load_average()
  records, compile_s, layout = run(args)
  brax_record = records[0]
  command = "python bench/vs_brax.py" + (" --quick" if args.quick else "") + (
      " --brax-reset random" if args.brax_reset == "random" else "")
  lines = [
      f"### nnrl vs Brax PPO ({'quick' if args.quick else 'full'}): {machine()}", "",
      f"Command: `{command}`. Load average (1 min) before / after: {load_before} / {load_average()}.", "",
      f"Same data per trainer: {args.num_envs} envs x {args.rollout} steps = "
      f"{args.num_envs * args.rollout} env steps per update, minibatches of {args.minibatch}, "
      f"{args.epochs} epochs, {layout['chunks']} chunks x {layout['updates']} updates = "
      f"{layout['total_steps']:,} env steps; Adam lr {args.lr:g}; 1 seed. Brax: {layout['brax']}; "
      "categorical 2-logit policy. Chunks interleaved (Brax epoch, then one chunk of each other row in "
      "an order rotating every chunk, repeat).", "",
      "| trainer | env steps/s (steady) | vs Brax | startup s (trace + compile + set-up) "
      "| XLA compile s | wall s | env steps/s over wall | greedy eval return (of 195) | notes |",
      "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"]
  for r in records:
    lines.append(
        f"| {r.name} | {r.steps_per_s:,.0f} | {r.steps_per_s / brax_record.steps_per_s:.2f} "
        f"| {r.startup_s:.1f} | {compile_s.get(r.name, float('nan')):.1f} | {r.wall_s:.1f} "
        f"| {layout['total_steps'] / r.wall_s:,.0f} | {'' if np.isnan(r.eval_return) else f'{r.eval_return:.1f}'} "
        f"| {r.note} |")
  lines.append("")
  lines.append("Steady steps/s: median over chunks 2.. of one chunk's env steps / its time. Startup: set-up "
               "to end of the first chunk minus one steady chunk. XLA compile: jax.monitoring lowering + "
               "backend-compile durations. Eval: mean of "
               f"{args.eval_episodes} greedy episodes from the same random starts.")
  publish("\n".join(lines), append=not args.no_append)


if __name__ == "__main__":
  main()
