"""Runs a validated training plan: methods one after another, chunk by chunk, any agent.

The host loop here runs each method's jitted, vmapped chunk program (``agent.run_chunk``,
``nnrl.agents``), and between chunks only reports progress, collects TensorBoard points
(``nnrl.training.scalar_log.PointBuffer``), writes checkpoints, and honours Ctrl-C / SIGTERM.
It calls an agent only through ``nnrl.agents.base.Agent`` and reads its state only through
``RunStatus``; it builds one with ``nnrl.agents.make_agent`` from the plan's agent config. A
finished method leaves its results (``results/<method>.json``, ``nnrl.training.outcome``),
per-episode metrics and parameters, so a resumed run skips it. :meth:`Runner.train` returns the
methods' outcomes to its caller, which writes the table, the figure, the explanations and the
videos while the folder is still held (``nnrl.experiment``): training knows nothing of them.

Failure modes and what they leave:

* bad input found here (the MJCF, a run too large for the machine, a corrupt checkpoint, a
  folder that is not nnrl's): ``UsageError`` before anything is written;
* another process in the folder: ``FolderInUse`` (nnrl.runs.run_folder.RunLock);
* a write that fails (disk full, file too large, read-only, permission): the ``OSError``
  propagates at once; every checkpoint already committed is intact, and ``--resume``
  continues from the last one;
* a signal: a checkpoint at the next chunk boundary, then an exit code
  (``nnrl.runs.exit_codes.interrupted_by``); in the finishing phase after training (report,
  explanations, videos: ``nnrl.experiment``) it stops at once, keeping what is written.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nnrl import policy
from nnrl.agents import HParams, make_agent
from nnrl.compile_options import run_once_compiler_options
from nnrl.episode_log import RETURN
from nnrl.methods import METHODS
from nnrl.runs import record, run_folder
from nnrl.runs.exit_codes import interrupted_by
from nnrl.runs.metrics import metrics_path, write_episode_csv
from nnrl.settings.config import Plan, UsageError
from nnrl.settings.envs import make_env
from nnrl.training import devices, output
from nnrl.training.checkpoint import CheckpointError, Checkpointer
from nnrl.training.memory import check_memory
from nnrl.training.outcome import MethodOutcome, method_results
from nnrl.training.scalar_log import PointBuffer
from nnrl.training.teacher import agreement_program, load_teacher

RECENT = 100  # episodes in the progress bar's recent mean


class Runner:
  """Executes a :class:`nnrl.settings.config.Plan`.

  Construction checks the input that needs the physics (the MJCF) and the machine (memory)
  and raises UsageError; it writes nothing. :meth:`holding_folder` takes the folder's lock,
  and :meth:`train`, inside it, trains.
  """

  def __init__(self, plan: Plan, resuming: bool):
    self.plan = plan
    self.resuming = resuming
    cfg = plan.config
    try:
      self.env = make_env(plan.env)
    except (ValueError, FileNotFoundError) as error:
      raise UsageError(str(error).splitlines()[0]) from None
    self.agents = {m: make_agent(plan.agent_config, self.env, METHODS[m], plan.distillation) for m in cfg.methods}
    self.keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray([seed for _, seed in plan.run_labels()]))
    self.hparams = HParams(
        actor_lr=jnp.asarray([lr for lr, _ in plan.run_labels()], jnp.float32),
        critic_lr=jnp.full((plan.num_runs,), plan.critic_lr, jnp.float32),
        exponential_rate=jnp.full((plan.num_runs,), plan.exponential_rate, jnp.float32))
    # The teacher's parameters are data of the training state, [R, ...] like the keys.
    self.teacher = load_teacher(plan, next(iter(self.agents.values())).network, self.env.observation_size)
    self.init_args = (self.keys, self.hparams) + (() if self.teacher is None else (self.teacher.teacher,))
    self.layout = devices.run_layout(plan.num_runs)
    check_memory(next(iter(self.agents.values())), self.env, self.keys[0],
                 jax.tree.map(lambda x: x[0], self.hparams), self.layout.padded_runs, plan)
    # On several hosts every process runs the same program; only the first writes files.
    self.primary = jax.process_index() == 0
    # One evaluation program for every method (their acting networks share a structure).
    network = next(iter(self.agents.values())).network
    episode_length = plan.agent_config.episode_length
    self._programs: dict[str, tuple[str, Any]] = {}  # module text digest -> (method that compiled it, program)
    self._evaluate = jax.jit(jax.vmap(
        lambda params, key: policy.evaluate(self.env, network, params, key, cfg.eval_episodes, episode_length)),
        compiler_options=devices.compiler_options())

  # -- helpers ------------------------------------------------------------------------
  def _compile(self, method: str, lowered) -> tuple[Any, str | None]:
    """(the compiled chunk program, the method that compiled it if an earlier one did).

    Methods whose chunk programs are the same program are compiled once: csga-kaiming and
    csga-xavier differ only in their initial parameters, which are the program's data, not its
    code, so the default command and every study cell with both compiled the same program twice
    (15-60 s each here). The key is the lowered module's full text (constants included), so
    only an identical program is shared, and running the same executable on the same state gives
    the same bits. Deliberately not JAX's persistent compilation cache, which would do this on
    disk: it writes entries in place, so a process killed mid-write leaves an entry that every
    later run warns about and recompiles (tests/conftest.py).
    """
    key = hashlib.sha256(lowered.as_text().encode()).hexdigest()
    if key in self._programs:
      compiled_by, program = self._programs[key]
      return program, compiled_by
    program = lowered.compile()
    self._programs[key] = (method, program)
    return program, None

  def _checkpointer(self, method: str) -> Checkpointer:
    return Checkpointer(os.path.join(self.plan.out, "checkpoints", method))

  def _abstract_state(self, agent):
    """The structure of a checkpoint: the state of the real (unpadded) runs."""
    return jax.eval_shape(jax.vmap(agent.init), *self.init_args)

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
    """The run folder, locked (nnrl.training.output.open_folder); None in a process that does not write."""
    return output.open_folder(self.plan, self.resuming, self._plan_summary()) if self.primary else None

  def _plan_summary(self) -> dict:
    plan = self.plan
    return {**record.plan_record(plan),
            "env": record.env_record(plan.env, self.env),
            "jax": jax.__version__, "devices": [str(d) for d in jax.devices()],
            **({} if self.teacher is None else {"teacher": self.teacher.record})}

  @contextlib.contextmanager
  def holding_folder(self):
    """Holds the run folder, locked, for the block (nnrl.training.output.open_folder); releases it after.

    Everything written into the folder, training and whatever follows it, belongs inside the block.
    """
    lock = self._open_folder()
    try:
      yield
    finally:
      if lock is not None:
        lock.release()

  # -- the run --------------------------------------------------------------------------
  def train(self, stop) -> dict[str, MethodOutcome] | int:
    """Trains every method not yet finished; returns ``{method: outcome}``, or an exit code if stopped.

    Call it inside :meth:`holding_folder`. Methods an earlier process finished are read back.

    Args:
      stop: an object whose ``signal`` attribute becomes a signal number when the user asks
        to stop (the command line's signal handler, or a stand-in in tests).
    """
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
    return outcomes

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
      chunks_done, state = 0, jax.jit(jax.vmap(agent.init), compiler_options=run_once_compiler_options())(
          *self.init_args)
      saved = None
    state = self.layout.place(state)

    start = time.perf_counter()
    chunk, shared_with = self._compile(method, jax.jit(
        self.layout.vmap(agent.run_chunk), donate_argnums=0, compiler_options=devices.compiler_options(),
        **self.layout.jit_shardings).lower(state))
    compile_s = time.perf_counter() - start
    if shared_with is not None:
      print(f"{method}: the chunk program of {shared_with}, compiled once", file=sys.stderr)

    view = self.layout.to_host(_HostView.of(state))
    log = PointBuffer([self._tensorboard_dir(method, i) for i in range(plan.num_runs)], self.primary,
                      view.update, view.episodes, cfg.episodes)
    bar = _progress(method, plan.num_runs * cfg.episodes, plan.config.progress)
    reported_bad: set[int] = set()
    run_s, steps_before = 0.0, view.env_steps.sum()
    while not view.finished(cfg.episodes) and chunks_done < agent.config.max_chunks:
      if stop.signal is not None:
        if saved != chunks_done:
          self._checkpoint(checkpointer, chunks_done, state, log, view)
        bar.close()
        print(f"interrupted: checkpoint {chunks_done} of {method} saved. Resume with:\n"
              f"  python -m nnrl.train --resume {plan.out}", file=sys.stderr)
        return interrupted_by(stop.signal, otherwise=1)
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

  def _checkpoint(self, checkpointer: Checkpointer, step: int, state, log: PointBuffer, view) -> None:
    """The TensorBoard points of the interval, then the checkpoint that ends it (nnrl.training.scalar_log)."""
    host_state = self.layout.to_host(state)  # every process takes part in the gather
    if self.primary:
      log.flush(view.update, view.episodes, view.episode_log)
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
    distillation = self._agreement(agent, state, eval_keys) if self.teacher is not None else None
    state = self.layout.to_host(state)
    outcome = MethodOutcome.of(state, plan.agent_config.episodes)
    results = method_results(plan, method, state, agent.acting_params(state), outcome, eval_returns,
                             compile_s, run_s, steps, distillation)
    if self.primary:
      run_folder.save_params(plan.out, method, agent.saved_params(state))
      os.makedirs(os.path.join(plan.out, "metrics"), exist_ok=True)
      write_episode_csv(metrics_path(plan.out, method), outcome.run_logs(), plan.run_labels())
      run_folder.write_json_atomic(run_folder.results_path(plan.out, method), results)
    rate = f"{results['steps_per_s']:,.0f} env steps/s" if run_s else "no training left"
    agreement = "" if distillation is None else (
        f", greedy agreement with the teacher {np.mean(distillation['agreement_student_states']):.3f} (on its own "
        f"states), {np.mean(distillation['agreement_teacher_states']):.3f} (on the teacher's)")
    print(f"{method}: compile {compile_s:.1f} s, train {run_s:.1f} s, {rate}, "
          f"min {METHODS[method].network_name} param {results['min_actor_param']:.3g}{agreement}",
          file=sys.stderr)
    return dataclasses.replace(outcome, results=results)

  def _agreement(self, agent, state, eval_keys) -> dict:
    """results/<method>.json's "distillation": each run's greedy agreement with its teacher."""
    agree = agreement_program(self.env, agent.network, self.plan.config.eval_episodes,
                              self.plan.agent_config.episode_length)
    on_student, on_teacher = self.layout.to_host(agree(agent.acting_params(state), state.teacher.params, eval_keys))
    return {**self.teacher.record, "agreement_student_states": np.asarray(on_student).tolist(),
            "agreement_teacher_states": np.asarray(on_teacher).tolist()}

  def _finished(self, method: str) -> MethodOutcome:
    """The outcome of a method an earlier process finished: its results and final checkpoint."""
    with open(run_folder.results_path(self.plan.out, method)) as f:
      results = json.load(f)
    _, state = self._restore(method) or (None, None)
    if state is None:
      raise UsageError(f"{self.plan.out!r}: {method} is finished but its checkpoint is missing")
    return dataclasses.replace(MethodOutcome.of(state, self.plan.agent_config.episodes), results=results)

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
