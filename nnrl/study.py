"""``python -m nnrl.study SPEC``: a reproduction study, every cell an ordinary nnrl run.

SPEC is a TOML file naming a base preset, methods, seeds, episodes, a design
(``one-at-a-time`` or ``full-factorial``) and factors with named levels (tables of
``python -m nnrl.train`` settings); see ``nnrl/studies/spec.py`` and ``studies/readings.toml``.
Every cell is checked before anything runs or is written (its settings by
``nnrl.settings.config.make_plan``, its physics and memory by building ``nnrl.training.runner.Runner``), then
trained in ``<out>/cells/<cell>/`` by ``python -m nnrl.train``; the study writes ``study.md``, ``study.csv`` and figures to
``<out>`` (default ``runs/studies/<name>``). Started again with the same command, it keeps the
finished cells and resumes the one in progress from its last checkpoint.

``--executor ray`` runs the cells as Ray tasks, ``--executor slurm`` as Slurm jobs (submitit),
all of a stage's unfinished cells at once, each still a ``python -m nnrl.train`` of its folder
under ``<out>``, which every node must share; ``--retries N`` resumes a cell whose task or job
died. Their settings, failure semantics and what a cluster must provide are in
``nnrl/studies/executors.py`` and ``docs/scaling.md``.

A spec with ``[[stages]]`` runs them in order, each in ``<out>/<stage>/`` (a study folder of
its own, its cells ordinary nnrl run folders), on the seeds it names: a screen of every cell,
say, then a confirmatory stage on fresh seeds, then a longer budget. A confirmatory stage
starts only once the spec declares the ``[[hypotheses]]`` it tests (from the earlier stages'
reports); they are recorded with a digest in ``<out>/hypotheses.json`` as it starts, and a
spec whose hypotheses changed after that is refused. At the end ``<out>/study.md`` lists the
stages and gives the confirmatory tests (estimates, 95% intervals, p-values, Holm-corrected
verdicts). ``--stages NAME ...`` runs only the named stages (a confirmatory stage whose
hypotheses are declared, say, while the exploratory screen is unfinished); the overview then marks
the others "not finished", and gives the tests once the stage they name has finished. A spec without stages is one stage in ``<out>`` itself; ``--seeds`` and ``--cells``
then run a pass of it (a screen at fewer seeds, say) in a folder of its own.

Exit codes: 0 done; 1 a cell failed (or its Ray task or Slurm job died); 2 bad input (one line,
nothing written), or a confirmatory stage reached before its hypotheses are declared (the earlier
stages' reports are written); 74 a write failed; 75 the study folder or a cell's folder is in use
by another process; 130 / 143 interrupted by SIGINT / SIGTERM (run the same command again to
continue; Slurm jobs go on, and are collected then).
"""

import dataclasses
import os
import shlex
import signal
import sys
import types
from typing import Annotated, Literal

import tyro

from nnrl import command_line
from nnrl.runs.exit_codes import EXIT_BUSY, EXIT_IO, EXIT_USAGE
from nnrl.runs.run_folder import FolderInUse
from nnrl.settings.config import UsageError
from nnrl.studies.executors import CLUSTERS, KINDS
from nnrl.training import vector_isa

PROG = command_line.prog("study")
DESCRIPTION = ("A reproduction study, every cell an ordinary nnrl run. SPEC, a TOML file, names a base preset, methods, "
               "seeds, episodes, a design and factors with named levels (tables of nnrl.train settings; see "
               "studies/readings.toml); the study folder gets study.md, study.csv and figures. Started again with "
               "the same command, it keeps the finished cells and resumes the one in progress.")


@dataclasses.dataclass(frozen=True)
class WhereTheCellsRun:
  """Flags over the spec's [executor] table (nnrl/studies/executors.py); each is refused by an executor
  that does not use it."""

  executor: Annotated[Literal[KINDS], tyro.conf.arg(help=(
      "local: one cell after another, in subprocesses of this process; ray: every cell a Ray task; slurm: every "
      "cell a Slurm job, through submitit."))] = "local"
  retries: Annotated[int | None, tyro.conf.arg(metavar="N"), command_line.default("0: the next start of the same "
                                                                                  "command resumes it")] = None
  """ray, slurm: retry a cell whose task or job died up to N times, from its last checkpoint."""
  cpus: Annotated[int | None, tyro.conf.arg(metavar="N"), command_line.default(
      "its cpu_devices; 0 there, one device per core, asks for a node to itself")] = None
  """ray, slurm: the cores each cell asks for."""
  gpus: Annotated[int | None, tyro.conf.arg(metavar="N"), command_line.default("0")] = None
  """ray, slurm: the GPUs each cell asks for."""
  ray_address: Annotated[str | None, tyro.conf.arg(metavar="ADDRESS"), command_line.default(
      "$RAY_ADDRESS, else a local cluster of this machine's cores")] = None
  """ray: the cluster to connect to."""
  partition: Annotated[str | None, command_line.default("the cluster's")] = None
  """slurm: the partition."""
  time: Annotated[str | None, tyro.conf.arg(metavar="LIMIT"), command_line.default("[executor]'s")] = None
  """slurm: each job's time limit, minutes or [D-]HH:MM:SS (required here or in [executor])."""
  cluster: Annotated[Literal[CLUSTERS] | None, command_line.default("slurm")] = None
  """slurm: slurm, or local: the jobs as processes of this machine, a rehearsal."""


@dataclasses.dataclass(frozen=True)
class StudyArgs:
  """A reproduction study, every cell an ordinary nnrl run."""

  spec: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="SPEC")]
  """The study's TOML file."""
  out: Annotated[str | None, command_line.default("runs/studies/<the spec's name>")] = None
  """The study folder."""
  seeds: Annotated[int | None, command_line.default("the spec's"), tyro.conf.arg(metavar="N", help=(
      "Run every cell with N seeds (a screening pass: give it its own --out; not for a spec with [[stages]] or "
      "[[hypotheses]])."))] = None
  cells: Annotated[tuple[str, ...] | None, command_line.default("all of the spec's"), tyro.conf.arg(
      metavar="CELL [CELL ...]", help=("Run and report only these cells of the spec (not for a spec with [[stages]] "
                                       "or [[hypotheses]]: its stages name their cells)."))] = None
  stages: Annotated[tuple[str, ...] | None, command_line.default("every stage, in order"), tyro.conf.arg(
      metavar="STAGE [STAGE ...]", help=(
          "Run only these stages of a spec with [[stages]], in the spec's order; the others are neither run nor "
          "changed. For a confirmatory stage whose hypotheses are declared while an exploratory stage is still "
          "running: its seeds are fresh whatever order the stages run in."))] = None
  dry_run: bool = False
  """Check the spec and the folder, list the cells and their commands, run nothing."""
  where: Annotated[tyro.conf.OmitArgPrefixes[WhereTheCellsRun], tyro.conf.arg(name="where the cells run")] = (
      WhereTheCellsRun())


def parse_args(argv: list[str] | None) -> types.SimpleNamespace:
  """The command line, its groups merged (``args.executor``, ...); raises UsageError (one line)."""
  parsed = command_line.parse(StudyArgs, argv, PROG, DESCRIPTION)
  return types.SimpleNamespace(**command_line.flatten(parsed))


def _os_error(error: BaseException) -> OSError | None:
  while error is not None:
    if isinstance(error, OSError):
      return error
    error = error.__cause__ or error.__context__
  return None


def _dry_run(spec, stages, study_dir: str, selected: tuple[str, ...] | None = None) -> int:
  from nnrl.studies.runner import cell_state
  from nnrl.studies.spec import cell_dir, stage_dir, train_command
  for stage, cells in stages:
    stage_spec, folder = spec.stage_spec(stage), stage_dir(study_dir, stage)
    head = f"stage {stage.name!r}" if stage.name else f"study {spec.name!r}"
    kind = (", confirmatory" if stage.confirmatory else "") + (", reuses seeds (reuse = true)" if stage.reuse else "")
    if selected is not None and stage.name not in selected:
      print(f"{head}: not run (not in --stages)")
      continue
    print(f"{head}: {len(cells)} cells x {len(spec.methods)} methods x {stage.seeds} seeds, {spec.design}, seeds "
          f"{stage.first_seed}-{stage.first_seed + stage.seeds - 1}{kind}, in {folder}")
    for cell in cells:
      state = cell_state(cell_dir(folder, cell), spec.methods)
      args = train_command(stage_spec, cell, folder, resume=state == "started")
      print(f"{cell.name} [{state}]: {cell.describe()}\n  python -m nnrl.train {shlex.join(args)}")
  for h in spec.hypotheses:
    print(f"hypothesis {h.name!r}: {h.claim()}, {h.statistic} {h.score}, {h.where()}, seeds "
          f"{h.first_seed}-{h.first_seed + h.seeds - 1}")
  return 0


def _check(args, locked: bool = False) -> tuple:
  """The spec, its stages with their cells, the study folder and the executor's options, every check made
  but the physics (:func:`_check_physics`); writes nothing.

  ``locked``: this process holds the study folder's lock (the checks again, before the first write).
  """
  from nnrl.studies import executors, runner
  from nnrl.studies.spec import check_stage_cells, load_spec, stage_dir
  spec = load_spec(args.spec)
  flags = {key: getattr(args, key) for key in executors.USED_BY}
  executor = executors.executor_options(args.executor, flags, spec)
  staged = bool(spec.stages or spec.hypotheses)
  if args.cells is not None and not args.cells:
    raise UsageError("--cells is empty: name one or more of the spec's cells, or leave it out for all")
  for flag, value in (("--seeds", args.seeds), ("--cells", args.cells)):
    if staged and value is not None:
      raise UsageError(f"{flag}: {args.spec} has [[stages]] or [[hypotheses]], whose seeds and cells are part of "
                       "what it declares: change the spec, not the command line")
  if args.stages is not None:
    names = [stage.name for stage in spec.stages]
    if not names:
      raise UsageError(f"--stages: {args.spec} has no [[stages]]: leave --stages out")
    if not args.stages:
      raise UsageError(f"--stages is empty: name one or more of the spec's stages ({', '.join(names)}), or leave it "
                       "out for all")
    unknown = [name for name in args.stages if name not in names]
    if unknown:
      raise UsageError(f"--stages: {unknown[0]!r} is not a stage of {args.spec}: its stages are {', '.join(names)}")
  if args.seeds is not None:
    spec = dataclasses.replace(spec, seeds=args.seeds)  # checked with every cell, as the spec's own
  study_dir = args.out if args.out is not None else os.path.join("runs", "studies", spec.name)
  if not study_dir.strip():
    raise UsageError("--out is empty: give a folder")
  stages = [(stage, check_stage_cells(spec, stage, study_dir)) for stage in spec.run_stages()]
  if spec.stages:
    runner.check_staged_folder(study_dir, spec, stages, locked)
  else:
    all_cells = stages[0][1]
    runner.check_study_folder(study_dir, spec, all_cells, locked)
    if args.cells:
      names = [cell.name for cell in all_cells]
      unknown = [name for name in args.cells if name not in names]
      if unknown:
        raise UsageError(f"--cells: {unknown[0]!r} is not a cell of {args.spec}: its cells are {', '.join(names)}")
      stages = [(stages[0][0], [cell for cell in all_cells if cell.name in args.cells])]
  started = [stage.name for stage, cells in stages if runner.stage_started(stage_dir(study_dir, stage), cells)]
  from nnrl.studies import hypotheses  # its statistics load numpy, scipy and JAX: the spec is checked without them
  hypotheses.check_record(spec, study_dir, started)
  return spec, stages, study_dir, executor


def _check_physics(spec, stages, study_dir: str) -> None:
  """The last of the checks: every cell's physics and memory (``runner.check_physics``; JAX starts here)."""
  from nnrl.studies import runner
  from nnrl.studies.spec import stage_dir
  for stage, cells in stages:
    runner.check_physics(spec.stage_spec(stage), cells, stage_dir(study_dir, stage))


def _stage_finished(spec, stage, cells, study_dir: str) -> bool:
  """Whether every cell of ``stage`` has finished and its report is written."""
  from nnrl.studies import runner
  from nnrl.studies.spec import cell_dir, stage_dir
  folder = stage_dir(study_dir, stage)
  return os.path.isfile(os.path.join(folder, "study.md")) and all(
      runner.cell_state(cell_dir(folder, cell), spec.methods) == "finished" for cell in cells)


def _run_stages(spec, stages, study_dir: str, options: str, loops: list, session,
                selected: tuple[str, ...] | None = None) -> int:
  """Every stage in order, or the ``selected`` ones (module docstring); returns the exit code. ``loops``
  collects the cell loops, ``session`` (an ``executors.Session``) makes them."""
  from nnrl.studies import hypotheses, report, runner
  from nnrl.studies.spec import stage_dir
  sections, notes = [], {stage.name: hypotheses.seeds_note(spec, stage) for stage, _ in stages}
  for index, (stage, cells) in enumerate(stages):
    if selected is not None and stage.name not in selected:
      continue
    folder, stage_spec = stage_dir(study_dir, stage), spec.stage_spec(stage)
    label = f"stage {stage.name!r} " if stage.name else ""
    if stage.confirmatory:
      if not any(h.stage == stage.name for h in spec.hypotheses):
        done = ", ".join(f"{os.path.join(stage_dir(study_dir, s), 'study.md')}" for s, _ in stages[:index])
        runner.say(f"error: stage {stage.name!r} is confirmatory, and {spec.path} declares no [[hypotheses]] for "
                   f"it: declare them from the earlier stages' results ({done or 'none'}), commit the spec, and run "
                   "the same command again")
        return EXIT_USAGE
      record = hypotheses.write_record(spec, study_dir, stage)
      runner.say(f"{label.rstrip() or 'the study'}: {len(spec.hypotheses)} hypotheses recorded in "
                 f"{os.path.join(study_dir, hypotheses.FILE)} (sha256 {record['digest'][:12]}...)")
    lock = None
    if stage.name:
      lock, _ = runner.start_study_folder(folder, stage_spec)
    try:
      if stage.name:
        runner.check_study_folder(folder, stage_spec, cells, locked=True)
      loop = session.loop(stage_spec, cells, folder, label, signum=loops[-1].signal if loops else None)
      loops.append(loop)
      loop.install()
      code = loop.run()
      if code:
        return code
      loop.finishing = True
      if not stage.name and spec.hypotheses:  # one stage: the tests go into its report
        rows = hypotheses.evaluate(spec, study_dir)
        hypotheses.write_csv(study_dir, rows)
        sections = hypotheses.markdown(spec, hypotheses.read_record(study_dir), rows)
      runner.say(f"{label}all {len(cells)} cells finished; writing the report")
      reused = notes[stage.name] if stage.name and stage.reuse else ""
      report.write_report(folder, stage_spec, cells, options=options, stage=stage,
                          note=f"Its seeds: {reused}." if reused else "", sections=sections)
      runner.say(f"{label}done: {os.path.join(folder, 'study.md')}")
    finally:
      if lock is not None:
        lock.release()
  if spec.stages:
    unfinished = [stage.name for stage, cells in stages if not _stage_finished(spec, stage, cells, study_dir)]
    tested = sorted({h.stage for h in spec.hypotheses})
    if spec.hypotheses and not set(tested) & set(unfinished):
      rows = hypotheses.evaluate(spec, study_dir)
      hypotheses.write_csv(study_dir, rows)
      sections = hypotheses.markdown(spec, hypotheses.read_record(study_dir), rows)
    elif spec.hypotheses:  # (with --stages) tested once their stage has finished, on every seed it declares
      sections = ["", "## Confirmatory tests", "", f"Not yet made: stage {', '.join(map(repr, tested))} has not "
                  "finished (`--stages` ran the others)."]
    report.write_overview(study_dir, spec, [(stage, cells, notes[stage.name]) for stage, cells in stages],
                          sections=sections, unfinished=unfinished)
    runner.say(f"done: {os.path.join(study_dir, 'study.md')}")
  return 0


def main(argv: list[str] | None = None) -> int:
  vector_isa.cap_vector_isa()  # before JAX starts: a run's bits must not depend on its batch
  from nnrl.studies import executors, runner
  loops = []
  try:
    args = parse_args(argv)
    spec, stages, study_dir, executor = _check(args)
    if args.dry_run:
      _check_physics(spec, stages, study_dir)
      return _dry_run(spec, stages, study_dir, args.stages)
    session = executors.Session(executor)
    try:
      # Before JAX starts in this process (a local Ray cluster forks its daemons); a scheduler that
      # cannot run the cells is refused before anything is written.
      session.open(spec, stages, study_dir)
      _check_physics(spec, stages, study_dir)
      lock, _ = runner.start_study_folder(study_dir, spec, cells_folder=not spec.stages)
      try:
        _check(args, locked=True)  # again, under the lock: another process may have written meanwhile
        options = (f" --seeds {args.seeds}" if args.seeds is not None else "") + (
            f" --cells {' '.join(args.cells)}" if args.cells else "")
        return _run_stages(spec, stages, study_dir, options, loops, session, selected=args.stages)
      finally:
        lock.release()
    finally:
      session.close()
  except UsageError as error:
    runner.say(f"error: {error}")
    return EXIT_USAGE
  except FolderInUse as error:
    runner.say(f"error: {error}")
    return EXIT_BUSY
  except KeyboardInterrupt:
    runner.say("interrupted; run the same command again to continue")
    return 128 + ((loops[-1].signal if loops else None) or signal.SIGINT)
  except Exception as error:
    os_error = _os_error(error)
    if os_error is None:
      raise
    runner.say(f"error: cannot write {os_error.filename or 'the study folder'}: {os_error.strerror or os_error}; "
               "the finished cells are kept: run the same command again to continue")
    return EXIT_IO


if __name__ == "__main__":
  sys.exit(main())
