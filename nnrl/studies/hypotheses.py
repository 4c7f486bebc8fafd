"""A study's declared hypotheses: their record, their tests, and study.md's "Confirmatory tests".

A confirmatory stage tests the spec's ``[[hypotheses]]`` (``nnrl.studies.stages``) on seeds
that no earlier stage ran. So that the hypotheses cannot follow the data they are tested on:

* when the stage starts (before its first cell trains) the runner writes ``hypotheses.json``
  in the study folder: every hypothesis as declared (its stage's seeds and episodes
  included), the sha256 of their canonical JSON (sorted keys, no spaces, sorted by name), the
  time, and the spec file's own sha256;
* from then on a spec whose hypotheses give another digest is refused in one line, before
  anything is read from the cells or written; so is a confirmatory stage that has started
  without a record (hypotheses declared after its seeds ran).

The tests (:func:`evaluate`): each adjacent pair of a hypothesis's arms, ``a > b`` (or
``<``), is one test of the family, where an arm is one method's runs in one cell (the methods
of a cell, or one method across cells): the per-seed scores of the two arms on the stage's
seeds, paired by seed; the estimate ``statistic(a) - statistic(b)`` with a 95% paired
percentile-bootstrap interval, and a one-sided paired randomisation p-value
(``nnrl.analysis.stats``). Holm's procedure over every test of every hypothesis keeps the
family-wise error rate at 0.05; a hypothesis is confirmed when each of its tests is
rejected, so a chain ``a > b > c`` needs ``a > b`` and ``b > c``.
"""

import datetime
import hashlib
import json
import os
from collections.abc import Sequence

import numpy as np

from nnrl.analysis import stats
from nnrl.analysis.report import seed_ranges
from nnrl.runs import run_folder
from nnrl.settings.config import UsageError
from nnrl.studies.report import load_method, study_csv
from nnrl.studies.spec import Spec, Stage, cell_dir, stage_dir
from nnrl.studies.stages import reused_from

FILE = "hypotheses.json"
CSV_FILE = "confirmatory.csv"
FORMAT = "nnrl-hypotheses/1"
CSV_FIELDS = ("hypothesis", "stage", "cell", "score", "statistic", "direction", "test", "first", "second", "seeds",
              "runs", "estimate", "low", "high", "correlation", "p", "holm_p", "rejected", "confirmed")


def canonical(declared: Sequence[dict]) -> str:
  """The canonical JSON of normalised hypotheses: sorted by name, sorted keys, no spaces, ASCII."""
  return json.dumps(sorted(declared, key=lambda h: h["name"]), sort_keys=True, separators=(",", ":"),
                    ensure_ascii=True)


def digest(declared: Sequence[dict]) -> str:
  """sha256 (hex) of :func:`canonical`."""
  return hashlib.sha256(canonical(declared).encode()).hexdigest()


def declared(spec: Spec) -> list[dict]:
  return [h.normalised() for h in spec.hypotheses]


def read_record(study_dir: str) -> dict | None:
  """The study's ``hypotheses.json``, or None; UsageError if it is not one nnrl wrote, whole."""
  path = os.path.join(study_dir, FILE)
  if not os.path.isfile(path):
    return None
  try:
    with open(path) as f:
      record = json.load(f)
  except (OSError, ValueError) as error:
    raise UsageError(f"{path} cannot be read ({type(error).__name__}): the declared hypotheses' record is "
                     "damaged; restore it from where it was committed") from None
  if (not isinstance(record, dict) or record.get("format") != FORMAT or not isinstance(record.get("hypotheses"), list)
      or record.get("digest") != digest(record["hypotheses"])):
    raise UsageError(f"{path} is not the record nnrl.study wrote (its format or its digest does not match its "
                     "hypotheses): restore it from where it was committed")
  return record


def _first_difference(recorded: Sequence[dict], now: Sequence[dict]) -> str:
  before, after = {h["name"]: h for h in recorded}, {h["name"]: h for h in now}
  for name in before:
    if name not in after:
      return f"hypothesis {name!r} was removed"
  for name in after:
    if name not in before:
      return f"hypothesis {name!r} was added"
  for name, was in before.items():
    for key in sorted(set(was) | set(after[name])):
      if was.get(key) != after[name].get(key):
        return (f"hypothesis {name!r} has {key} {json.dumps(after[name].get(key))}, declared as "
                f"{json.dumps(was.get(key))}")
  return "the hypotheses differ"


def check_record(spec: Spec, study_dir: str, started: Sequence[str]) -> dict | None:
  """Refuses hypotheses changed since their record, or a confirmatory stage started without one.

  Args:
    spec: the spec as read now.
    study_dir: the study folder.
    started: the names of the stages whose cells have begun (a cell folder with a run).

  Returns:
    The record, or None where none is written yet. Reads only.
  """
  record = read_record(study_dir)
  path = os.path.join(study_dir, FILE)
  if record is None:
    for stage in spec.run_stages():
      if stage.confirmatory and stage.name in started:
        what = f"stage {stage.name!r}" if stage.name else "the study"
        raise UsageError(f"{spec.path}: {what} has begun training, but no hypotheses were recorded before it did "
                         f"({path} is missing): its seeds can no longer test hypotheses declared now; run the "
                         "confirmatory stage on fresh seeds in a new study (--out)")
    return None
  now = digest(declared(spec))
  if now != record["digest"]:
    what = f"stage {record.get('stage')!r}" if record.get("stage") else "the study"
    raise UsageError(f"{spec.path}: the [[hypotheses]] changed after {what} started "
                     f"({_first_difference(record['hypotheses'], declared(spec))}; recorded in {path}, sha256 "
                     f"{record['digest'][:12]}..., now {now[:12]}...): a declared hypothesis cannot change once its "
                     "seeds have run; restore it, or test new hypotheses in a new study (--out) on fresh seeds")
  return record


def write_record(spec: Spec, study_dir: str, stage: Stage) -> dict:
  """Records the hypotheses as ``stage`` starts (once: an existing record, checked, is kept)."""
  existing = read_record(study_dir)
  if existing is not None:
    return existing
  with open(spec.path, "rb") as f:
    spec_sha256 = hashlib.sha256(f.read()).hexdigest()
  now = declared(spec)
  record = {"format": FORMAT, "digest": digest(now), "stage": stage.name,
            "recorded": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "spec": spec.path, "spec_sha256": spec_sha256, "hypotheses": sorted(now, key=lambda h: h["name"])}
  run_folder.write_json_atomic(os.path.join(study_dir, FILE), record)
  return record


def evaluate(spec: Spec, study_dir: str, reps: int = stats.RESAMPLES) -> list[dict]:
  """Every test of every hypothesis (one row per adjacent pair), Holm-corrected (module docstring)."""
  stages = {stage.name: stage for stage in spec.run_stages()}
  rows = []
  for h in spec.hypotheses:
    folder = stage_dir(study_dir, stages[h.stage])
    data = {arm: load_method(cell_dir(folder, arm[0]), arm[1]) for arm in h.arms}
    for first, second in h.pairs:
      # Paired by seed index: the arms of a seed share its key (markdown's "Why paired").
      by_seed = dict(zip(data[second]["seeds"], data[second][h.score]))
      seeds = [s for s in data[first]["seeds"] if s in by_seed]
      x = [dict(zip(data[first]["seeds"], data[first][h.score]))[s] for s in seeds]
      y = [by_seed[s] for s in seeds]
      both = [(s, p, q) for s, p, q in zip(seeds, x, y) if p is not None and q is not None]
      a, b = h.label(first), h.label(second)
      row = {"hypothesis": h.name, "stage": h.stage, "cell": h.cell or f"{first[0]} vs {second[0]}",
             "score": h.score, "statistic": h.statistic,
             "test": f"{h.methods[0] + ': ' if h.cells else ''}{a} {'>' if h.direction == 'greater' else '<'} {b}",
             "first": a, "second": b,
             "seeds": seed_ranges(s for s, _, _ in both), "runs": len(both), "direction": h.direction}
      if both:
        e = stats.difference(x, y, h.statistic, resamples=reps, paired=True)
        p, q = np.array([p for _, p, _ in both]), np.array([q for _, _, q in both])
        correlated = len(both) > 2 and np.std(p) > 0 and np.std(q) > 0
        row.update(estimate=e.value, low=e.low, high=e.high,
                   correlation=float(np.corrcoef(p, q)[0, 1]) if correlated else float("nan"),
                   p=stats.paired_permutation_p(x, y, h.statistic, h.direction))
      else:
        row.update(p=float("nan"))
      rows.append(row)
  adjusted, rejected = stats.holm([row["p"] for row in rows])
  for row, holm_p, reject in zip(rows, adjusted, rejected):
    row.update(holm_p=float(holm_p), rejected=bool(reject))
  confirmed = {h.name: all(r["rejected"] for r in rows if r["hypothesis"] == h.name) for h in spec.hypotheses}
  for row in rows:
    row["confirmed"] = confirmed[row["hypothesis"]]
  return rows


def seeds_note(spec: Spec, stage: Stage) -> str:
  """Whether a stage's seeds are fresh, for the reports: which earlier stages' seeds it reruns."""
  stages = spec.run_stages()
  reused = reused_from(stages[:stages.index(stage)], stage)
  if reused:
    also = ", so they may have taken part in choosing the hypotheses" if stage.confirmatory else ""
    return f"NOT fresh: it reruns seeds of {', '.join(repr(r) for r in reused)} (reuse = true){also}"
  if len(stages) == 1:
    return "the study's only stage"
  return "fresh: no earlier stage of the study ran them" if stages.index(stage) else "the study's first stage"


def markdown(spec: Spec, record: dict | None, rows: Sequence[dict]) -> list[str]:
  """study.md's "Confirmatory tests" section (empty without hypotheses)."""
  if not spec.hypotheses:
    return []
  stages = {stage.name: stage for stage in spec.run_stages()}
  tests = len(rows)
  number = lambda value, digits=3: "-" if not np.isfinite(value) else f"{value:.{digits}g}"
  lines = ["", "## Confirmatory tests", ""]
  if record is not None:
    where = f"stage `{record['stage']}`" if record.get("stage") else "the study"
    lines.append(f"Declared before their seeds ran: {len(spec.hypotheses)} hypotheses, recorded in `{FILE}` when "
                 f"{where} started ({record['recorded']}; sha256 of their canonical JSON `{record['digest']}`); "
                 "a hypothesis changed since would have been refused.")
  lines += ["", "| hypothesis | as declared | cell | score | statistic | seeds | seeds fresh? |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
  for h in spec.hypotheses:
    stage = stages[h.stage]
    lines.append(f"| {h.name} | {h.claim()} | {h.cell or ', '.join(h.cells)} | {h.score} | {h.statistic} | "
                 f"{seed_ranges(stage.seed_range)}{f' (stage {stage.name})' if stage.name else ''} | "
                 f"{seeds_note(spec, stage)} |")
  lines += ["", f"| hypothesis | test | seeds | runs | estimate [95% CI] | r | p (one-sided) | Holm p | "
            "rejected |", "| --- | --- | --- | ---: | --- | ---: | ---: | ---: | --- |"]
  for row in rows:
    e = stats.Estimate(row.get("estimate", float("nan")), row.get("low", float("nan")), row.get("high", float("nan")))
    lines.append(f"| {row['hypothesis']} | {row['test']} | {row['seeds']} | {row['runs']} | {e.format(2, signed=True)} "
                 f"| {number(row.get('correlation', float('nan')), 2)} | {number(row['p'])} | "
                 f"{number(row['holm_p'])} | {'yes' if row['rejected'] else 'no'} |")
  lines += ["", "| hypothesis | as declared | verdict |", "| --- | --- | --- |"]
  for h in spec.hypotheses:
    mine = [r for r in rows if r["hypothesis"] == h.name]
    failed = [r["test"] for r in mine if not r["rejected"]]
    verdict = "confirmed" if mine and not failed else "not confirmed" + (
        f" ({', '.join(failed)} not rejected)" if len(mine) > 1 else "")
    lines.append(f"| {h.name} | {h.claim()}, {h.statistic} {h.score}, {h.where()} | {verdict} |")
  lines += ["", f"How: the family is every test of every declared hypothesis, {tests} in all: a hypothesis of two "
            "methods is one test, an ordered chain a > b > c one test per adjacent pair (a > b, b > c), and a chain "
            f"is confirmed only when each of its pairs is. Holm's step-down procedure over the {tests} one-sided "
            f"p-values keeps the family-wise error rate at {stats.ALPHA} (the i-th smallest p times {tests} - i + 1, "
            "made non-decreasing; rejected at <= 0.05). The estimate is statistic(first) - statistic(second) over the "
            "seeds both methods scored (mean, or variance with ddof=0), its interval a 95% percentile bootstrap that "
            f"resamples seeds, both methods of a seed together ({stats.RESAMPLES:,} resamples); r is the two methods' "
            "correlation over seeds.",
            "", "Why paired: every method of a cell trains seed k from the one key PRNGKey(k), and nnrl's agents split "
            "that key the same way whatever the method, so seed k's methods start their episodes from the same "
            "states, draw their actions from the same noise, start from the same critic and are evaluated from the "
            "same starts; only the actor's initialisation and update differ. The per-seed difference removes what "
            "the seed shares with both. A hypothesis across cells pairs seed k of one cell with seed k of the other "
            "for the same reason: both train from PRNGKey(k), split the same way, so they share the critic's "
            "initialisation and, up to where the cells' settings make them diverge, the same noise; where the "
            "settings change what the key draws (the start states, say) the pairing shares less, and r says how "
            "much it shares.",
            "", "Which test: a one-sided paired randomisation test. Under the null hypothesis the two scores of a "
            "seed are exchangeable, so each of the 2^n ways of swapping them within seeds is equally likely; p is "
            "the share of swaps whose statistic is at least the observed one (for the mean, the sign-flip test of "
            f"the per-seed differences). Exact up to {stats.EXACT_SEEDS} seeds; beyond, {stats.PERMUTATIONS:,} random "
            "swaps with p = (1 + k) / (1 + B), never 0. Chosen over a paired t-test because the returns are bounded "
            "at 195 and often bimodal (a run balances or stays near a random policy's return), where a t-test's "
            "normal approximation is doubtful at 32 seeds; the randomisation test needs no distribution, and the "
            "same swap test serves a difference of variances."]
  return lines


def write_csv(study_dir: str, rows: Sequence[dict]) -> None:
  run_folder.write_atomic(os.path.join(study_dir, CSV_FILE), study_csv(rows, CSV_FIELDS))

