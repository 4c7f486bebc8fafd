"""``python -m nnrl.render RUN_DIR``: videos of a finished run's trained agents.

The command line only: it checks the request (:func:`nnrl.video.render.plan_videos`), takes
the run folder's lock and writes ``RUN_DIR/videos/<method>_seed<k>.<format>``, each frame the
scene beside the part-based explanation of the decision (see ``nnrl.video.render``).

Exit codes: 0 done; 1 rendering failed (the run is unchanged); 2 bad input (one line, nothing
written); 74 a write failed; 75 the run folder is in use by another process; 130 interrupted.
"""

import argparse
import os
import sys
from collections.abc import Sequence

from nnrl.analysis.attribution import DEFAULT_BASELINE
from nnrl.analysis.trained_run import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_IO, EXIT_USAGE, Refused, check_free
from nnrl.video.render import DEFAULT_HEIGHT, DEFAULT_WIDTH, plan_videos, write_videos
from nnrl.video.scene import one_line
from nnrl.training import devices


class _Parser(argparse.ArgumentParser):
  """argparse, with a malformed command line reported as one line (exit code 2)."""

  def error(self, message):
    self.exit(2, f"nnrl.render: error: {message} (see python -m nnrl.render --help)\n")


def _whole(text: str) -> int:
  try:
    return int(text)
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
  devices.cap_vector_isa()  # before JAX starts: a run's bits must not depend on its batch
  parser = _Parser(prog="python -m nnrl.render",
                   description="Videos of an nnrl run's trained agents, the part-based explanation of "
                               "each decision beside the scene: RUN_DIR/videos/<method>_seed<k>.<format>.")
  parser.add_argument("run_dir", help="the run folder, e.g. runs/<name>")
  parser.add_argument("--method", "--methods", dest="methods", nargs="+", default=None,
                      help="methods to render (default: all with trained parameters)")
  parser.add_argument("--seed", type=_whole, default=None,
                      help="the seed (run index) to show (default: each method's best by evaluation)")
  parser.add_argument("--episodes", type=_whole, default=1, help="greedy episodes per video (default 1)")
  parser.add_argument("--max-steps", type=_whole, default=None,
                      help="steps per episode at most (default: the run's episode length)")
  parser.add_argument("--format", dest="fmt", default="gif",
                      help="gif (default; needs no ffmpeg) or mp4 (needs imageio-ffmpeg)")
  parser.add_argument("--height", type=_whole, default=DEFAULT_HEIGHT,
                      help=f"frame height in pixels (default {DEFAULT_HEIGHT})")
  parser.add_argument("--width", type=_whole, default=DEFAULT_WIDTH,
                      help=f"frame width in pixels (default {DEFAULT_WIDTH}); the scene takes the left 3/7")
  parser.add_argument("--reference", choices=("0", "baseline"), default="0",
                      help="what each input's part is measured against: 0 (default, the paper's parts, input x "
                           f"weight path) or baseline ({DEFAULT_BASELINE}, centred, still, upright: (input - "
                           f"{DEFAULT_BASELINE}) x weight path, the reading deletion tests in nnrl.explain)")
  args = parser.parse_args(argv)
  try:
    written = _render(args)
  except ValueError as error:  # Refused among them, with its own exit code
    print(f"nnrl.render: error: {error}", file=sys.stderr)
    return getattr(error, "code", EXIT_USAGE)
  print(f"nnrl.render: wrote {len(written)} video(s) to {os.path.join(args.run_dir, 'videos')}", file=sys.stderr)
  return 0


def _render(args) -> list[str]:
  """Checks the request, then writes the videos under the run's lock; returns their paths."""
  if os.path.isdir(args.run_dir):
    check_free(args.run_dir)  # a run still training there: refuse at once
  run, videos = plan_videos(args.run_dir, args.methods, args.seed, args.fmt, args.height, args.width,
                            args.episodes, args.max_steps)
  with run.locked("nnrl.render"):
    try:
      return write_videos(run, videos, fmt=args.fmt, height=args.height, width=args.width,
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
