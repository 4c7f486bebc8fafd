"""``python -m nnrl.diagnose RUN_DIR``: why an episodic PPO run learned or did not.

The command line only: it checks the request and prints, as a markdown table per run, what
:mod:`nnrl.analysis.diagnostics` measures: the first update's per-layer actor gradients
against the parameters they move, the episode from which the sampling policy is (almost)
deterministic, and the share of the trained actor's hidden units that carry nothing. It
reads the run folder and writes nothing (``--json PATH`` writes the numbers there).

Exit codes: 0 done; 2 bad input (one line, nothing written); 74 a write failed; 75 the run
folder is in use by another process.
"""

import dataclasses
import sys
from typing import Annotated

import tyro

from nnrl import command_line
from nnrl.analysis.defaults import CHOSEN_THRESHOLD
from nnrl.architecture import ACTOR_LAYERS, HIDDEN_LAYERS
from nnrl.runs import run_folder
from nnrl.runs.exit_codes import EXIT_IO, EXIT_USAGE
from nnrl.runs.trained_run import Refused, TrainedRun
from nnrl.settings.config import UsageError
from nnrl.training import vector_isa


@dataclasses.dataclass(frozen=True)
class DiagnoseArgs:
  """Why an episodic PPO run learned or did not: first-update gradients, when the policy turned
  deterministic, hidden units that carry nothing."""

  run_dirs: Annotated[tuple[str, ...], tyro.conf.Positional,
                      tyro.conf.arg(metavar="RUN_DIR [RUN_DIR ...]", help_behavior_hint="(required)")]
  """Run folders, e.g. runs/paper."""
  methods: Annotated[tuple[str, ...] | None, command_line.methods("all of each run's")] = None
  """Methods to measure."""
  threshold: float = CHOSEN_THRESHOLD
  """The chosen-action probability called deterministic, in (0.5, 1]."""
  json: Annotated[str | None, tyro.conf.arg(metavar="PATH"), command_line.default("none")] = None
  """Also write the numbers to this JSON file."""


def parse_args(argv: list[str] | None = None) -> DiagnoseArgs:
  """The command line as DiagnoseArgs, checked; raises UsageError (one line) for a bad value."""
  args = command_line.parse(DiagnoseArgs, argv, command_line.prog("diagnose"), DiagnoseArgs.__doc__)
  if not args.run_dirs:
    raise UsageError("the following arguments are required: RUN_DIR")
  if not 0.5 < args.threshold <= 1.0:  # NaN fails too
    raise UsageError(f"argument --threshold: must be in (0.5, 1] (a probability of the chosen one of 2 actions), "
                     f"got {args.threshold}")
  return args


def markdown(run_dir: str, found: dict[str, dict], threshold: float) -> str:
  """The numbers of :func:`nnrl.analysis.diagnostics.diagnose_run` as a table, a row per method."""
  head = ["method", "first episode steps"]
  head += [f"{layer}: grad / param norm, rel. step" for layer in ACTOR_LAYERS]
  head += ["clip factor", f"runs with p(chosen) >= {threshold:g}", "first such episode (median)",
           "p(chosen), last 100 episodes",
           f"{'/'.join(HIDDEN_LAYERS)} units never firing", "always saturated"]
  lines = [f"{run_dir}\n", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
  for method, d in found.items():
    first = d["first_update"]
    crossings = sorted(c for c in d["first_deterministic_episode"] if c is not None)
    median = crossings[len(crossings) // 2] if crossings else "-"
    cells = [method, f"{first['episode_length']:.0f}"]
    cells += [f"{first[f'grad_norm/{layer}']:.3g} / {first[f'param_norm/{layer}']:.3g}, "
              f"{first[f'relative_step/{layer}']:.3g}" for layer in ACTOR_LAYERS]
    cells += [f"{first['clip_factor']:.3g}", f"{d['runs_deterministic']}/{len(d['first_deterministic_episode'])}",
              str(median), f"{d['final_chosen']:.3f}", f"{d['never_fire']:.2f}", f"{d['always_saturated']:.2f}"]
    lines.append("| " + " | ".join(cells) + " |")
  lines.append("\nMedians over runs. First update: the actor-loss gradient over each run's first training episode, "
               "its initial actor and critic rebuilt from the seed; rel. step: the layer's change in one step of the "
               "run's actor optimiser on it (clipping, SGD or Adam, projection) over the layer's norm. Units: the "
               "trained actors' hidden ReLU2 units constant over 16 greedy episodes.")
  return "\n".join(lines) + "\n"


def main(argv=None) -> int:
  vector_isa.cap_vector_isa()  # before JAX starts: a run's bits must not depend on its batch
  try:
    args = parse_args(argv)
    found = {}
    for run_dir in args.run_dirs:
      run = TrainedRun.open(run_dir)
      run.check_free()  # a run still training: its parameters are not its last
      methods = run.check_methods(args.methods)
      agent = (run.config.get("plan") or {}).get("agent")
      if agent != "episodic-ppo":
        raise Refused(f"{run_dir!r}: the diagnostics are measured for episodic-ppo runs, not {agent}")
      missing = [m for m in methods if not run.has_params(m)]
      if missing:
        raise Refused(f"{run_dir!r} has no trained parameters for {missing[0]} (params/{missing[0]}.msgpack)")
      from nnrl.analysis.diagnostics import diagnose_run  # JAX loads here: bad input is refused without it (issue 29)
      try:
        found[run_dir] = diagnose_run(run_dir, methods, args.threshold)
      except ValueError as error:
        raise Refused(str(error)) from None
    for run_dir, numbers in found.items():
      print(markdown(run_dir, numbers, args.threshold))
    if args.json:
      try:
        run_folder.write_json_atomic(args.json, found)
      except OSError as error:
        raise Refused(f"cannot write {args.json}: {error.strerror or error}", EXIT_IO) from None
  except (UsageError, Refused) as error:
    print(f"nnrl.diagnose: error: {error}", file=sys.stderr)
    return getattr(error, "code", EXIT_USAGE)
  return 0


if __name__ == "__main__":
  sys.exit(main())
