"""Runs a validated training plan: methods one after another, chunk by chunk.

The host loop here runs each method's jitted, vmapped chunk program, and
between chunks only reports progress, writes TensorBoard scalars and
checkpoints, and honours Ctrl-C / SIGTERM. A finished method leaves its
results (``results/<method>.json``), per-episode metrics and parameters, so a
resumed run skips it.
"""

import dataclasses
import json
import os
import shutil
import sys
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nnrl import artifacts, devices, report
from nnrl.checkpoint import CheckpointError, Checkpointer
from nnrl.envs import WheeledCartPole, wrap_for_training
from nnrl.evaluate import evaluate
from nnrl.methods import METHODS
from nnrl.ppo import HParams, make_train
from nnrl.train import Plan, UsageError, config_to_json

EXIT_INTERRUPTED = {2: 130, 15: 143}  # SIGINT, SIGTERM: the shell's 128 + signal
RECENT = 100  # episodes in the progress bar's recent mean


class Runner:
  """Executes a :class:`nnrl.train.Plan`. Construction checks the input that
  needs the physics (MJCF) and the checkpoints; it raises UsageError."""

  def __init__(self, plan: Plan, resuming: bool):
    self.plan = plan
    self.resuming = resuming
    cfg = plan.config
    try:
      self.env = WheeledCartPole(model=cfg.env_model, xml_path=cfg.mjcf, reset_noise=cfg.reset_noise)
    except (ValueError, FileNotFoundError) as error:
      raise UsageError(str(error).splitlines()[0]) from None
    self.train_env = wrap_for_training(self.env, plan.ppo.episode_length)
    self.trainers = {m: make_train(plan.ppo, self.train_env, METHODS[m]) for m in cfg.methods}
    self.keys = jnp.stack([jax.random.PRNGKey(seed) for _, seed in plan.run_labels()])
    self.hparams = HParams(
        actor_lr=jnp.asarray([lr for lr, _ in plan.run_labels()], jnp.float32),
        critic_lr=jnp.full((plan.num_runs,), plan.critic_lr, jnp.float32),
        exponential_rate=jnp.full((plan.num_runs,), plan.exponential_rate, jnp.float32))
    self.layout = devices.run_layout(plan.num_runs)
    # On several hosts every process runs the same program; only the first writes files.
    self.primary = jax.process_index() == 0
    # One evaluation program for every method (their actors share a structure).
    self._evaluate = jax.jit(jax.vmap(
        lambda params, key: evaluate(self.env, params, key, cfg.eval_episodes, plan.ppo.episode_length)),
        compiler_options=devices.compiler_options())
    self.restored: dict[str, tuple[int, Any]] = {}
    if resuming:  # read every checkpoint now: a corrupt one must fail before any work
      for method, trainer in self.trainers.items():
        ckpt = self._checkpointer(method)
        if not os.path.isfile(artifacts.results_path(plan.out, method)) and ckpt.latest_step() is not None:
          try:
            self.restored[method] = ckpt.restore(self._abstract_state(trainer))
          except CheckpointError as error:
            raise UsageError(str(error)) from None

  # -- helpers ------------------------------------------------------------------------
  def _checkpointer(self, method: str) -> Checkpointer:
    return Checkpointer(os.path.join(self.plan.out, "checkpoints", method))

  def _abstract_state(self, trainer):
    """The structure of a checkpoint: the state of the real (unpadded) runs."""
    return jax.eval_shape(jax.vmap(trainer.init), self.keys, self.hparams)

  def _label(self, index: int) -> str:
    lr, seed = self.plan.run_labels()[index]
    return f"seed {seed}" + (f" (actor lr {lr:g})" if self.plan.config.sweep else "")

  # -- the run --------------------------------------------------------------------------
  def run(self, stop) -> int:
    plan = self.plan
    if not self.resuming and self.primary:
      if plan.config.overwrite and os.path.isdir(plan.out):
        shutil.rmtree(plan.out)
      os.makedirs(plan.out, exist_ok=True)
      artifacts.write_json_atomic(os.path.join(plan.out, artifacts.CONFIG_FILE),
                         dict(config_to_json(plan.config), plan=self._plan_summary()))
    os.makedirs(os.path.join(plan.out, "results"), exist_ok=True)
    if self.layout.sharding is not None:
      padding = self.layout.padded_runs - plan.num_runs
      print(f"sharding {plan.num_runs} runs over {self.layout.num_devices} devices"
            + (f" (+{padding} padding run{'s' * (padding > 1)})" if padding else ""), file=sys.stderr)
    results = {}
    for method in plan.config.methods:
      path = artifacts.results_path(plan.out, method)
      if os.path.isfile(path):
        with open(path) as f:
          results[method] = json.load(f)
        print(f"{method}: already trained, kept", file=sys.stderr)
        continue
      outcome = self.train_method(method, stop)
      if isinstance(outcome, int):
        return outcome
      results[method] = outcome
    return self.finish(results)

  def _plan_summary(self) -> dict:
    ppo = self.plan.ppo
    return {"ppo": dataclasses.asdict(ppo), "actor_lrs": list(self.plan.actor_lrs),
            "critic_lr": self.plan.critic_lr, "exponential_rate": self.plan.exponential_rate,
            "env": {"model": self.plan.config.env_model, "xml_path": self.env.xml_path,
                    "reset_noise": self.plan.config.reset_noise, "control_dt": self.env.dt},
            "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}

  def train_method(self, method: str, stop) -> dict | int:
    """Trains one method on every run; returns its results, or an exit code."""
    plan, ppo = self.plan, self.plan.ppo
    trainer = self.trainers[method]
    checkpointer = self._checkpointer(method)
    if method in self.restored:
      chunks_done, state = self.restored.pop(method)
      saved = chunks_done
      print(f"{method}: resuming from checkpoint {chunks_done}", file=sys.stderr)
    else:
      chunks_done, state = 0, jax.jit(jax.vmap(trainer.init))(self.keys, self.hparams)
      saved = None
    state = self.layout.place(state)

    start = time.perf_counter()
    chunk = jax.jit(jax.vmap(trainer.run_chunk), donate_argnums=0, compiler_options=devices.compiler_options(),
                    **self.layout.jit_shardings).lower(state).compile()
    compile_s = time.perf_counter() - start

    from tensorboardX import SummaryWriter  # imported late: it is slow to import
    writers = [SummaryWriter(os.path.join(plan.out, "tensorboard", method, f"run_{i}"), write_to_disk=self.primary)
               for i in range(plan.num_runs)]
    bar = _progress(method, plan.num_runs * ppo.episodes, plan.config.progress)
    reported_bad: set[int] = set()
    run_s, steps_done = 0.0, 0
    view = self.layout.to_host(_HostView.of(state))
    while not view.finished(ppo.episodes) and chunks_done < ppo.max_chunks:
      if stop.signal is not None:
        if saved != chunks_done:
          checkpointer.save(chunks_done, self.layout.to_host(state))
        bar.close()
        print(f"interrupted: checkpoint {chunks_done} of {method} saved. Resume with:\n"
              f"  python -m nnrl.train --resume {plan.out}", file=sys.stderr)
        return EXIT_INTERRUPTED.get(stop.signal, 1)
      tick = time.perf_counter()
      state, metrics = chunk(state)
      view, metrics = self.layout.to_host((_HostView.of(state), metrics))  # waits for the chunk
      run_s += time.perf_counter() - tick
      chunks_done += 1
      steps_done += plan.num_runs * ppo.batch_size * ppo.updates_per_chunk
      _log_losses(writers, view.update, metrics)
      reported_bad |= self._report_nonfinite(method, view.nonfinite_update, reported_bad)
      bar.n = int(np.minimum(view.episodes, ppo.episodes).sum())
      bar.set_postfix(ret=f"{view.recent_return(ppo.episodes):.1f}", steps_s=f"{steps_done / run_s:,.0f}")
      if chunks_done % plan.config.checkpoint_every == 0:
        checkpointer.save(chunks_done, self.layout.to_host(state))
        saved = chunks_done
    bar.close()
    if saved != chunks_done:
      checkpointer.save(chunks_done, self.layout.to_host(state))
    return self._finish_method(method, state, writers, compile_s, run_s, steps_done)

  def _report_nonfinite(self, method, nonfinite_update: np.ndarray, already: set[int]) -> set[int]:
    bad = {i for i, u in enumerate(nonfinite_update) if u >= 0} - already
    for i in sorted(bad):
      print(f"\n{method} {self._label(i)}: non-finite loss or parameters at update {nonfinite_update[i]}; this run "
            f"stopped at its last good parameters, the others go on", file=sys.stderr)
    return bad

  def _finish_method(self, method, state, writers, compile_s, run_s, steps_done) -> dict:
    plan = self.plan
    n = plan.ppo.episodes
    eval_keys = self.layout.place(jax.vmap(lambda k: jax.random.fold_in(k, 10**6))(self.keys))
    eval_returns = self.layout.to_host(self._evaluate(state.actor_params, eval_keys))
    state = self.layout.to_host(state)
    logs = state.episode_log  # [R, n, 4]
    counts = np.minimum(state.episodes, n)
    min_param = np.stack([x.reshape(x.shape[0], -1).min(axis=1) for x in jax.tree.leaves(state.actor_params)]).min(0)
    os.makedirs(os.path.join(plan.out, "metrics"), exist_ok=True)
    if self.primary:
      report.write_episode_csv(os.path.join(plan.out, "metrics", f"{method}.csv"),
                               [log[:c] for log, c in zip(logs, counts)], plan.run_labels())
    for i, writer in enumerate(writers):
      for episode in range(counts[i]):
        writer.add_scalar("episode/return", float(logs[i, episode, 0]), episode)
        writer.add_scalar("episode/chosen_action_probability", float(logs[i, episode, 2]), episode)
      writer.close()
    artifacts.save_params(plan.out, method, {"actor": state.actor_params, "critic": state.critic_params})
    failed = [i for i, u in enumerate(state.nonfinite_update) if u >= 0]
    results = {
        "method": method,
        "runs": [{"actor_lr": lr, "seed": seed} for lr, seed in plan.run_labels()],
        "training": [report.training_score(log[:c, 0]) if c else float("nan") for log, c in zip(logs, counts)],
        "evaluation": eval_returns.mean(1).tolist(),
        "evaluation_returns": eval_returns.tolist(),
        "episodes": counts.tolist(),
        "env_steps": state.env_steps.tolist(),
        "min_actor_param_per_run": min_param.tolist(),
        "min_actor_param": float(min_param.min()),
        "failed_seeds": failed,
        "nonfinite_update": state.nonfinite_update.tolist(),
        "compile_s": compile_s,
        "train_s": run_s,
        "steps_per_s": steps_done / run_s if run_s else float("nan"),
    }
    if self.primary:
      artifacts.write_json_atomic(artifacts.results_path(plan.out, method), results)
    print(f"{method}: compile {compile_s:.1f} s, train {run_s:.1f} s, {results['steps_per_s']:,.0f} env steps/s, "
          f"min actor param {results['min_actor_param']:.3g}", file=sys.stderr)
    return results

  def finish(self, results: dict) -> int:
    """Writes the table and figure for every method, then the explanations."""
    plan = self.plan
    if not self.primary:
      return 0
    if plan.config.sweep:
      table_results, curves = {}, {}
      for method, r in results.items():
        logs = _load_logs(plan.out, method, plan.num_runs)
        for lr in plan.actor_lrs:
          idx = [i for i, (l, _) in enumerate(plan.run_labels()) if l == lr]
          key = f"{method} (actor lr {lr:g})"
          table_results[key] = _select(r, idx)
          curves[key] = logs[idx]
    else:
      table_results = results
      curves = {m: _load_logs(plan.out, m, plan.num_runs) for m in results}
    markdown = report.write_table(plan.out, table_results)
    report.plot_training(os.path.join(plan.out, "training.png"), curves)
    print("\n" + markdown)
    if plan.config.explain and not plan.config.sweep:
      from nnrl.explain import explain_run
      try:
        explain_run(plan.out, methods=list(results))
      except Exception as error:  # training outputs are written: keep them, say what failed
        print(f"nnrl.train: explain failed ({type(error).__name__}: {error}); the training outputs are "
              f"complete, rerun it with: python -m nnrl.explain {plan.out}", file=sys.stderr)
        return 1
    print(f"outputs in {plan.out}/", file=sys.stderr)
    return 0


class _HostView(NamedTuple):
  """What the host loop reads after each chunk (leaves [R, ...])."""

  episodes: Any
  nonfinite_update: Any
  update: Any
  returns: Any  # [R, episodes] the episode log's returns

  @classmethod
  def of(cls, state) -> "_HostView":
    return cls(state.episodes, state.nonfinite_update, state.update, state.episode_log[..., 0])

  def finished(self, target: int) -> bool:
    return bool(((self.episodes >= target) | (self.nonfinite_update >= 0)).all())

  def recent_return(self, target: int) -> float:
    counts = np.minimum(self.episodes, target)
    recent = [self.returns[i, max(0, n - RECENT):n].mean() for i, n in enumerate(counts) if n]
    return float(np.mean(recent)) if recent else float("nan")


def _log_losses(writers, last_update: np.ndarray, metrics) -> None:
  """TensorBoard scalars of a chunk's applied updates (metrics leaves [R, U])."""
  for i, writer in enumerate(writers):
    count = len(metrics.actor_loss[i])
    for j, update in enumerate(last_update[i] - count + np.arange(count)):
      if metrics.applied[i, j]:
        for name in ("actor_loss", "critic_loss", "entropy", "approx_kl"):
          writer.add_scalar(f"update/{name}", float(getattr(metrics, name)[i, j]), int(update))


def _select(results: dict, idx: list[int]) -> dict:
  out = dict(results)
  for key in ("training", "evaluation", "min_actor_param_per_run"):
    out[key] = [results[key][i] for i in idx]
  out["min_actor_param"] = min(out["min_actor_param_per_run"])
  out["failed_seeds"] = [i for i in results["failed_seeds"] if i in idx]
  return out


def _load_logs(run_dir: str, method: str, num_runs: int) -> np.ndarray:
  """Per-episode metrics of a finished method from its CSV: [R, E, 4] (E = fewest episodes)."""
  data = np.loadtxt(os.path.join(run_dir, "metrics", f"{method}.csv"), delimiter=",", skiprows=1, ndmin=2)
  runs = [data[data[:, 0] == i][:, 4:] for i in range(num_runs)]
  shortest = min(len(r) for r in runs)
  return np.stack([r[:shortest] for r in runs])


class _NoBar:
  n = 0

  def set_postfix(self, **kwargs):
    del kwargs

  def close(self):
    pass


def _progress(method: str, total: int, enabled: bool):
  if not enabled:
    return _NoBar()
  from tqdm import tqdm
  return tqdm(total=total, desc=method, unit="ep", dynamic_ncols=True, mininterval=0.5)
