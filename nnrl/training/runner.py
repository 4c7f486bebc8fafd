"""Runs a validated training plan: methods one after another, chunk by chunk, any agent.

The host loop here runs each method's jitted, vmapped chunk program (``agent.run_chunk``,
``nnrl.agents``), and between chunks only reports progress, collects TensorBoard points,
writes checkpoints, and honours Ctrl-C / SIGTERM. It knows an agent only through
``nnrl.agents.base.Agent``. A finished method leaves its results (``results/<method>.json``),
per-episode metrics and parameters, so a resumed run skips it.

Failure modes and what they leave:

* bad input found here (the MJCF, a run too large for the machine, a corrupt checkpoint, a
  folder that is not nnrl's): ``UsageError`` before anything is written;
* another process in the folder: ``FolderInUse`` (nnrl.training.run_folder.RunLock);
* a write that fails (disk full, file too large, read-only, permission): the ``OSError``
  propagates at once; every checkpoint already committed is intact, and ``--resume``
  continues from the last one;
* a signal: a checkpoint at the next chunk boundary, then an exit code (``EXIT_INTERRUPTED``);
  in the finishing phase (report, explanations) it stops at once, keeping what is written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nnrl import policy
from nnrl.analysis import report
from nnrl.training import devices, run_folder, scalar_log
from nnrl.agents import HParams, make_agent
from nnrl.training.checkpoint import CheckpointError, Checkpointer
from nnrl.training.config import Plan, UsageError, check_output_folder, config_to_json
from nnrl.envs import WheeledCartPole
from nnrl.episode_log import CHOSEN, RETURN
from nnrl.methods import METHODS

EXIT_INTERRUPTED = {2: 130, 15: 143}  # SIGINT, SIGTERM: the shell's 128 + signal
RECENT = 100  # episodes in the progress bar's recent mean
MEMORY_HEADROOM = 0.8  # share of the available memory a run may plan to use


class Runner:
  """Executes a :class:`nnrl.training.config.Plan`.

  Construction checks the input that needs the physics (the MJCF) and the machine (memory)
  and raises UsageError; it writes nothing. :meth:`run` takes the folder's lock and trains.
  """

  def __init__(self, plan: Plan, resuming: bool, command: str = "nnrl.train"):
    self.plan = plan
    self.resuming = resuming
    self.command = command
    cfg = plan.config
    try:
      self.env = WheeledCartPole(model=cfg.env_model, xml_path=cfg.mjcf, reset_noise=cfg.reset_noise)
    except (ValueError, FileNotFoundError) as error:
      raise UsageError(str(error).splitlines()[0]) from None
    self.agents = {m: make_agent(plan.agent_config, self.env, METHODS[m]) for m in cfg.methods}
    self.keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray([seed for _, seed in plan.run_labels()]))
    self.hparams = HParams(
        actor_lr=jnp.asarray([lr for lr, _ in plan.run_labels()], jnp.float32),
        critic_lr=jnp.full((plan.num_runs,), plan.critic_lr, jnp.float32),
        exponential_rate=jnp.full((plan.num_runs,), plan.exponential_rate, jnp.float32))
    self.layout = devices.run_layout(plan.num_runs)
    self._check_memory()
    # On several hosts every process runs the same program; only the first writes files.
    self.primary = jax.process_index() == 0
    # One evaluation program for every method (their acting networks share a structure).
    network = next(iter(self.agents.values())).network
    episode_length = plan.agent_config.episode_length
    self._evaluate = jax.jit(jax.vmap(
        lambda params, key: policy.evaluate(self.env, network, params, key, cfg.eval_episodes, episode_length)),
        compiler_options=devices.compiler_options())

  # -- checks ------------------------------------------------------------------------
  def _check_memory(self) -> None:
    """Refuses a run whose arrays would not fit in the memory this machine has free."""
    agent = next(iter(self.agents.values()))
    runs = self.layout.padded_runs
    size = lambda tree: sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))
    state_bytes = runs * size(jax.eval_shape(agent.init, self.keys[0], jax.tree.map(lambda x: x[0], self.hparams)))
    cfg = self.plan.agent_config
    env_bytes = size(jax.eval_shape(self.env.reset, self.keys[0]))
    # The chunk's outputs, the rollout buffers of a vectorised agent, and the evaluation's
    # parallel episodes; the state itself lives about four times (device, donated copy,
    # host copy, checkpoint buffer).
    chunk_bytes = runs * cfg.updates_per_chunk * 8 * 4
    rollout_bytes = runs * getattr(cfg, "batch_size", cfg.episode_length) * 32 * 4 * 3
    eval_bytes = runs * self.plan.config.eval_episodes * (env_bytes * 3 + cfg.episode_length * 40)
    needed = 4 * state_bytes + chunk_bytes + rollout_bytes + eval_bytes
    available = _available_memory()
    if available is not None and needed > MEMORY_HEADROOM * available:
      gib = lambda b: f"{b / 2**30:.1f} GiB"
      raise UsageError(
          f"this run needs about {gib(needed)} of memory ({self.plan.num_runs} runs x {cfg.episodes:,} episodes, "
          f"{self.plan.config.eval_episodes:,} evaluation episodes), more than the {gib(available)} available: "
          "lower --seeds, --episodes, --eval-episodes or the batch sizes")

  # -- helpers ------------------------------------------------------------------------
  def _checkpointer(self, method: str) -> Checkpointer:
    return Checkpointer(os.path.join(self.plan.out, "checkpoints", method))

  def _abstract_state(self, agent):
    """The structure of a checkpoint: the state of the real (unpadded) runs."""
    return jax.eval_shape(jax.vmap(agent.init), self.keys, self.hparams)

  def _tensorboard_dir(self, method: str, run: int) -> str:
    return os.path.join(self.plan.out, "tensorboard", method, f"run_{run}")

  def _restore(self, method: str):
    """(chunks done, state) of the method's last checkpoint, or None; UsageError if unreadable."""
    checkpointer = self._checkpointer(method)
    if checkpointer.latest_step() is None:
      return None
    try:
      return checkpointer.restore(self._abstract_state(self.agents[method]))
    except CheckpointError as error:
      raise UsageError(str(error)) from None

  # -- the folder ------------------------------------------------------------------------
  def _open_folder(self) -> run_folder.RunLock | None:
    """Creates (or checks) the run folder and takes its lock; writes config.json for a new run."""
    plan = self.plan
    if not self.primary:
      return None
    created = [] if self.resuming else _make_folders(plan.out)
    lock = run_folder.RunLock(plan.out)
    try:
      lock.acquire(self.command)
    except run_folder.FolderInUse:
      run_folder.remove_folders(created)
      raise
    except OSError as error:
      run_folder.remove_folders(created)
      raise UsageError(f"--out {plan.out!r}: cannot write there ({error.strerror})") from None
    try:
      if not self.resuming:
        # Checked again under the lock: another process may have written it meanwhile.
        if check_output_folder(plan.out, plan.config.overwrite):
          run_folder.clear_run(plan.out)
        config_file = os.path.join(plan.out, run_folder.CONFIG_FILE)
        run_folder.write_json_atomic(config_file, dict(config_to_json(plan.config), format=run_folder.FORMAT,
                                                       plan=self._plan_summary()))
    except BaseException:
      lock.release()
      if not os.path.exists(os.path.join(plan.out, run_folder.CONFIG_FILE)):
        with contextlib.suppress(OSError):
          os.remove(lock.path)
        run_folder.remove_folders(created)
      raise
    return lock

  def _plan_summary(self) -> dict:
    plan = self.plan
    return {"agent": plan.agent, "agent_config": dataclasses.asdict(plan.agent_config),
            "actor_lrs": list(plan.actor_lrs), "critic_lr": plan.critic_lr,
            "exponential_rate": plan.exponential_rate,
            "env": {"model": plan.config.env_model, "xml_path": self.env.xml_path,
                    "reset_noise": plan.config.reset_noise, "control_dt": self.env.dt,
                    "episode_length": plan.agent_config.episode_length},
            "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}

  # -- the run --------------------------------------------------------------------------
  def run(self, stop) -> int:
    """Trains every method and writes the report; returns the exit code.

    Args:
      stop: an object whose ``signal`` attribute becomes a signal number when the user asks
        to stop, and whose ``finishing`` attribute the runner sets before the report (the
        command line's signal handler, or a stand-in in tests).
    """
    lock = self._open_folder()
    try:
      return self._run(stop)
    finally:
      if lock is not None:
        lock.release()

  def _run(self, stop) -> int:
    plan = self.plan
    restored = {}
    if self.resuming:  # every checkpoint is read first: a corrupt one fails before any work
      for method in plan.config.methods:
        if not os.path.isfile(run_folder.results_path(plan.out, method)):
          restored[method] = self._restore(method)
      if not any(restored.values()) and len(restored) == len(plan.config.methods):
        print(f"{plan.out}: no checkpoint yet, starting from the beginning", file=sys.stderr)
    if self.primary:
      os.makedirs(os.path.join(plan.out, "results"), exist_ok=True)
    if self.layout.sharding is not None:
      padding = self.layout.padded_runs - plan.num_runs
      print(f"sharding {plan.num_runs} runs over {self.layout.num_devices} devices"
            + (f" (+{padding} padding run{'s' * (padding > 1)})" if padding else ""), file=sys.stderr)
    outcomes = {}
    for method in plan.config.methods:
      if os.path.isfile(run_folder.results_path(plan.out, method)):
        outcomes[method] = self._finished(method)
        print(f"{method}: already trained, kept", file=sys.stderr)
        continue
      outcome = self.train_method(method, stop, restored.get(method))
      if isinstance(outcome, int):
        return outcome
      outcomes[method] = outcome
    return self.finish(outcomes, stop)

  def train_method(self, method: str, stop, restored=None) -> MethodOutcome | int:
    """Trains one method on every run; returns its outcome, or an exit code."""
    plan, cfg = self.plan, self.plan.agent_config
    agent = self.agents[method]
    checkpointer = self._checkpointer(method)
    if restored is not None:
      chunks_done, state = restored
      saved = chunks_done
      print(f"{method}: resuming from checkpoint {chunks_done}", file=sys.stderr)
    else:
      chunks_done, state = 0, jax.jit(jax.vmap(agent.init))(self.keys, self.hparams)
      saved = None
    state = self.layout.place(state)

    start = time.perf_counter()
    chunk = jax.jit(self.layout.vmap(agent.run_chunk), donate_argnums=0, compiler_options=devices.compiler_options(),
                    **self.layout.jit_shardings).lower(state).compile()
    compile_s = time.perf_counter() - start

    view = self.layout.to_host(_HostView.of(state))
    log = _ScalarLog(self, method, view)
    bar = _progress(method, plan.num_runs * cfg.episodes, plan.config.progress)
    reported_bad: set[int] = set()
    run_s, steps_before = 0.0, view.env_steps.sum()
    while not view.finished(cfg.episodes) and chunks_done < agent.max_chunks:
      if stop.signal is not None:
        if saved != chunks_done:
          self._checkpoint(checkpointer, chunks_done, state, log, view)
        bar.close()
        print(f"interrupted: checkpoint {chunks_done} of {method} saved. Resume with:\n"
              f"  python -m nnrl.train --resume {plan.out}", file=sys.stderr)
        return EXIT_INTERRUPTED.get(stop.signal, 1)
      tick = time.perf_counter()
      state, metrics = chunk(state)
      view, metrics = self.layout.to_host((_HostView.of(state), metrics))  # waits for the chunk
      run_s += time.perf_counter() - tick
      chunks_done += 1
      log.add_updates(view.update, metrics)
      reported_bad |= self._report_nonfinite(method, view.nonfinite_update, reported_bad)
      bar.n = int(np.minimum(view.episodes, cfg.episodes).sum())
      bar.set_postfix(ret=f"{view.recent_return(cfg.episodes):.1f}",
                      steps_s=f"{(view.env_steps.sum() - steps_before) / run_s:,.0f}")
      if chunks_done % plan.config.checkpoint_every == 0:
        self._checkpoint(checkpointer, chunks_done, state, log, view)
        saved = chunks_done
    bar.close()
    if saved != chunks_done:
      self._checkpoint(checkpointer, chunks_done, state, log, view)
    steps = int(view.env_steps.sum() - steps_before)
    return self._finish_method(method, state, compile_s, run_s, steps)

  def _checkpoint(self, checkpointer: Checkpointer, step: int, state, log: "_ScalarLog", view) -> None:
    """The TensorBoard points of the interval, then the checkpoint that ends it (nnrl.training.scalar_log)."""
    host_state = self.layout.to_host(state)  # every process takes part in the gather
    if self.primary:
      log.flush(view)
      checkpointer.save(step, host_state)

  def _report_nonfinite(self, method, nonfinite_update: np.ndarray, already: set[int]) -> set[int]:
    bad = {i for i, u in enumerate(nonfinite_update) if u >= 0} - already
    for i in sorted(bad):
      print(f"\n{method} {self.plan.run_label(i)}: non-finite loss or parameters at update {nonfinite_update[i]}; "
            f"this run stopped at its last good parameters, the others go on", file=sys.stderr)
    return bad

  def _finish_method(self, method, state, compile_s, run_s, steps) -> MethodOutcome:
    plan = self.plan
    agent = self.agents[method]
    eval_keys = self.layout.place(jax.vmap(lambda k: jax.random.fold_in(k, 10**6))(self.keys))
    eval_returns = self.layout.to_host(self._evaluate(agent.acting_params(state), eval_keys))
    state = self.layout.to_host(state)
    outcome = MethodOutcome.of(state, plan.agent_config.episodes)
    acting = agent.acting_params(state)
    min_param = np.stack([x.reshape(x.shape[0], -1).min(axis=1) for x in jax.tree.leaves(acting)]).min(0)
    failed = [i for i, u in enumerate(state.nonfinite_update) if u >= 0]
    score = lambda i, value: None if i in failed else value
    results = {
        "method": method,
        "agent": plan.agent,
        "runs": [{"actor_lr": lr, "seed": seed} for lr, seed in plan.run_labels()],
        # A run that went non-finite has no score: its last episodes are not training.
        "training": [score(i, report.training_score(log[:c, RETURN]) if c else None)
                     for i, (log, c) in enumerate(zip(outcome.logs, outcome.counts))],
        "evaluation": [score(i, float(r.mean())) for i, r in enumerate(eval_returns)],
        "evaluation_returns": eval_returns.tolist(),
        "episodes": outcome.counts.tolist(),
        "env_steps": state.env_steps.tolist(),
        "min_actor_param_per_run": min_param.tolist(),
        "min_actor_param": float(min_param.min()),
        "failed_runs": [{"seed": plan.run_labels()[i][1], "actor_lr": plan.run_labels()[i][0],
                         "update": int(state.nonfinite_update[i])} for i in failed],
        "nonfinite_update": state.nonfinite_update.tolist(),
        "compile_s": compile_s,
        "train_s": run_s,
        "steps_per_s": steps / run_s if run_s else None,
    }
    if self.primary:
      run_folder.save_params(plan.out, method, agent.saved_params(state))
      os.makedirs(os.path.join(plan.out, "metrics"), exist_ok=True)
      report.write_episode_csv(os.path.join(plan.out, "metrics", f"{method}.csv"),
                               [log[:c] for log, c in zip(outcome.logs, outcome.counts)], plan.run_labels())
      run_folder.write_json_atomic(run_folder.results_path(plan.out, method), results)
    rate = f"{results['steps_per_s']:,.0f} env steps/s" if run_s else "no training left"
    print(f"{method}: compile {compile_s:.1f} s, train {run_s:.1f} s, {rate}, "
          f"min {'Q-network' if plan.agent == 'dqn' else 'actor'} param {results['min_actor_param']:.3g}",
          file=sys.stderr)
    return dataclasses.replace(outcome, results=results)

  def _finished(self, method: str) -> MethodOutcome:
    """The outcome of a method an earlier process finished: its results and final checkpoint."""
    with open(run_folder.results_path(self.plan.out, method)) as f:
      results = json.load(f)
    _, state = self._restore(method) or (None, None)
    if state is None:
      raise UsageError(f"{self.plan.out!r}: {method} is finished but its checkpoint is missing")
    return dataclasses.replace(MethodOutcome.of(state, self.plan.agent_config.episodes), results=results)

  def finish(self, outcomes: dict[str, MethodOutcome], stop) -> int:
    """Writes the table and figure for every method, then the explanations."""
    plan = self.plan
    if not self.primary:
      return 0
    stop.finishing = True
    redo = f"python -m nnrl.train --resume {plan.out}"
    try:
      if plan.config.sweep:
        table_results, curves = {}, {}
        for method, outcome in outcomes.items():
          for lr in plan.actor_lrs:
            idx = [i for i, (l, _) in enumerate(plan.run_labels()) if l == lr]
            key = f"{method} (actor lr {lr:g})"
            table_results[key] = report.select_runs(outcome.results, idx)
            curves[key] = outcome.curves(idx)
      else:
        table_results = {m: o.results for m, o in outcomes.items()}
        curves = {m: o.curves() for m, o in outcomes.items()}
      markdown = report.write_table(plan.out, table_results, preset=plan.config.preset)
      # A DQN logs the share of its greedy actions where PPO logs the chosen action's probability.
      chosen = "share of greedy actions" if plan.agent == "dqn" else "probability of the chosen action"
      report.plot_training(os.path.join(plan.out, "training.png"), curves, chosen_label=chosen)
      # The explanations, then the videos: each can be redone on its own afterwards, so from
      # here on an interruption names those commands (their modules load inside the steps).
      def explain():
        from nnrl.analysis.explain import explain_run
        explain_run(plan.out, methods=list(outcomes))

      def render():
        from nnrl.video.render import render_run
        render_run(plan.out, methods=list(outcomes), env=self.env)

      finishing = [(name, work) for name, work, wanted in (("explain", explain, plan.config.explain),
                                                           ("render", render, plan.config.render))
                   if wanted and not plan.config.sweep]
      redo_from = lambda step: " && ".join(f"python -m nnrl.{later} {plan.out}" for later, _ in finishing[step:])
      redo = redo_from(0) or redo
      print("\n" + markdown)
      for step, (name, work) in enumerate(finishing):
        redo = redo_from(step)
        try:
          work()
        except (KeyboardInterrupt, OSError):
          raise
        except Exception as error:  # training outputs are written: keep them, say what failed
          print(f"nnrl.train: {name} failed ({type(error).__name__}: {error}); the training outputs are "
                f"complete, redo what is left with: {redo}", file=sys.stderr)
          return 1
        if stop.signal is not None and step + 1 < len(finishing):
          # A signal arrived but its KeyboardInterrupt was lost (raised inside a finaliser,
          # which Python only reports): stop before what is left, as it asked.
          redo = redo_from(step + 1)
          raise KeyboardInterrupt
    except KeyboardInterrupt:
      print(f"\ninterrupted while writing the report; the training outputs are kept. Finish with:\n  {redo}",
            file=sys.stderr)
      return EXIT_INTERRUPTED.get(stop.signal or 2, 130)
    print(f"outputs in {plan.out}/", file=sys.stderr)
    return 0


@dataclasses.dataclass(frozen=True)
class MethodOutcome:
  """A trained method, in memory: its per-episode logs and its results.

  Attributes:
    logs: [R, E, 4] episode logs (rows past a run's count are 0).
    counts: [R] logged episodes per run.
    results: what ``results/<method>.json`` holds.
  """

  logs: np.ndarray
  counts: np.ndarray
  results: dict | None = None

  @classmethod
  def of(cls, state, episodes: int) -> "MethodOutcome":
    return cls(np.asarray(state.episode_log), np.minimum(np.asarray(state.episodes), episodes))

  def curves(self, runs: list[int] | None = None) -> np.ndarray:
    """[R, E, 4] the logs of ``runs`` (default all), cut to the fewest episodes among them."""
    runs = list(range(len(self.counts))) if runs is None else runs
    shortest = int(min(self.counts[i] for i in runs))
    return self.logs[runs, :shortest]


class _HostView(NamedTuple):
  """What the host loop reads after each chunk (leaves [R, ...])."""

  episodes: Any
  nonfinite_update: Any
  update: Any
  env_steps: Any
  episode_log: Any  # [R, episodes, 4]

  @classmethod
  def of(cls, state) -> "_HostView":
    return cls(state.episodes, state.nonfinite_update, state.update, state.env_steps, state.episode_log)

  def finished(self, target: int) -> bool:
    return bool(((self.episodes >= target) | (self.nonfinite_update >= 0)).all())

  def recent_return(self, target: int) -> float:
    counts = np.minimum(self.episodes, target)
    recent = [self.episode_log[i, max(0, n - RECENT):n, RETURN].mean() for i, n in enumerate(counts) if n]
    return float(np.mean(recent)) if recent else float("nan")


class _ScalarLog:
  """TensorBoard points of one method, written at each checkpoint (nnrl.training.scalar_log)."""

  def __init__(self, runner: Runner, method: str, view: _HostView):
    self.folders = [runner._tensorboard_dir(method, i) for i in range(runner.plan.num_runs)]
    self.enabled = runner.primary
    self.first_update = view.update.copy()
    self.logged_episodes = np.minimum(view.episodes, runner.plan.agent_config.episodes)
    self.points: list[list] = [[] for _ in self.folders]
    if self.enabled:  # points past the checkpoint being resumed belong to no checkpoint
      for folder, update in zip(self.folders, self.first_update):
        scalar_log.drop_from(folder, int(update))

  def add_updates(self, last_update: np.ndarray, metrics) -> None:
    """A chunk's applied updates (metrics leaves [R, U])."""
    names = [n for n in metrics._fields if n != "applied"]
    for i, points in enumerate(self.points):
      count = len(metrics.applied[i])
      for j, update in enumerate(last_update[i] - count + np.arange(count)):
        if metrics.applied[i, j]:
          points.extend((f"update/{n}", int(update), float(getattr(metrics, n)[i, j])) for n in names)

  def flush(self, view: _HostView) -> None:
    """Writes the points since the last flush, the episodes' too; call before a checkpoint."""
    if not self.enabled:
      return
    episodes = np.minimum(view.episodes, view.episode_log.shape[1])
    for i, folder in enumerate(self.folders):
      log = view.episode_log[i]
      for episode in range(self.logged_episodes[i], episodes[i]):
        self.points[i].append(("episode/return", episode, log[episode, RETURN]))
        self.points[i].append(("episode/chosen_action_probability", episode, log[episode, CHOSEN]))
      scalar_log.write_points(folder, int(self.first_update[i]), self.points[i])
    self.first_update, self.logged_episodes = view.update.copy(), episodes
    self.points = [[] for _ in self.folders]


def _available_memory() -> int | None:
  """Bytes of memory available to a new allocation (Linux MemAvailable), or None if unknown."""
  try:
    with open("/proc/meminfo") as f:
      for line in f:
        if line.startswith("MemAvailable:"):
          return int(line.split()[1]) * 1024
  except OSError:
    pass
  return None


def _make_folders(path: str) -> list[str]:
  try:
    return run_folder.make_folders(path)
  except OSError as error:
    raise UsageError(f"--out {path!r} cannot be created: {error.strerror}"
                     + (f" ({error.filename})" if error.filename and error.filename != path else "")) from None


class _NoBar:
  n = 0

  def set_postfix(self, **kwargs):
    del kwargs

  def close(self):
    pass


def _progress(method: str, total: int, enabled: bool):
  if not enabled:
    return _NoBar()
  import tqdm
  tqdm.tqdm.monitor_interval = 0  # no monitor thread: the host loop is the only thread
  return tqdm.tqdm(total=total, desc=method, unit="ep", dynamic_ncols=True, mininterval=0.5)
