"""A study spec (TOML): its parsing, its checks, and the cells its design gives.

A spec names a base preset, the methods, seeds and episodes, a design, and factors with
named levels; a level is a table of ``python -m nnrl.train`` settings (the keys are
``nnrl.settings.config.TrainConfig`` field names, ``_`` for ``-``), and every factor has one base level,
the empty table ``{}`` (the preset's own value)::

  name = "readings"
  preset = "paper"
  methods = ["asga", "csga-kaiming"]
  seeds = 32
  episodes = 10000
  design = "one-at-a-time"       # or "full-factorial"
  proposed = "asga"              # compared with every other method (default: the first)

  [settings]                     # applied to every cell
  explain = false

  [factors.start_state]
  noise = {}                     # the base level
  rest = { reset_noise = 0.0 }

  [cells.deepbots-code]          # named extra cells: settings of their own
  reset_noise = 0.0
  actor_optimizer = "adam"

A spec may run in stages, each an ordered pass over some of its cells with seeds of its own,
and declare the hypotheses a confirmatory stage tests (``nnrl.studies.hypotheses``)::

  first_seed = 0                 # the first seed of a stage that names none (default 0)

  [[stages]]                     # run in order; each in <study>/<stage>/ (a study folder of its own)
  name = "screen"                # every cell (cells = [...] picks some), the spec's seeds and episodes
  [[stages]]
  name = "confirm"
  cells = ["authors-guess"]
  first_seed = 32                # seeds 32..63: fresh, never run by an earlier stage
  confirmatory = true            # its seeds test the [[hypotheses]]; it starts only once they are declared
  [[stages]]
  name = "budget"
  cells = ["authors-guess"]
  episodes = 30000
  reuse = true                   # seeds 0..31 again: allowed only so marked, and the report says so

  [[hypotheses]]
  name = "order"                 # default H1, H2, ...
  stage = "confirm"              # default: the only confirmatory stage
  cell = "authors-guess"
  score = "training"             # training | training-all | evaluation
  statistic = "mean"             # mean (default) or variance, over the stage's seeds
  direction = "greater"          # methods[0] > methods[1] > ... ("less": <)
  methods = ["asga", "csga-kaiming", "csga-xavier"]   # two methods, or an ordered chain

  [[hypotheses]]                 # one method across cells: does a setting change its score?
  name = "teacher-helps"
  method = "asga"                # instead of cell and methods
  cells = ["distillation=both", "base"]               # two cells, or an ordered chain
  score = "training"
  direction = "greater"

A spec may say where its cells run by default (``python -m nnrl.study --executor ray|slurm``;
``nnrl.studies.executors`` checks the table): that is not part of the study, and ``study.json``
does not record it::

  [executor]
  cpus = 2                       # cores per cell
  time = "4:00:00"               # a Slurm job's time limit

A stage whose seeds overlap an earlier stage's is refused unless it says ``reuse = true``.
Without ``[[stages]]`` the study is one stage in the study folder itself.

``one-at-a-time`` gives the base cell (every factor at its base level) and one cell per
other level, that factor changed alone; ``full-factorial`` gives every combination. A cell
is named by its non-base levels, ``factor=level`` joined by ``+`` (``base`` for none).

Every table and every cell is checked here, with ``nnrl.settings.config.make_plan`` (the checks of
the command line itself), before anything runs or is written: a bad spec raises
:class:`UsageError` naming the file, the table and the value.
"""

import dataclasses
import itertools
import json
import os
import tomllib
from typing import Any

from nnrl.studies.stages import SCORES, Hypothesis, Stage, parse_hypotheses, parse_stages  # noqa: F401 (SCORES)
from nnrl.settings.config import TrainConfig, UsageError, config_from_json, config_to_json, make_plan
from nnrl.studies.toml_checks import check_name, need, type_name

DESIGNS = ("one-at-a-time", "full-factorial")
BASE_CELL = "base"
TOP_KEYS = ("name", "preset", "methods", "seeds", "first_seed", "episodes", "design", "proposed", "settings", "factors",
            "cells", "stages", "hypotheses", "executor")
REQUIRED = ("name", "preset", "methods", "seeds", "episodes")
# Settings a study decides for every cell, or that belong to one invocation: not a level's to set.
STUDY_OWNED = {
    "preset": "the spec's top-level 'preset' is every cell's",
    "methods": "the spec's top-level 'methods' are every cell's",
    "seeds": "the spec's top-level 'seeds' (or its stage's) are every cell's",
    "first_seed": "the spec's top-level 'first_seed' (or its stage's) is every cell's",
    "out": "every cell's folder is <study>/cells/<cell>",
    "resume": "the study resumes its cells itself",
    "overwrite": "a study never replaces a cell",
    "progress": "a study shows one line per cell",
    "render": "a study renders no videos (python -m nnrl.render does, from a cell folder)",
    "sweep": "a cell is one setting per run; make the learning rates a factor instead",
    "sweep_actor_lrs": "a cell is one setting per run; make the learning rates a factor instead",
    "coordinator": "a study runs its cells in one process each",
    "num_processes": "a study runs its cells in one process each",
    "process_id": "a study runs its cells in one process each",
    "coordinator_timeout": "a study runs its cells in one process each",
}


@dataclasses.dataclass(frozen=True)
class Cell:
  """One run folder of a study.

  Attributes:
    name: the folder name under ``<study>/cells/``.
    levels: (factor, level) of each factor not at its base level (empty for extra cells).
    settings: the ``nnrl.train`` settings that differ from the preset (``[settings]``, then the
      levels or the extra cell's table), ``episodes`` included.
    changes: what its levels (or the extra cell's table) set, on top of ``[settings]``.
    extra: whether it is a named extra cell rather than a cell of the design.
  """

  name: str
  levels: tuple[tuple[str, str], ...]
  settings: dict[str, Any]
  changes: dict[str, Any]
  extra: bool = False

  def describe(self) -> str:
    """A person's line for the cell: its levels and its settings."""
    what = ("extra cell" if self.extra else
            ", ".join(f"{f} = {l}" for f, l in self.levels) if self.levels else "every factor at its base level")
    shown = ", ".join(f"{k} = {json.dumps(v)}" for k, v in self.changes.items())
    return f"{what}: {shown or 'the base settings'}"


@dataclasses.dataclass(frozen=True)
class Spec:
  """A parsed, checked study spec (module docstring)."""

  path: str
  name: str
  preset: str
  methods: tuple[str, ...]
  seeds: int
  episodes: int
  design: str
  proposed: str
  settings: dict[str, Any]
  factors: dict[str, dict[str, dict[str, Any]]]
  cells: dict[str, dict[str, Any]]
  first_seed: int = 0
  stages: tuple[Stage, ...] = ()
  hypotheses: tuple[Hypothesis, ...] = ()
  executor: dict[str, Any] = dataclasses.field(default_factory=dict)  # where the cells run: not what they are

  def normalised(self) -> dict:
    """The spec as JSON data with every default filled in: what ``study.json`` records.

    (``first_seed``, ``stages`` and ``hypotheses`` only where the spec has them, so that the
    record of a study started before they existed stays the same.)
    """
    record = {"name": self.name, "preset": self.preset, "methods": list(self.methods), "seeds": self.seeds,
              "episodes": self.episodes, "design": self.design, "proposed": self.proposed,
              "settings": self.settings, "factors": self.factors, "cells": self.cells}
    if self.first_seed:
      record["first_seed"] = self.first_seed
    if self.stages:
      record["stages"] = [stage.normalised() for stage in self.stages]
    if self.hypotheses:
      record["hypotheses"] = [h.normalised() for h in self.hypotheses]
    return record

  def run_stages(self) -> tuple[Stage, ...]:
    """The stages in order; a spec without [[stages]] is one, in the study folder itself."""
    return self.stages or (Stage("", None, self.seeds, self.first_seed, self.episodes,
                                 confirmatory=bool(self.hypotheses)),)

  def stage_spec(self, stage: Stage) -> "Spec":
    """The spec of one stage's folder: its seeds and episodes, no stages, no hypotheses."""
    return dataclasses.replace(self, seeds=stage.seeds, first_seed=stage.first_seed, episodes=stage.episodes,
                               stages=(), hypotheses=())

  @property
  def baselines(self) -> tuple[str, ...]:
    return tuple(m for m in self.methods if m != self.proposed)


def _settings_table(where: str, table) -> dict[str, Any]:
  """A table of nnrl.train settings: a table whose keys a level may set, values of TOML's scalar types."""
  if not isinstance(table, dict):
    raise UsageError(f"{where} must be a table of python -m nnrl.train settings, got {type_name(table)}")
  for key, value in table.items():
    if key in STUDY_OWNED:
      raise UsageError(f"{where}: {key!r} cannot be set here: {STUDY_OWNED[key]}")
    if "-" in key and key.replace("-", "_") in {f.name for f in dataclasses.fields(TrainConfig)}:
      raise UsageError(f"{where}: unknown setting {key!r}: write it {key.replace('-', '_')!r} (_ for -)")
    if isinstance(value, (dict, list)) or not isinstance(value, (bool, int, float, str)):
      raise UsageError(f"{where}: {key!r} must be a number, a string or a boolean, got {type_name(value)}")
  return dict(table)


def load_spec(path: str) -> Spec:
  """Reads and checks the spec at ``path`` (its structure; :func:`check_cells` its settings)."""
  try:
    with open(path, "rb") as f:
      data = tomllib.load(f)
  except FileNotFoundError:
    raise UsageError(f"{path}: no such spec file") from None
  except IsADirectoryError:
    raise UsageError(f"{path}: is a folder, not a spec file") from None
  except OSError as error:
    raise UsageError(f"{path}: cannot read the spec: {error.strerror or error}") from None
  except UnicodeDecodeError:
    raise UsageError(f"{path}: is not a TOML file (not UTF-8 text)") from None
  except tomllib.TOMLDecodeError as error:
    raise UsageError(f"{path}: malformed TOML: {error}") from None
  unknown = [k for k in data if k not in TOP_KEYS]
  if unknown:
    raise UsageError(f"{path}: unknown key {unknown[0]!r}: a spec has {', '.join(TOP_KEYS)}")
  missing = [k for k in REQUIRED if k not in data]
  if missing:
    raise UsageError(f"{path}: key {missing[0]!r} is missing")
  name = need(path, "name", data["name"], str, "a string")
  check_name(path, "study", name)
  preset = need(path, "preset", data["preset"], str, "a string (a preset of python -m nnrl.train)")
  methods = need(path, "methods", data["methods"], list, "a list of method names")
  if not methods or not all(isinstance(m, str) for m in methods):
    raise UsageError(f"{path}: 'methods' must be a non-empty list of method names")
  seeds = need(path, "seeds", data["seeds"], int, "an integer")
  first_seed = need(path, "first_seed", data.get("first_seed", 0), int, "an integer")
  if first_seed < 0:
    raise UsageError(f"{path}: 'first_seed' must be >= 0, got {first_seed}")
  episodes = need(path, "episodes", data["episodes"], int, "an integer")
  design = need(path, "design", data.get("design", DESIGNS[0]), str, "a string")
  if design not in DESIGNS:
    raise UsageError(f"{path}: unknown design {design!r}: choose from {', '.join(DESIGNS)}")
  proposed = need(path, "proposed", data.get("proposed", methods[0]), str, "a string")
  if proposed not in methods:
    raise UsageError(f"{path}: 'proposed' {proposed!r} is not one of the methods ({', '.join(methods)})")
  settings = _settings_table(f"{path}: [settings]", data.get("settings", {}))

  factors_data = data.get("factors", {})
  if not isinstance(factors_data, dict):
    raise UsageError(f"{path}: 'factors' must be a table of factors, got {type_name(factors_data)}")
  factors = {}
  for factor, levels in factors_data.items():
    where = f"{path}: [factors.{factor}]"
    check_name(path, "factor", factor)
    if not isinstance(levels, dict) or not levels:
      raise UsageError(f"{where} must be a table of named levels (one of them the base level, {{}})")
    factors[factor] = {}
    for level, table in levels.items():
      check_name(where, "level", level)
      factors[factor][level] = _settings_table(f"{where} level {level!r}", table)
    base = [level for level, table in factors[factor].items() if not table]
    if len(base) != 1:
      raise UsageError(f"{where} has {len(base)} base levels ({{}}), expected exactly one: the preset's own value"
                       + (f" ({', '.join(base)})" if base else ""))
    if len(levels) < 2:
      raise UsageError(f"{where} has only its base level: give it at least one other level")
  if design == "full-factorial":
    for (f1, l1), (f2, l2) in itertools.combinations(factors.items(), 2):
      shared = set().union(*l1.values()) & set().union(*l2.values())
      if shared:
        raise UsageError(f"{path}: factors {f1!r} and {f2!r} both set {sorted(shared)[0]!r}: a full-factorial "
                         "design would combine two values of it")

  cells_data = data.get("cells", {})
  if not isinstance(cells_data, dict):
    raise UsageError(f"{path}: 'cells' must be a table of named cells, got {type_name(cells_data)}")
  cells = {}
  for cell, table in cells_data.items():
    check_name(path, "cell", cell)
    if cell == BASE_CELL:
      raise UsageError(f"{path}: [cells.{cell}]: {BASE_CELL!r} is the name of the design's base cell")
    cells[cell] = _settings_table(f"{path}: [cells.{cell}]", table)
  if not factors and not cells:
    raise UsageError(f"{path}: the spec has no factors and no cells: nothing to compare")
  executor = need(path, "executor", data.get("executor", {}), dict, "a table ([executor]; nnrl.studies.executors)")
  spec = Spec(path=path, name=name, preset=preset, methods=tuple(methods), seeds=seeds, episodes=episodes,
              design=design, proposed=proposed, settings=settings, factors=factors, cells=cells,
              first_seed=first_seed, executor=executor)
  names = [cell.name for cell in design_cells(spec)]
  spec = dataclasses.replace(spec, stages=parse_stages(path, data.get("stages", []), spec, names))
  return dataclasses.replace(spec, hypotheses=parse_hypotheses(path, data.get("hypotheses", []), spec, names))


def _combinations(spec: Spec) -> list[tuple[tuple[str, str], ...]]:
  """The non-base levels of each cell of the design, base cell first."""
  others = {f: [l for l, table in levels.items() if table] for f, levels in spec.factors.items()}
  if spec.design == "one-at-a-time":
    return [()] + [((f, l),) for f, levels in others.items() for l in levels]
  choices = [[None] + levels for levels in others.values()]
  return [tuple((f, l) for f, l in zip(others, combo) if l is not None) for combo in itertools.product(*choices)]


def design_cells(spec: Spec) -> list[Cell]:
  """Every cell of the study, in order: the design's (base first), then the extra cells."""
  cells = []
  for levels in _combinations(spec):
    changes = {}
    for factor, level in levels:
      changes.update(spec.factors[factor][level])
    name = "+".join(f"{f}={l}" for f, l in levels) or BASE_CELL
    cells.append(Cell(name, levels, {"episodes": spec.episodes, **spec.settings, **changes}, changes))
  for name, table in spec.cells.items():
    cells.append(Cell(name, (), {"episodes": spec.episodes, **spec.settings, **table}, dict(table), extra=True))
  for cell in cells:
    if len(cell.name) > 200:
      raise UsageError(f"{spec.path}: cell name {cell.name[:60]!r}... is longer than 200 characters (it names a "
                       "folder): use shorter factor and level names")
  return cells


def train_config(spec: Spec, settings: dict[str, Any], out: str, source: str) -> TrainConfig:
  """The TrainConfig of a cell, its settings type-checked as a config.json's are."""
  data = config_to_json(TrainConfig())
  data.update(preset=spec.preset, methods=list(spec.methods), seeds=spec.seeds, first_seed=spec.first_seed, out=out,
              progress=False, render=False, **settings)
  return config_from_json(data, source)


def check_cells(spec: Spec, study_dir: str) -> list[Cell]:
  """Every cell, checked by ``make_plan`` as its command line will be; raises UsageError.

  Each table is checked alone first (so that an error names the table that holds the bad
  value), then every cell, for the combinations of a full-factorial design.
  """
  tables = [("[settings]", {})]
  tables += [(f"[factors.{f}] level {l!r}", t) for f, levels in spec.factors.items() for l, t in levels.items()]
  tables += [(f"[cells.{c}]", t) for c, t in spec.cells.items()]
  for where, table in tables:  # each on top of [settings], as its cells have it
    _plan(spec, {"episodes": spec.episodes, **spec.settings, **table}, study_dir, f"{spec.path}: {where}")
  cells = design_cells(spec)
  for cell in cells:
    _plan(spec, cell.settings, cell_dir(study_dir, cell), f"{spec.path}: cell {cell.name!r}")
  return cells


def _plan(spec: Spec, settings: dict[str, Any], out: str, where: str) -> None:
  config = train_config(spec, settings, out, where)
  try:
    make_plan(config)
  except UsageError as error:
    raise UsageError(f"{where}: {error}") from None


def stage_cells(spec: Spec, stage: Stage) -> list[Cell]:
  """The cells of one stage, with its episodes (``spec.stage_spec(stage)``'s cells it names)."""
  return [cell for cell in design_cells(spec.stage_spec(stage)) if stage.cells is None or cell.name in stage.cells]


def stage_dir(study_dir: str, stage: Stage) -> str:
  """A stage's folder: ``<study>/<stage>``, or the study folder for a spec without [[stages]]."""
  return os.path.join(study_dir, stage.name) if stage.name else study_dir


def check_stage_cells(spec: Spec, stage: Stage, study_dir: str) -> list[Cell]:
  """:func:`check_cells` of one stage's spec, keeping the stage's cells; an error names the stage."""
  try:
    cells = check_cells(spec.stage_spec(stage), stage_dir(study_dir, stage))
  except UsageError as error:
    if not stage.name:
      raise
    raise UsageError(str(error).replace(f"{spec.path}: ", f"{spec.path}: [[stages]] {stage.name!r}: ", 1)) from None
  return [cell for cell in cells if stage.cells is None or cell.name in stage.cells]


def cell_dir(study_dir: str, cell: Cell | str) -> str:
  """A cell's run folder, ``<study or stage folder>/cells/<cell>`` (a Cell or its name)."""
  return os.path.join(study_dir, "cells", cell if isinstance(cell, str) else cell.name)


def flag_arguments(settings: dict[str, Any]) -> list[str]:
  """``settings`` as ``python -m nnrl.train`` flags: ``--name=value``, ``--name`` / ``--no-name``."""
  args = []
  for key, value in settings.items():
    flag = key.replace("_", "-")
    if isinstance(value, bool):
      args.append(f"--{flag}" if value else f"--no-{flag}")
    else:
      args.append(f"--{flag}={value!r}" if isinstance(value, float) else f"--{flag}={value}")
  return args


def train_command(spec: Spec, cell: Cell, study_dir: str, resume: bool) -> list[str]:
  """The arguments of ``python -m nnrl.train`` that run (or, with ``resume``, continue) the cell."""
  out = cell_dir(study_dir, cell)
  if resume:
    return ["--resume", out, "--no-progress"]
  return ["--preset", spec.preset, "--methods", *spec.methods, "--seeds", str(spec.seeds),
          "--first-seed", str(spec.first_seed), *flag_arguments(cell.settings), "--out", out, "--no-render",
          "--no-progress"]
