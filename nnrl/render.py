"""``python -m nnrl.render RUN_DIR``: videos of a finished run's trained agents.

The command line only: it checks the request (:func:`nnrl.video.render.plan_videos`), takes
the run folder's lock and writes ``RUN_DIR/videos/<method>_seed<k>.<format>`` (or into ``--out``), each frame the
scene beside the part-based explanation of the decision (see ``nnrl.video.render``).

Exit codes: 0 done; 1 rendering failed (the run is unchanged); 2 bad input (one line, nothing
written); 74 a write failed; 75 the run folder is in use by another process; 130 interrupted.
"""

import dataclasses
import os
import sys
from collections.abc import Sequence
from typing import Annotated, Literal

import tyro

from nnrl import command_line
from nnrl.analysis.defaults import DEFAULT_BASELINE
from nnrl.runs.exit_codes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_IO, EXIT_USAGE
from nnrl.runs.trained_run import Refused, check_free
from nnrl.training import vector_isa
from nnrl.video.render import DEFAULT_HEIGHT, DEFAULT_WIDTH, FORMATS, plan_videos, write_videos
from nnrl.video.scene import one_line


@dataclasses.dataclass(frozen=True)
class RenderArgs:
  """Videos of an nnrl run's trained agents, the part-based explanation of each decision beside the
  scene: <out>/<method>_seed<k>.<format>."""

  run_dir: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="RUN_DIR")]
  """The run folder, e.g. runs/<name>."""
  out: Annotated[str | None, command_line.default("RUN_DIR/videos")] = None
  """The folder the videos go to."""
  methods: Annotated[tuple[str, ...] | None, command_line.methods("all with trained parameters")] = None
  """Methods to render (--method, its older name, still works)."""
  seed: Annotated[int | None, command_line.default("each method's best by evaluation")] = None
  """The seed (run index) to show."""
  episodes: int = 1
  """Greedy episodes per video."""
  max_steps: Annotated[int | None, command_line.default("the run's episode length")] = None
  """Steps per episode at most."""
  format: Literal[FORMATS] = "gif"
  """gif (needs no ffmpeg) or mp4 (needs imageio-ffmpeg)."""
  height: int = DEFAULT_HEIGHT
  """Frame height in pixels."""
  width: int = DEFAULT_WIDTH
  """Frame width in pixels; the scene takes the left 3/7."""
  reference: Annotated[Literal["0", "baseline"], tyro.conf.arg(help=(
      "What each input's part is measured against: 0 (the paper's parts, input x weight path) or baseline "
      f"({DEFAULT_BASELINE}, centred, still, upright: (input - {DEFAULT_BASELINE}) x weight path, the reading "
      "deletion tests in nnrl.explain)."))] = "0"


def _renamed(argv: list[str]) -> list[str]:
  """``argv`` with ``--method``, the flag's name before the command lines shared ``--methods``, renamed."""
  return [f"--methods{a[len('--method'):]}" if a == "--method" or a.startswith("--method=") else a for a in argv]


def main(argv: Sequence[str] | None = None) -> int:
  vector_isa.cap_vector_isa()  # before JAX starts: a run's bits must not depend on its batch
  try:
    args = command_line.parse(RenderArgs, _renamed(sys.argv[1:] if argv is None else list(argv)),
                              command_line.prog("render"), RenderArgs.__doc__)
    written = _render(args)
  except ValueError as error:  # UsageError and Refused among them, the latter with its own exit code
    print(f"nnrl.render: error: {error}", file=sys.stderr)
    return getattr(error, "code", EXIT_USAGE)
  print(f"nnrl.render: wrote {len(written)} video(s) to {args.out or os.path.join(args.run_dir, 'videos')}",
        file=sys.stderr)
  return 0


def _render(args) -> list[str]:
  """Checks the request, then writes the videos under the run's lock; returns their paths."""
  if os.path.isdir(args.run_dir):
    check_free(args.run_dir)  # a run still training there: refuse at once
  run, videos = plan_videos(args.run_dir, args.methods, args.seed, args.format, args.height, args.width,
                            args.episodes, args.max_steps, out=args.out)
  with run.locked("nnrl.render"):
    try:
      return write_videos(run, videos, fmt=args.format, height=args.height, width=args.width,
                          episodes=args.episodes, max_steps=args.max_steps, env=None, key=0,
                          reference=None if args.reference == "0" else DEFAULT_BASELINE)
    except KeyboardInterrupt:
      raise Refused("interrupted; the videos written before are complete, the run is otherwise unchanged",
                    EXIT_INTERRUPTED) from None
    except OSError as error:
      raise Refused(f"cannot write {error.filename or args.run_dir}: {one_line(error.strerror or error)}",
                    EXIT_IO) from None
    except Exception as error:  # a rendering failure: the run is intact; say what failed, in one line
      raise Refused(f"rendering failed ({type(error).__name__}: {one_line(error)}); the run is unchanged",
                    EXIT_FAILED) from None


if __name__ == "__main__":
  sys.exit(main())
