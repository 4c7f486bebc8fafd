"""``python -m nnrl.explain RUN_DIR``: the explanations of a finished run's trained agents.

The command line only: it checks the request, takes the run folder's lock and calls
:func:`nnrl.analysis.explain.explain_run`, which writes ``RUN_DIR/explain/`` (the paper's
Figures 2 and 3 and the interpretability numbers; see that module).

Exit codes: 0 done; 2 bad input (one line, nothing written); 74 a write failed; 75 the run
folder is in use by another process; 130 interrupted.
"""

import argparse
import os
import sys

import numpy as np

from nnrl.analysis.explain import INPUT_LR, INPUT_STEPS, explain_run
from nnrl.training import run_folder


class _Parser(argparse.ArgumentParser):
  """argparse, with a malformed command line reported as one line (exit code 2)."""

  def error(self, message):
    self.exit(2, f"nnrl.explain: error: {message} (see python -m nnrl.explain --help)\n")


def _positive(kind):
  def parse(text):
    value = kind(text)
    if not (np.isfinite(value) and value > 0):
      raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value
  return parse


def main(argv=None) -> int:
  parser = _Parser(
      prog="python -m nnrl.explain",
      description="Part-based representation (Figure 2), input optimisation (Figure 3) and "
                  "cancellation numbers of the trained actors of an nnrl run.")
  parser.add_argument("run_dir", help="the run folder, e.g. runs/<name>")
  parser.add_argument("--out", default=None, help="output folder (default: RUN_DIR/explain)")
  parser.add_argument("--methods", nargs="+", default=None, help="methods to analyse (default: all)")
  parser.add_argument("--seed", type=int, default=0, help="seed whose actor the figures show")
  parser.add_argument("--episodes", type=_positive(int), default=16, help="greedy rollout episodes per actor")
  parser.add_argument("--steps", type=_positive(int), default=INPUT_STEPS, help="input optimisation SGD steps")
  parser.add_argument("--lr", type=_positive(float), default=INPUT_LR, help="input optimisation learning rate")
  args = parser.parse_args(argv)

  def refuse(message: str, code: int = 2) -> int:
    print(f"nnrl.explain: error: {message}", file=sys.stderr)
    return code

  try:
    config = run_folder.load_config(args.run_dir)
  except (OSError, ValueError) as error:
    return refuse(str(error))
  try:
    run_folder.RunLock(args.run_dir).check_free()  # a run still training there: refuse at once
  except run_folder.FolderInUse as error:
    return refuse(str(error), 75)
  if "methods" not in config:
    return refuse(f"{args.run_dir!r} is not an nnrl run: config.json has no 'methods'")
  unknown = sorted(set(args.methods or []) - set(config["methods"]))
  if unknown:
    return refuse(f"{args.run_dir!r} has no method {', '.join(unknown)} (it has {', '.join(config['methods'])})")
  seeds = int(config.get("seeds", 1)) * len(config.get("sweep_actor_lrs", [None]) if config.get("sweep") else [None])
  if not 0 <= args.seed < seeds:
    return refuse(f"--seed {args.seed}: the run has seeds 0..{seeds - 1}")
  methods = args.methods or config["methods"]
  if not any(os.path.isfile(run_folder.params_path(args.run_dir, m)) for m in methods):
    return refuse(f"{args.run_dir!r} has no trained parameters (params/<method>.msgpack)")
  out = args.out or os.path.join(args.run_dir, "explain")
  if os.path.lexists(out) and not os.path.isdir(out):
    return refuse(f"--out {out!r} exists and is not a folder")
  lock = run_folder.RunLock(args.run_dir)
  try:
    lock.acquire("nnrl.explain")
  except run_folder.FolderInUse as error:
    return refuse(str(error), 75)
  except OSError as error:
    return refuse(f"{args.run_dir!r}: cannot write there ({error.strerror})", 74)
  try:
    created = run_folder.make_folders(out)
  except OSError as error:
    lock.release()
    return refuse(f"--out {out!r} cannot be created: {error.strerror}")
  try:
    results = explain_run(args.run_dir, args.out, methods, seed=args.seed, episodes=args.episodes,
                          steps=args.steps, lr=args.lr)
  except KeyboardInterrupt:
    run_folder.remove_folders(created)
    return refuse("interrupted; run it again to write the explanations", 130)
  except OSError as error:
    return refuse(f"cannot write {error.filename or out}: {error.strerror or error}", 74)
  finally:
    lock.release()
  print(f"nnrl.explain: wrote {len(results['methods'])} method(s) to {out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
