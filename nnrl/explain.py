"""``python -m nnrl.explain RUN_DIR``: the explanations of a finished run's trained agents.

The command line only: it checks the request, takes the run folder's lock and calls
:func:`nnrl.analysis.explain.explain_run`, which writes ``RUN_DIR/explain/`` (the paper's
Figures 2 and 3 and the interpretability numbers; see that module).

Exit codes: 0 done; 2 bad input (one line, nothing written); 74 a write failed; 75 the run
folder is in use by another process; 130 interrupted.
"""

import dataclasses
import math
import os
import sys
from typing import Annotated

import tyro

from nnrl import command_line
from nnrl.analysis.defaults import DEFAULT_BASELINE, INPUT_LR, INPUT_STEPS
from nnrl.runs import run_folder
from nnrl.runs.exit_codes import EXIT_INTERRUPTED, EXIT_IO, EXIT_USAGE
from nnrl.runs.trained_run import Refused, TrainedRun
from nnrl.settings.config import UsageError
from nnrl.training import vector_isa


NUM_INPUTS = 4  # the cart-pole's observation


@dataclasses.dataclass(frozen=True)
class ExplainArgs:
  """Part-based representation (Figure 2), input optimisation (Figure 3), cancellation, and how faithful
  and how compact each explanation of the trained actors of an nnrl run is (the paper's parts, parts
  against the baseline, integrated gradients, exact Shapley values)."""

  run_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
  """The run folder, e.g. runs/<name>."""
  out: Annotated[str | None, command_line.default("RUN_DIR/explain")] = None
  """Output folder."""
  methods: Annotated[tuple[str, ...] | None, command_line.methods("all of the run's")] = None
  """Methods to analyse."""
  seed: int = 0
  """The seed whose actor the figures show."""
  episodes: int = 16
  """Greedy rollout episodes per actor."""
  steps: int = INPUT_STEPS
  """Input optimisation SGD steps."""
  lr: float = INPUT_LR
  """Input optimisation learning rate."""
  baseline: Annotated[tuple[float, ...], tyro.conf.arg(metavar="X [X ...]", help=(
      "The faithfulness measures' baseline in [0, 1]: one value for every input, or one per input (cart position, "
      "cart velocity, pole angle, pole angular velocity); the default is centred, still, upright (a run on [-1, 1] "
      "observations is read on (x + 1) / 2, so the same values mean the same states)."))] = (DEFAULT_BASELINE,)


def parse_args(argv: list[str] | None = None) -> ExplainArgs:
  """The command line as ExplainArgs, each value checked; raises UsageError (one line) for a bad one."""
  args = command_line.parse(ExplainArgs, argv, command_line.prog("explain"), ExplainArgs.__doc__)
  for name in ("episodes", "steps", "lr"):
    value = getattr(args, name)
    if not (math.isfinite(value) and value > 0):
      raise UsageError(f"argument --{name}: must be a finite number > 0, got {value}")
  for value in args.baseline:
    if not 0.0 <= value <= 1.0:  # NaN fails too
      raise UsageError(f"argument --baseline: must be in [0, 1] (the observation range), got {value}")
  if len(args.baseline) not in (1, NUM_INPUTS):
    raise UsageError(f"argument --baseline: give 1 or {NUM_INPUTS} values (one per input), got {len(args.baseline)}")
  return args


def main(argv=None) -> int:
  vector_isa.cap_vector_isa()  # before JAX starts: a run's bits must not depend on its batch
  try:
    args = parse_args(argv)
    out = _explain(args)
  except (UsageError, Refused) as error:
    print(f"nnrl.explain: error: {error}", file=sys.stderr)
    return getattr(error, "code", EXIT_USAGE)
  print(f"nnrl.explain: wrote {out}")
  return 0


def _explain(args) -> str:
  """Checks the request, then writes the explanations under the run's lock; returns what it wrote."""
  run = TrainedRun.open(args.run_dir)
  run.env_config()  # an env not registered in this process: refused before anything is written
  run.check_free()  # a run still training there: refuse at once
  methods = run.check_methods(args.methods)
  if not 0 <= args.seed < run.num_runs:
    raise Refused(f"--seed {args.seed}: the run has seeds 0..{run.num_runs - 1}")
  if not any(run.has_params(m) for m in methods):
    raise Refused(f"{args.run_dir!r} has no trained parameters (params/<method>.msgpack)")
  out = args.out or os.path.join(args.run_dir, "explain")
  if os.path.lexists(out) and not os.path.isdir(out):
    raise Refused(f"--out {out!r} exists and is not a folder")
  from nnrl.analysis.explain import explain_run  # JAX loads here: a bad command line is refused without it (issue 29)
  with run.locked("nnrl.explain"):
    try:
      created = run_folder.make_folders(out)
    except OSError as error:
      raise Refused(f"--out {out!r} cannot be created: {error.strerror}") from None
    try:
      results = explain_run(args.run_dir, args.out, methods, seed=args.seed, episodes=args.episodes,
                            steps=args.steps, lr=args.lr,
                            baseline=args.baseline[0] if len(args.baseline) == 1 else args.baseline)
    except KeyboardInterrupt:
      run_folder.remove_folders(created)
      raise Refused("interrupted; run it again to write the explanations", EXIT_INTERRUPTED) from None
    except OSError as error:
      raise Refused(f"cannot write {error.filename or out}: {error.strerror or error}", EXIT_IO) from None
  return f"{len(results['methods'])} method(s) to {out}"


if __name__ == "__main__":
  sys.exit(main())
