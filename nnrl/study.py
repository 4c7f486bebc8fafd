"""``python -m nnrl.study SPEC``: a reproduction study, every cell an ordinary nnrl run.

SPEC is a TOML file naming a base preset, methods, seeds, episodes, a design
(``one-at-a-time`` or ``full-factorial``) and factors with named levels (tables of
``python -m nnrl.train`` settings); see ``nnrl/studies/spec.py`` and ``studies/readings.toml``.
Every cell is checked before anything runs or is written (its settings by
``nnrl.training.config.make_plan``, its physics and memory by building ``nnrl.training.runner.Runner``), then
trained in ``<out>/cells/<cell>/`` by ``python -m nnrl.train``; the study writes ``study.md``, ``study.csv`` and figures to
``<out>`` (default ``runs/studies/<name>``). Started again with the same command, it keeps the
finished cells and resumes the one in progress from its last checkpoint.

A screening design runs in two stages: every cell at fewer seeds (``--seeds 16 --out
<screen folder>``), then the cells that decide at the spec's seeds (``--cells base ...``).

Exit codes: 0 done; 1 a cell failed; 2 bad input (one line, nothing written); 74 a write
failed; 75 the study folder or a cell's folder is in use by another process; 130 / 143
interrupted by SIGINT / SIGTERM (run the same command again to continue).
"""

import argparse
import dataclasses
import os
import shlex
import signal
import sys

from nnrl.training.config import UsageError
from nnrl.training.run_folder import FolderInUse

PROG = "python -m nnrl.study"


class _Parser(argparse.ArgumentParser):
  def error(self, message):  # one line, as every other bad input
    raise UsageError(f"{message} (see {PROG} --help)")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
  parser = _Parser(prog=PROG, description=__doc__.split("\n\n")[0].split(": ", 1)[1],
                   epilog=__doc__.split("\n\n", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("spec", help="the study's TOML file")
  parser.add_argument("--out", help="the study folder (default: runs/studies/<the spec's name>)")
  parser.add_argument("--seeds", type=int, metavar="N",
                      help="run every cell with N seeds instead of the spec's (a screening pass: give it its own "
                           "--out)")
  parser.add_argument("--cells", nargs="+", metavar="CELL",
                      help="run and report only these cells of the spec (the second stage of a screening design)")
  parser.add_argument("--dry-run", action="store_true",
                      help="check the spec and the folder, list the cells and their commands, run nothing")
  return parser.parse_args(argv)


def _os_error(error: BaseException) -> OSError | None:
  while error is not None:
    if isinstance(error, OSError):
      return error
    error = error.__cause__ or error.__context__
  return None


def _dry_run(spec, cells, study_dir: str) -> int:
  from nnrl.studies.runner import cell_state
  from nnrl.studies.spec import cell_dir, train_command
  print(f"study {spec.name!r}: {len(cells)} cells x {len(spec.methods)} methods x {spec.seeds} seeds, "
        f"{spec.design}, in {study_dir}")
  for cell in cells:
    state = cell_state(cell_dir(study_dir, cell), spec.methods)
    args = train_command(spec, cell, study_dir, resume=state == "started")
    print(f"{cell.name} [{state}]: {cell.describe()}\n  python -m nnrl.train {shlex.join(args)}")
  return 0


def main(argv: list[str] | None = None) -> int:
  from nnrl.studies import runner
  loop = None
  try:
    args = parse_args(argv)
    from nnrl.studies.spec import check_cells, load_spec
    spec = load_spec(args.spec)
    if args.seeds is not None:
      spec = dataclasses.replace(spec, seeds=args.seeds)  # checked with every cell, as the spec's own
    study_dir = args.out if args.out is not None else os.path.join("runs", "studies", spec.name)
    if not study_dir.strip():
      raise UsageError("--out is empty: give a folder")
    cells = all_cells = check_cells(spec, study_dir)
    runner.check_study_folder(study_dir, spec, all_cells)
    if args.cells:
      names = [cell.name for cell in all_cells]
      unknown = [name for name in args.cells if name not in names]
      if unknown:
        raise UsageError(f"--cells: {unknown[0]!r} is not a cell of {args.spec}: its cells are {', '.join(names)}")
      cells = [cell for cell in cells if cell.name in args.cells]
    runner.check_physics(spec, cells, study_dir)
    if args.dry_run:
      return _dry_run(spec, cells, study_dir)
    lock, _ = runner.start_study_folder(study_dir, spec)
    try:
      runner.check_study_folder(study_dir, spec, all_cells, locked=True)  # again, under the lock
      loop = runner.CellLoop(spec, cells, study_dir)
      loop.install()
      code = loop.run()
      if code:
        return code
      from nnrl.studies import report
      loop.finishing = True
      runner.say(f"all {len(cells)} cells finished; writing the report")
      options = (f" --seeds {args.seeds}" if args.seeds is not None else "") + (
          f" --cells {' '.join(args.cells)}" if args.cells else "")
      report.write_report(study_dir, spec, cells, options=options)
      runner.say(f"done: {os.path.join(study_dir, 'study.md')}")
      return 0
    finally:
      lock.release()
  except UsageError as error:
    runner.say(f"error: {error}")
    return runner.EXIT_USAGE
  except FolderInUse as error:
    runner.say(f"error: {error}")
    return runner.EXIT_BUSY
  except KeyboardInterrupt:
    runner.say("interrupted; run the same command again to continue")
    return 128 + ((loop.signal if loop else None) or signal.SIGINT)
  except Exception as error:
    os_error = _os_error(error)
    if os_error is None:
      raise
    runner.say(f"error: cannot write {os_error.filename or 'the study folder'}: {os_error.strerror or os_error}; "
               "the finished cells are kept: run the same command again to continue")
    return runner.EXIT_IO


if __name__ == "__main__":
  sys.exit(main())
