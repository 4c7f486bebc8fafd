"""A study's stages and its declared hypotheses: the ``[[stages]]`` and ``[[hypotheses]]`` of a spec.

A stage is one ordered pass over some of the spec's cells with seeds of its own; a stage whose
seeds overlap an earlier stage's is refused unless it is marked ``reuse = true``. A
hypothesis names a score, a statistic, a direction and an ordered chain of two or more arms:
the methods of one cell (``cell`` and ``methods``), or one method in several cells (``method``
and ``cells``: does a setting change what a method scores?). It is tested on the seeds of a
stage marked ``confirmatory = true`` (the format, with an
example, is in ``nnrl.studies.spec``; the record, the tests and the report section are
``nnrl.studies.hypotheses``). Everything is checked when the spec is read, before anything
runs: a bad table raises ``UsageError`` naming the file, the table and the value.
"""

import dataclasses
import json
from collections.abc import Sequence

from nnrl.settings.config import UsageError
from nnrl.studies.toml_checks import check_keys, check_name, need, table_list

STAGE_KEYS = ("name", "cells", "seeds", "first_seed", "episodes", "confirmatory", "reuse")
HYPOTHESIS_KEYS = ("name", "stage", "cell", "methods", "method", "cells", "score", "statistic", "direction")
# The scores of a cell's runs that a study reports and a hypothesis may name (nnrl.studies.report).
SCORES = {
    "training": "training (mean return of the last 100 training episodes)",
    "training-all": "training, all episodes (mean return of every training episode)",
    "evaluation": "evaluation (mean return of the greedy evaluation episodes)",
}
HYPOTHESIS_STATISTICS = ("mean", "variance")
DIRECTIONS = {"greater": ">", "less": "<"}


@dataclasses.dataclass(frozen=True)
class Stage:
  """One pass of a study over some of its cells, with its own seeds (module docstring).

  Attributes:
    name: its folder under the study folder ("" for the one stage of a spec without [[stages]]:
      the study folder itself).
    cells: the names of its cells, in the spec's order (None: every cell).
    seeds, first_seed, episodes: its runs are seeds first_seed .. first_seed + seeds - 1 of
      every method, each of ``episodes`` training episodes.
    confirmatory: its seeds test the spec's [[hypotheses]].
    reuse: its seeds may overlap an earlier stage's.
  """

  name: str
  cells: tuple[str, ...] | None
  seeds: int
  first_seed: int
  episodes: int
  confirmatory: bool = False
  reuse: bool = False

  @property
  def seed_range(self) -> range:
    return range(self.first_seed, self.first_seed + self.seeds)

  def normalised(self) -> dict:
    return {"name": self.name, "cells": None if self.cells is None else list(self.cells), "seeds": self.seeds,
            "first_seed": self.first_seed, "episodes": self.episodes, "confirmatory": self.confirmatory,
            "reuse": self.reuse}


@dataclasses.dataclass(frozen=True)
class Hypothesis:
  """A declared, directional claim about a chain of arms, tested on a confirmatory stage's seeds.

  An arm is a (cell, method): the runs of one method in one cell. A hypothesis compares the
  methods of one cell (``cells`` empty), or one method across cells (``cell`` empty, ``methods``
  that one method, ``cells`` the chain).

  Attributes:
    name: its name in the report.
    stage: the stage whose seeds test it ("" for a spec without [[stages]]).
    cell: the cell whose methods it compares ("" when it compares cells).
    score: a key of :data:`SCORES`.
    statistic: "mean" or "variance" (ddof=0) of the score over the seeds.
    direction: "greater" (arm 0 > arm 1 > ...) or "less" (<).
    methods: two methods or an ordered chain of more; or the one method compared across ``cells``.
    first_seed, seeds, episodes: the stage's (part of what was declared).
    cells: two cells or an ordered chain of more, whose runs of ``methods[0]`` it compares; or ().
  """

  name: str
  stage: str
  cell: str
  score: str
  statistic: str
  direction: str
  methods: tuple[str, ...]
  first_seed: int
  seeds: int
  episodes: int
  cells: tuple[str, ...] = ()

  @property
  def arms(self) -> list[tuple[str, str]]:
    """The chain's (cell, method) arms, in the declared order."""
    if self.cells:
      return [(cell, self.methods[0]) for cell in self.cells]
    return [(self.cell, method) for method in self.methods]

  @property
  def pairs(self) -> list[tuple[tuple[str, str], tuple[str, str]]]:
    """The adjacent pairs of arms: the tests that together make the hypothesis."""
    return list(zip(self.arms, self.arms[1:]))

  def label(self, arm: tuple[str, str]) -> str:
    """How the report names an arm: its method, or across cells its cell."""
    return arm[0] if self.cells else arm[1]

  def claim(self) -> str:
    """``asga > csga-kaiming > csga-xavier``, or across cells ``asga: both > base``."""
    chain = f" {DIRECTIONS[self.direction]} ".join(self.label(arm) for arm in self.arms)
    return f"{self.methods[0]}: {chain}" if self.cells else chain

  def where(self) -> str:
    """The runs it reads: ``cell base``, or ``cells both, base``."""
    return f"cells {', '.join(self.cells)}" if self.cells else f"cell {self.cell}"

  def normalised(self) -> dict:
    """What was declared, every default filled in: what the record and its digest hold.

    A hypothesis across cells records ``cells`` and ``method`` where one within a cell records
    ``cell`` and ``methods`` (whose records, and digests, are what they were before cells could
    be compared).
    """
    arms = ({"cells": list(self.cells), "method": self.methods[0]} if self.cells else
            {"cell": self.cell, "methods": list(self.methods)})
    return {"name": self.name, "stage": self.stage, **arms, "score": self.score, "statistic": self.statistic,
            "direction": self.direction, "first_seed": self.first_seed, "seeds": self.seeds,
            "episodes": self.episodes}


def parse_stages(path: str, data, spec, cell_names: list[str]) -> tuple[Stage, ...]:
  """The [[stages]], checked: names, cells, seeds that are fresh unless marked ``reuse = true``.

  ``spec``: the spec without its stages (its seeds, first seed and episodes are the defaults).
  """
  stages = []
  for index, table in enumerate(table_list(path, "stages", data), 1):
    where = f"{path}: [[stages]] {index}"
    check_keys(where, table, STAGE_KEYS, "a stage")
    if "name" not in table:
      raise UsageError(f"{where}: key 'name' is missing (it names the stage's folder)")
    name = need(where, "name", table["name"], str, "a string")
    check_name(where, "stage", name)
    where = f"{path}: [[stages]] {name!r}"
    if any(stage.name == name for stage in stages):
      raise UsageError(f"{where}: a second stage of that name: each stage needs its own (it names a folder)")
    cells = table.get("cells")
    if cells is not None:
      if not isinstance(cells, list) or not cells or not all(isinstance(c, str) for c in cells):
        raise UsageError(f"{where}: 'cells' must be a non-empty list of cell names, got {json.dumps(cells)}")
      unknown = [c for c in cells if c not in cell_names]
      if unknown:
        raise UsageError(f"{where}: {unknown[0]!r} is not a cell of the spec: its cells are {', '.join(cell_names)}")
      cells = tuple(c for c in cell_names if c in cells)
    seeds = need(where, "seeds", table.get("seeds", spec.seeds), int, "an integer")
    first_seed = need(where, "first_seed", table.get("first_seed", spec.first_seed), int, "an integer")
    episodes = need(where, "episodes", table.get("episodes", spec.episodes), int, "an integer")
    confirmatory = need(where, "confirmatory", table.get("confirmatory", False), bool, "true or false")
    reuse = need(where, "reuse", table.get("reuse", False), bool, "true or false")
    for key, value, least in (("seeds", seeds, 1), ("first_seed", first_seed, 0), ("episodes", episodes, 1)):
      if value < least:
        raise UsageError(f"{where}: {key!r} must be >= {least}, got {value}")
    stage = Stage(name, cells, seeds, first_seed, episodes, confirmatory, reuse)
    for earlier in stages:
      if reused_from([earlier], stage) and not reuse:
        raise UsageError(f"{where}: seeds {_seeds(stage.seed_range)} overlap stage {earlier.name!r}'s seeds "
                         f"{_seeds(earlier.seed_range)}: a stage's seeds must be fresh (never run by an earlier "
                         "stage of the study), or mark the stage reuse = true (its report says so)")
    stages.append(stage)
  return tuple(stages)


def reused_from(earlier: Sequence[Stage], stage: Stage) -> list[str]:
  """The names of the ``earlier`` stages whose seeds ``stage`` runs again."""
  return [other.name for other in earlier
          if max(stage.first_seed, other.first_seed) < min(stage.seed_range.stop, other.seed_range.stop)]


def _seeds(seeds: range) -> str:
  return f"{seeds.start}" if len(seeds) == 1 else f"{seeds.start}-{seeds.stop - 1}"


def parse_hypotheses(path: str, data, spec, cell_names: list[str]) -> tuple[Hypothesis, ...]:
  """The [[hypotheses]], checked against the stages, cells, scores and methods of ``spec`` (with its stages)."""
  stages = {stage.name: stage for stage in spec.run_stages()}
  confirmatory = [stage.name for stage in spec.stages if stage.confirmatory]
  hypotheses = []
  for index, table in enumerate(table_list(path, "hypotheses", data), 1):
    where = f"{path}: [[hypotheses]] {index}"
    check_keys(where, table, HYPOTHESIS_KEYS, "a hypothesis")
    name = need(where, "name", table.get("name", f"H{index}"), str, "a string")
    check_name(where, "hypothesis", name)
    where = f"{path}: [[hypotheses]] {name!r}"
    if any(h.name == name for h in hypotheses):
      raise UsageError(f"{where}: a second hypothesis of that name: each needs its own")
    across = "cells" in table or "method" in table  # one method in several cells
    if across and ("cell" in table or "methods" in table):
      raise UsageError(f"{where}: give 'cell' and 'methods' (a cell's methods compared) or 'method' and 'cells' "
                       "(one method compared across cells), not both")
    arms = ("method", "cells") if across else ("cell", "methods")
    missing = [k for k in (arms[0], "score", "direction", arms[1]) if k not in table]
    if missing:
      raise UsageError(f"{where}: key {missing[0]!r} is missing")
    if not spec.stages:
      if "stage" in table:
        raise UsageError(f"{where}: 'stage' names a stage, but the spec has no [[stages]]: leave it out (the "
                         "study's seeds test it)")
      stage = stages[""]
    else:
      if "stage" not in table and len(confirmatory) != 1:
        raise UsageError(f"{where}: key 'stage' is missing: name the confirmatory stage whose seeds test it ("
                         + (f"one of {', '.join(confirmatory)})" if confirmatory else "no stage is confirmatory = "
                            "true)"))
      stage_name = need(where, "stage", table.get("stage", confirmatory[0] if confirmatory else ""), str,
                         "a string")
      if stage_name not in stages:
        raise UsageError(f"{where}: stage {stage_name!r} is not a stage of the spec: its stages are "
                         f"{', '.join(stages)}")
      stage = stages[stage_name]
      if not stage.confirmatory:
        raise UsageError(f"{where}: stage {stage_name!r} is not confirmatory: a hypothesis is tested on a stage "
                         "marked confirmatory = true, whose seeds did not choose it")
    in_stage = cell_names if stage.cells is None else stage.cells
    of_stage = f"stage {stage.name!r}" if stage.name else "the spec"
    if across:
      cells = _chain(where, "cells", table["cells"], "cells")
      unknown = [c for c in cells if c not in in_stage]
      if unknown:
        raise UsageError(f"{where}: cell {unknown[0]!r} is not a cell of {of_stage}: its cells are {', '.join(in_stage)}")
      cell = ""
    else:
      cell = need(where, "cell", table["cell"], str, "a string")
      if cell not in in_stage:
        raise UsageError(f"{where}: cell {cell!r} is not a cell of {of_stage}: its cells are {', '.join(in_stage)}")
      cells = ()
    score = need(where, "score", table["score"], str, "a string")
    if score not in SCORES:
      raise UsageError(f"{where}: unknown score {score!r}: choose from {', '.join(SCORES)}")
    statistic = need(where, "statistic", table.get("statistic", "mean"), str, "a string")
    if statistic not in HYPOTHESIS_STATISTICS:
      raise UsageError(f"{where}: unknown statistic {statistic!r}: choose from {', '.join(HYPOTHESIS_STATISTICS)}")
    direction = need(where, "direction", table["direction"], str, "a string")
    if direction not in DIRECTIONS:
      raise UsageError(f"{where}: unknown direction {direction!r}: choose from {', '.join(DIRECTIONS)} "
                       "(the chain's first > second > ..., or <)")
    if across:
      methods = (need(where, "method", table["method"], str, "a string"),)
    else:
      methods = _chain(where, "methods", table["methods"], "methods")
    unknown = [m for m in methods if m not in spec.methods]
    if unknown:
      raise UsageError(f"{where}: {unknown[0]!r} is not one of the spec's methods ({', '.join(spec.methods)})")
    hypotheses.append(Hypothesis(name, stage.name, cell, score, statistic, direction, methods,
                                 stage.first_seed, stage.seeds, stage.episodes, cells))
  return tuple(hypotheses)


def _chain(where: str, key: str, value, what: str) -> tuple[str, ...]:
  """A hypothesis's ordered chain of two or more distinct names (its ``methods`` or ``cells``)."""
  if not isinstance(value, list) or len(value) < 2 or not all(isinstance(v, str) for v in value):
    raise UsageError(f"{where}: {key!r} must be a list of two {what} or an ordered chain of more, got "
                     f"{json.dumps(value)}")
  if len(set(value)) != len(value):
    raise UsageError(f"{where}: {key!r} names a {what[:-1]} twice: {' '.join(value)}")
  return tuple(value)
