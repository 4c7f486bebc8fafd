"""A study in stages and its declared hypotheses, through ``nnrl.study.main``, with made-up cells.

The cells are not trained: ``CellLoop._train`` is replaced by one that writes a finished nnrl run
folder (config.json as ``nnrl.train`` writes it, results, metrics, table.md) with scores chosen
here, so that every test's p-values and verdicts are known by hand. What is checked:

* stages run in order, each in its own folder, on the seeds it names;
* a confirmatory stage waits for its hypotheses (exit 2, the screen's report written), then
  records them with their digest before its first cell;
* a hypothesis changed, added or removed after that is refused in one line, nothing written; so
  is a confirmatory stage that began without a record, and a record that was edited;
* a seed range that overlaps an earlier stage's is refused, and accepted with reuse = true
  (the report says the seeds are not fresh);
* a chain is confirmed only when each adjacent pair is, with Holm over every pair;
* every bad [[stages]] or [[hypotheses]] table is one line, exit 2, nothing written.
"""

import csv
import json
import os
import textwrap

import pytest
from cli_helpers import snapshot as _snapshot

from nnrl import study
from nnrl.studies import hypotheses, report, runner
from nnrl.studies.spec import design_cells, load_spec, train_config
from nnrl.runs import run_folder
from nnrl.settings.config import config_to_json

HEAD = """
name = "s"
preset = "vectorised"
methods = ["asga", "csga-kaiming", "csga-xavier"]
seeds = 8
episodes = 50

[settings]
explain = false

[cells.other]
reset_noise = 0.0
"""
SCREEN = """
[[stages]]
name = "screen"
"""
CONFIRM = """
[[stages]]
name = "confirm"
cells = ["base"]
first_seed = 8
confirmatory = true
"""
CHAIN = """
[[hypotheses]]
name = "order"
cell = "base"
score = "training"
direction = "greater"
methods = ["asga", "csga-kaiming", "csga-xavier"]

[[hypotheses]]
name = "xavier"
cell = "base"
score = "training"
direction = "greater"
methods = ["asga", "csga-xavier"]
"""


def scores(cell: str, method: str, seed: int) -> float:
  """Made-up training scores. On seeds 8-15 asga beats both CSGAs on every seed, while
  csga-kaiming beats csga-xavier on seeds 8-11 only, by less than it loses on 12-15; the
  other cell's asga scores 10 less than the base cell's on each of those seeds."""
  if seed < 8:
    return {"asga": 20.0, "csga-kaiming": 30.0, "csga-xavier": 25.0}[method] + seed
  if cell == "other" and method == "asga":  # 10 below the base cell's asga on every fresh seed
    return 50.0 + seed
  return {"asga": 60.0 + seed, "csga-kaiming": 40.0 + (2.0 if seed < 12 else -3.0),
          "csga-xavier": 40.0}[method]


def _fake_train(self, args):
  """Writes the cell's run as nnrl.train would, finished; returns exit code 0."""
  out = args[args.index("--out") + 1] if "--out" in args else args[args.index("--resume") + 1]
  cell = next(c for c in self.cells if c.name == os.path.basename(out))
  config = train_config(self.spec, cell.settings, out, "test")
  os.makedirs(os.path.join(out, "results"), exist_ok=True)
  os.makedirs(os.path.join(out, "metrics"), exist_ok=True)
  run_folder.write_json_atomic(os.path.join(out, "config.json"),
                               {"format": run_folder.FORMAT, **config_to_json(config), "plan": {}})
  seeds = range(config.first_seed, config.first_seed + config.seeds)
  for method in self.spec.methods:
    values = [scores(cell.name, method, seed) for seed in seeds]
    run_folder.write_json_atomic(run_folder.results_path(out, method), {
        "first_seed": config.first_seed, "runs": [{"seed": s, "actor_lr": 0.1} for s in seeds],
        "training": values, "training_all": values, "evaluation": values, "nonfinite_update": [-1] * len(values)})
    lines = ["run,seed,actor_lr,episode,return,length,chosen_prob,update"]
    lines += [f"{run},{seed},0.1,{e},{v:g},{int(v)},0.5,{e}" for run, (seed, v) in enumerate(zip(seeds, values))
              for e in range(3)]
    run_folder.write_atomic(os.path.join(out, "metrics", f"{method}.csv"), "\n".join(lines) + "\n")
  run_folder.write_atomic(os.path.join(out, "table.md"), "made up\n")
  self.trained = getattr(self, "trained", []) + [out]
  return 0


@pytest.fixture(autouse=True)
def fake_training(monkeypatch):
  monkeypatch.setattr(runner.CellLoop, "_train", _fake_train)
  monkeypatch.setattr(runner, "check_physics", lambda *args: None)  # no physics: nothing is trained here
  for figure in ("plot_profiles", "plot_curves", "plot_differences"):  # drawn and tested in test_study_cli
    monkeypatch.setattr(report, figure, lambda path, *args: open(path, "w").close())


def _spec(tmp_path, text):
  path = tmp_path / "spec.toml"
  path.write_text(textwrap.dedent(text))
  return str(path)



def _refused(capsys, tmp_path, argv, message):
  before = _snapshot(tmp_path)
  assert study.main(argv) == 2
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and err.startswith("nnrl.study: error: "), err
  assert message in err, err
  assert _snapshot(tmp_path) == before
  return err


def _rows(path):
  with open(path) as f:
    return list(csv.DictReader(f))


def test_the_confirmatory_stage_waits_for_its_hypotheses_then_records_and_tests_them(tmp_path, capsys):
  out = str(tmp_path / "study")
  spec_path = _spec(tmp_path, HEAD + SCREEN + CONFIRM)
  assert study.main([spec_path, "--out", out]) == 2
  err = capsys.readouterr().err
  assert "stage 'screen' cell 1/2 'base': training" in err and "stage 'screen' done" in err
  assert err.splitlines()[-1].startswith("nnrl.study: error: stage 'confirm' is confirmatory, and ")
  assert "declares no [[hypotheses]]" in err and os.path.join(out, "screen", "study.md") in err
  assert os.path.isfile(os.path.join(out, "screen", "study.md"))
  assert not os.path.exists(os.path.join(out, "confirm")) and not os.path.exists(os.path.join(out, hypotheses.FILE))
  # The screen ran seeds 0-7 of every cell, each cell an nnrl run folder.
  config = run_folder.load_config(os.path.join(out, "screen", "cells", "other"))
  assert (config["seeds"], config["first_seed"], config["reset_noise"]) == (8, 0, 0.0)

  spec_path = _spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN)  # declared from the screen's report
  assert study.main([spec_path, "--out", out]) == 0
  err = capsys.readouterr().err
  assert err.count("finished earlier, kept") == 2 and "stage 'confirm' cell 1/1 'base': training" in err
  record = json.load(open(os.path.join(out, hypotheses.FILE)))
  assert record["stage"] == "confirm" and record["digest"] == hypotheses.digest(record["hypotheses"])
  assert [h["name"] for h in record["hypotheses"]] == ["order", "xavier"]
  assert record["hypotheses"][0]["first_seed"] == 8 and record["hypotheses"][0]["seeds"] == 8
  assert run_folder.load_config(os.path.join(out, "confirm", "cells", "base"))["first_seed"] == 8

  # Three tests: asga > csga-kaiming and asga > csga-xavier win on all 8 seeds (exact sign-flip
  # p = 1/256); csga-kaiming > csga-xavier has differences +2 x 4, -3 x 4 (mean -0.5): p > 0.5.
  # Holm: 1/256 x 3 and 1/256 x 2 (made non-decreasing: 3/256), both rejected; the third not.
  rows = {(r["hypothesis"], r["test"]): r for r in _rows(os.path.join(out, hypotheses.CSV_FILE))}
  first, second, third = (rows[("order", "asga > csga-kaiming")], rows[("order", "csga-kaiming > csga-xavier")],
                          rows[("xavier", "asga > csga-xavier")])
  assert float(first["p"]) == pytest.approx(1 / 256, rel=1e-5) and float(third["p"]) == pytest.approx(1 / 256, rel=1e-5)
  assert float(first["holm_p"]) == pytest.approx(3 / 256, rel=1e-5)
  assert float(third["holm_p"]) == pytest.approx(3 / 256, rel=1e-5)
  assert float(second["p"]) > 0.5 and second["rejected"] == "False"
  assert float(second["estimate"]) == pytest.approx(-0.5) and first["seeds"] == "8-15" and first["runs"] == "8"
  # The chain needs both of its pairs: not confirmed; the pair alone is.
  assert (first["confirmed"], third["confirmed"]) == ("False", "True")
  markdown = open(os.path.join(out, "study.md")).read()
  assert "## Confirmatory tests" in markdown and record["digest"] in markdown
  assert "| order | asga > csga-kaiming > csga-xavier, mean training, cell base | not confirmed " in markdown
  assert "| xavier | asga > csga-xavier, mean training, cell base | confirmed |" in markdown
  assert "one test per adjacent pair" in markdown and "fresh: no earlier stage of the study ran them" in markdown
  assert "| confirm | base | 8-15 | 50 | confirmatory |" in markdown
  stage_md = open(os.path.join(out, "confirm", "study.md")).read()
  assert "8 seeds (seeds 8-15)" in stage_md and "## Claim (b), like for like" in stage_md

  # Started again: nothing trained, the same record, the same tests.
  again = _snapshot(os.path.join(out, "confirm", "cells"))
  assert study.main([spec_path, "--out", out]) == 0
  assert "finished earlier, kept" in capsys.readouterr().err
  assert _snapshot(os.path.join(out, "confirm", "cells")) == again
  assert json.load(open(os.path.join(out, hypotheses.FILE))) == record


@pytest.mark.parametrize("change, message", [
    (lambda text: text.replace('direction = "greater"\nmethods = ["asga", "csga-xavier"]',
                               'direction = "less"\nmethods = ["asga", "csga-xavier"]'),
     "hypothesis 'xavier' has direction \"less\", declared as \"greater\""),
    (lambda text: text.replace('methods = ["asga", "csga-kaiming", "csga-xavier"]\n\n[[h',
                               'methods = ["asga", "csga-kaiming"]\n\n[[h'),
     "hypothesis 'order' has methods [\"asga\", \"csga-kaiming\"], declared as"),
    (lambda text: text + '\n[[hypotheses]]\ncell = "base"\nscore = "evaluation"\ndirection = "greater"\n'
                         'methods = ["asga", "csga-kaiming"]\n', "hypothesis 'H3' was added"),
    (lambda text: text[:text.index('[[hypotheses]]\nname = "xavier"')], "hypothesis 'xavier' was removed"),
])
def test_a_hypothesis_changed_after_the_start_is_refused(tmp_path, capsys, change, message):
  out = str(tmp_path / "study")
  text = HEAD + SCREEN + CONFIRM + CHAIN
  assert study.main([_spec(tmp_path, text), "--out", out]) == 0
  capsys.readouterr()
  err = _refused(capsys, tmp_path, [_spec(tmp_path, change(text)), "--out", out], message)
  assert "changed after stage 'confirm' started" in err and "a declared hypothesis cannot change" in err
  # (--dry-run says so too)
  _refused(capsys, tmp_path, [_spec(tmp_path, change(text)), "--out", out, "--dry-run"], message)


def test_a_confirmatory_stage_begun_without_a_record_or_with_an_edited_one_is_refused(tmp_path, capsys):
  out = str(tmp_path / "study")
  spec_path = _spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN)
  assert study.main([spec_path, "--out", out]) == 0
  capsys.readouterr()
  record_path = os.path.join(out, hypotheses.FILE)
  record = json.load(open(record_path))
  record["hypotheses"][0]["direction"] = "less"  # edited by hand, digest left as it was
  run_folder.write_json_atomic(record_path, record)
  _refused(capsys, tmp_path, [spec_path, "--out", out], "hypotheses.json is not the record nnrl.study wrote")
  os.remove(record_path)  # gone: the stage's seeds ran before any hypotheses were recorded
  _refused(capsys, tmp_path, [spec_path, "--out", out],
           "stage 'confirm' has begun training, but no hypotheses were recorded before it did")


def test_overlapping_seeds_are_refused_unless_marked_reuse(tmp_path, capsys):
  overlapping = HEAD + SCREEN + CONFIRM.replace("first_seed = 8", "first_seed = 4") + CHAIN
  _refused(capsys, tmp_path, [_spec(tmp_path, overlapping), "--out", str(tmp_path / "study")],
           "[[stages]] 'confirm': seeds 4-11 overlap stage 'screen''s seeds 0-7: a stage's seeds must be fresh")
  budget = '\n[[stages]]\nname = "budget"\ncells = ["base"]\nepisodes = 150\n'
  _refused(capsys, tmp_path, [_spec(tmp_path, HEAD + SCREEN + CONFIRM + budget + CHAIN), "--out",
                              str(tmp_path / "study")], "'budget': seeds 0-7 overlap stage 'screen''s seeds 0-7")
  out = str(tmp_path / "study")
  accepted = HEAD + SCREEN + CONFIRM + budget + "reuse = true\n" + CHAIN
  assert study.main([_spec(tmp_path, accepted), "--out", out]) == 0
  assert run_folder.load_config(os.path.join(out, "budget", "cells", "base"))["episodes"] == 150
  overview = open(os.path.join(out, "study.md")).read()
  assert ("| budget | base | 0-7 | 150 | exploratory | NOT fresh: it reruns seeds of 'screen' (reuse = true) |"
          in overview)
  assert "| screen | every cell | 0-7 | 50 | exploratory | the study's first stage |" in overview
  assert "NOT fresh" in open(os.path.join(out, "budget", "study.md")).read()
  # A confirmatory stage on reused seeds is allowed when marked, and its tests say they are not fresh.
  reused = HEAD + SCREEN + CONFIRM.replace("first_seed = 8", "first_seed = 0\nreuse = true") + CHAIN
  out = str(tmp_path / "reused")
  assert study.main([_spec(tmp_path, reused), "--out", out]) == 0
  assert "| order | asga > csga-kaiming > csga-xavier | base | training | mean | 0-7 (stage confirm) | NOT fresh" \
      in open(os.path.join(out, "study.md")).read()


def test_a_study_without_stages_tests_its_hypotheses_in_its_own_report(tmp_path, capsys):
  out = str(tmp_path / "study")
  text = HEAD.replace("seeds = 8", "seeds = 8\nfirst_seed = 8") + CHAIN
  assert study.main([_spec(tmp_path, text), "--out", out]) == 0
  assert os.path.isfile(os.path.join(out, hypotheses.FILE)) and os.path.isdir(os.path.join(out, "cells", "base"))
  markdown = open(os.path.join(out, "study.md")).read()
  assert "8 seeds (seeds 8-15)" in markdown and "## Confirmatory tests" in markdown
  assert "| xavier | asga > csga-xavier, mean training, cell base | confirmed |" in markdown
  capsys.readouterr()
  _refused(capsys, tmp_path, [_spec(tmp_path, text), "--out", out, "--seeds", "4"],
           "--seeds: ")


ACROSS = """
[[hypotheses]]
name = "across"
method = "asga"
cells = ["base", "other"]
score = "training"
direction = "greater"
"""


def test_a_hypothesis_across_cells_compares_one_methods_runs_paired_by_seed(tmp_path, capsys):
  out = str(tmp_path / "study")
  both = CONFIRM.replace('cells = ["base"]', 'cells = ["base", "other"]')
  assert study.main([_spec(tmp_path, HEAD + SCREEN + both + CHAIN + ACROSS), "--out", out]) == 0
  capsys.readouterr()
  record = json.load(open(os.path.join(out, hypotheses.FILE)))
  across = next(h for h in record["hypotheses"] if h["name"] == "across")
  assert across["cells"] == ["base", "other"] and across["method"] == "asga"
  assert "cell" not in across and "methods" not in across
  # Base's asga minus the other cell's on each of seeds 8-15: +10 every time, so the exact
  # sign-flip p is 1/256; the family is now 4 tests, and Holm's largest factor 4.
  rows = {(r["hypothesis"], r["test"]): r for r in _rows(os.path.join(out, hypotheses.CSV_FILE))}
  row = rows[("across", "asga: base > other")]
  assert (row["cell"], row["first"], row["second"], row["seeds"], row["runs"]) == ("base vs other", "base", "other",
                                                                                  "8-15", "8")
  assert float(row["estimate"]) == pytest.approx(10.0) and float(row["p"]) == pytest.approx(1 / 256, rel=1e-5)
  assert float(row["holm_p"]) == pytest.approx(4 / 256, rel=1e-5) and row["confirmed"] == "True"
  assert float(rows[("order", "asga > csga-kaiming")]["holm_p"]) == pytest.approx(4 / 256, rel=1e-5)
  markdown = open(os.path.join(out, "study.md")).read()
  assert "| across | asga: base > other, mean training, cells base, other | confirmed |" in markdown
  assert "| across | asga: base > other | base, other | training | mean | 8-15 (stage confirm) |" in markdown


def test_a_hypothesis_within_a_cell_is_recorded_as_before_cells_could_be_compared(tmp_path):
  # The record (and so the digest) of a hypothesis over a cell's methods keeps its keys: a study
  # whose hypotheses were recorded before cross-cell hypotheses existed is not refused.
  spec = load_spec(_spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN))
  assert hypotheses.declared(spec)[1] == {
      "name": "xavier", "stage": "confirm", "cell": "base", "score": "training", "statistic": "mean",
      "direction": "greater", "methods": ["asga", "csga-xavier"], "first_seed": 8, "seeds": 8, "episodes": 50}


BAD = [
    ("stages-not-tables", "TOP:stages = 3\n", "'stages' must be an array of tables ([[stages]])"),
    ("stage-unknown-key", SCREEN + "seed = 3\n", "[[stages]] 1: unknown key 'seed'"),
    ("stage-without-name", "[[stages]]\nseeds = 3\n", "[[stages]] 1: key 'name' is missing"),
    ("stage-twice", SCREEN + SCREEN.replace("screen", "screen"), "a second stage of that name"),
    ("stage-unknown-cell", SCREEN + 'cells = ["nope"]\n',
     "'nope' is not a cell of the spec: its cells are base, other"),
    ("stage-negative-first-seed", SCREEN + "first_seed = -1\n", "[[stages]] 'screen': 'first_seed' must be >= 0"),
    ("stage-zero-seeds", SCREEN + "seeds = 0\n", "'seeds' must be >= 1, got 0"),
    ("stage-bad-episodes", SCREEN + "episodes = 0\n", "'episodes' must be >= 1, got 0"),
    ("stage-invalid-setting", SCREEN + "episodes = 20000000\n",
     "[[stages]] 'screen': [settings]: --episodes must be at most 10,000,000"),
    ("top-negative-first-seed", "TOP:first_seed = -2\n", "'first_seed' must be >= 0, got -2"),
    ("hypothesis-unknown-score", SCREEN + CONFIRM + CHAIN.replace('score = "training"\ndirection = "greater"\n'
                                                                  'methods = ["asga", "csga-xavier"]',
                                                                  'score = "return"\ndirection = "greater"\n'
                                                                  'methods = ["asga", "csga-xavier"]'),
     "[[hypotheses]] 'xavier': unknown score 'return': choose from training, training-all, evaluation"),
    ("hypothesis-one-method", SCREEN + CONFIRM + CHAIN.replace('methods = ["asga", "csga-xavier"]',
                                                               'methods = ["asga"]'),
     "'methods' must be a list of two methods or an ordered chain of more"),
    ("hypothesis-method-twice", SCREEN + CONFIRM + CHAIN.replace('methods = ["asga", "csga-xavier"]',
                                                                 'methods = ["asga", "asga"]'),
     "'methods' names a method twice"),
    ("hypothesis-unknown-method", SCREEN + CONFIRM + CHAIN.replace('methods = ["asga", "csga-xavier"]',
                                                                   'methods = ["asga", "dqn"]'),
     "'dqn' is not one of the spec's methods"),
    ("hypothesis-bad-direction", SCREEN + CONFIRM + CHAIN.replace('"greater"\nmethods = ["asga", "csga-x',
                                                                  '"up"\nmethods = ["asga", "csga-x'),
     "unknown direction 'up': choose from greater, less"),
    ("hypothesis-bad-statistic", SCREEN + CONFIRM + CHAIN + 'statistic = "median"\n',
     "unknown statistic 'median': choose from mean, variance"),
    ("hypothesis-cell-not-in-stage", SCREEN + CONFIRM + CHAIN.replace('cell = "base"', 'cell = "other"'),
     "cell 'other' is not a cell of stage 'confirm': its cells are base"),
    ("hypothesis-on-the-screen", SCREEN + CONFIRM + CHAIN + 'stage = "screen"\n',
     "stage 'screen' is not confirmatory"),
    ("hypothesis-unknown-stage", SCREEN + CONFIRM + CHAIN + 'stage = "later"\n', "stage 'later' is not a stage"),
    ("hypothesis-no-confirmatory-stage", SCREEN + CHAIN,
     "key 'stage' is missing: name the confirmatory stage whose seeds test it (no stage is confirmatory"),
    ("hypothesis-missing-key", SCREEN + CONFIRM + '[[hypotheses]]\ncell = "base"\n', "key 'score' is missing"),
    ("hypothesis-unknown-key", SCREEN + CONFIRM + CHAIN + "seeds = 3\n", "unknown key 'seeds'"),
    ("hypothesis-stage-without-stages", CHAIN + 'stage = "x"\n', "but the spec has no [[stages]]: leave it out"),
    ("hypothesis-both-forms", SCREEN + CONFIRM + ACROSS + 'cell = "base"\n',
     "give 'cell' and 'methods' (a cell's methods compared) or 'method' and 'cells'"),
    ("hypothesis-across-one-cell", SCREEN + CONFIRM + ACROSS.replace('["base", "other"]', '["base"]'),
     "'cells' must be a list of two cells or an ordered chain of more, got [\"base\"]"),
    ("hypothesis-across-cell-twice", SCREEN + CONFIRM.replace('["base"]', '["base", "other"]')
     + ACROSS.replace('["base", "other"]', '["base", "base"]'), "'cells' names a cell twice"),
    ("hypothesis-across-cell-not-in-stage", SCREEN + CONFIRM + ACROSS,
     "cell 'other' is not a cell of stage 'confirm': its cells are base"),
    ("hypothesis-across-without-cells", SCREEN + CONFIRM + ACROSS.replace('cells = ["base", "other"]\n', ''),
     "[[hypotheses]] 'across': key 'cells' is missing"),
    ("hypothesis-across-unknown-method", SCREEN + CONFIRM.replace('["base"]', '["base", "other"]')
     + ACROSS.replace('method = "asga"', 'method = "dqn"'), "'dqn' is not one of the spec's methods"),
    ("hypothesis-names-twice", SCREEN + CONFIRM + CHAIN.replace('"xavier"', '"order"'),
     "a second hypothesis of that name"),
]


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_a_bad_stage_or_hypothesis_is_one_line(case, tmp_path, capsys):
  _, text, message = case
  # (a top-level key goes before the spec's first table)
  text = HEAD.replace("episodes = 50\n", "episodes = 50\n" + text[4:]) if text.startswith("TOP:") else HEAD + text
  _refused(capsys, tmp_path, [_spec(tmp_path, text), "--out", str(tmp_path / "study")], message)


def test_seeds_and_cells_options_are_refused_with_stages(tmp_path, capsys):
  spec_path = _spec(tmp_path, HEAD + SCREEN + CONFIRM)
  _refused(capsys, tmp_path, [spec_path, "--seeds", "4"], "--seeds: ")
  _refused(capsys, tmp_path, [spec_path, "--cells", "base"], "--cells: ")


def test_a_stage_folder_of_another_spec_or_a_foreign_file_is_refused(tmp_path, capsys):
  out = str(tmp_path / "study")
  spec_path = _spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN)
  assert study.main([spec_path, "--out", out]) == 0
  capsys.readouterr()
  open(os.path.join(out, "notes.txt"), "w").close()
  _refused(capsys, tmp_path, [spec_path, "--out", out], "holds 'notes.txt', which is neither a stage of this spec")
  os.remove(os.path.join(out, "notes.txt"))
  renamed = _spec(tmp_path, HEAD + SCREEN.replace("screen", "first") + CONFIRM + CHAIN)
  _refused(capsys, tmp_path, [renamed, "--out", out], "holds 'screen', which is neither a stage")


def test_the_readings_study_declares_its_stages_as_the_issue_asks():
  # studies/readings.toml declares the three stages of issue 27: a screen of every cell on seeds
  # 0-31, a confirmatory stage on fresh seeds 32-63, and a budget stage on fresh seeds 64-95.
  spec = load_spec(os.path.join(os.path.dirname(__file__), os.pardir, "studies", "readings.toml"))
  screen, confirm, budget = spec.stages
  assert (screen.name, screen.cells, screen.seed_range) == ("screen", None, range(0, 32))
  assert (confirm.confirmatory, confirm.seed_range, confirm.cells) == (True, range(32, 64), ("base", "authors-guess"))
  assert (budget.cells, budget.episodes, budget.seeds) == (("authors-guess",), 30_000, 32)
  assert not budget.reuse and set(budget.seed_range).isdisjoint(range(0, 64))
  assert [c.name for c in design_cells(spec)][-1] == "authors-guess"
  # Its confirmatory family: declared for the confirm stage's fresh seeds only, and the paper's
  # order of claim (a) as the paper gives it (not as the screen showed it).
  assert {(h.stage, h.first_seed, h.seeds) for h in spec.hypotheses} == {("confirm", 32, 32)}
  assert {h.cell for h in spec.hypotheses} == {"base", "authors-guess"}
  order = next(h for h in spec.hypotheses if h.name == "a-order")
  assert (order.methods, order.direction, order.statistic) == (("asga", "csga-kaiming", "csga-xavier"), "greater", "mean")
  assert sum(len(h.methods) - 1 for h in spec.hypotheses) == 7  # the tests Holm corrects over


def test_the_distillation_study_declares_its_family_for_fresh_seeds_only():
  # studies/distillation.toml (issue 31): a screen on seeds 0-31, then its declared hypotheses
  # tested on the confirm stage's fresh seeds 32-63, on the cells they name and no others.
  spec = load_spec(os.path.join(os.path.dirname(__file__), os.pardir, "studies", "distillation.toml"))
  screen, confirm = spec.stages
  assert (screen.cells, screen.seed_range, screen.confirmatory) == (None, range(0, 32), False)
  assert (confirm.confirmatory, confirm.seed_range) == (True, range(32, 64))
  assert {(h.stage, h.first_seed, h.seeds) for h in spec.hypotheses} == {("confirm", 32, 32)}
  named = {c for h in spec.hypotheses for c in (h.cells or (h.cell,))}
  assert named == set(confirm.cells) == {"base", "distillation=output", "distillation=both", "pure"}
  assert len(spec.hypotheses) == 7 and all(len(h.cells or h.methods) == 2 for h in spec.hypotheses)
  lowers = next(h for h in spec.hypotheses if h.name == "output-lowers-asga")
  assert (lowers.methods, lowers.cells, lowers.direction) == (("asga",), ("base", "distillation=output"), "greater")



def test_stages_runs_the_named_stages_alone_and_the_rest_later(tmp_path, capsys):
  """--stages confirm runs the confirmatory stage before the screen (its seeds are fresh whatever the
  order), leaves the screen untouched, and tests the hypotheses; the screen runs later, the tests unchanged."""
  out = str(tmp_path / "study")
  spec_path = _spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN)
  assert study.main([spec_path, "--out", out, "--stages", "confirm"]) == 0
  err = capsys.readouterr().err
  assert "stage 'confirm' cell 1/1 'base': training" in err and "stage 'screen'" not in err
  assert not os.path.exists(os.path.join(out, "screen", "cells", "base", "config.json"))
  markdown = open(os.path.join(out, "study.md")).read()
  assert "| screen | every cell | 0-7 | 50 | exploratory | the study's first stage | not finished |" in markdown
  assert "| xavier | asga > csga-xavier, mean training, cell base | confirmed |" in markdown
  tests = open(os.path.join(out, hypotheses.CSV_FILE)).read()

  assert study.main([spec_path, "--out", out, "--stages", "screen"]) == 0
  err = capsys.readouterr().err
  assert "stage 'screen' cell 2/2 'other': training" in err and "stage 'confirm'" not in err
  markdown = open(os.path.join(out, "study.md")).read()
  assert "not finished" not in markdown and "[screen/study.md](screen/study.md)" in markdown
  assert open(os.path.join(out, hypotheses.CSV_FILE)).read() == tests
  assert study.main([spec_path, "--out", out]) == 0  # every stage: all kept
  assert capsys.readouterr().err.count("finished earlier, kept") == 3


def test_a_dry_run_with_stages_lists_only_the_named_ones(tmp_path, capsys):
  out = str(tmp_path / "study")
  assert study.main([_spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN), "--out", out, "--stages", "confirm",
                     "--dry-run"]) == 0
  printed = capsys.readouterr().out
  assert "stage 'screen': not run (not in --stages)" in printed
  assert "stage 'confirm': 1 cells x 3 methods x 8 seeds" in printed and "base [new]" in printed
  assert "other [new]" not in printed and not os.path.exists(out)


def test_stages_before_its_confirmatory_stage_ran_says_the_tests_wait(tmp_path, capsys):
  out = str(tmp_path / "study")
  assert study.main([_spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN), "--out", out, "--stages", "screen"]) == 0
  markdown = open(os.path.join(out, "study.md")).read()
  assert "Not yet made: stage 'confirm' has not finished" in markdown and "| confirm | base | 8-15 |" in markdown
  assert not os.path.exists(os.path.join(out, hypotheses.FILE))  # its seeds have not run: nothing recorded


@pytest.mark.parametrize("argv, message", [
    (["--stages", "budget"], "--stages: 'budget' is not a stage of "),
    (["--stages"], "--stages is empty: name one or more of the spec's stages (screen, confirm)"),
])
def test_a_bad_stages_option_is_one_line(tmp_path, capsys, argv, message):
  _refused(capsys, tmp_path, [_spec(tmp_path, HEAD + SCREEN + CONFIRM + CHAIN), "--out", str(tmp_path / "s")] + argv,
           message)


def test_stages_is_refused_for_a_spec_without_stages(tmp_path, capsys):
  _refused(capsys, tmp_path, [_spec(tmp_path, HEAD), "--out", str(tmp_path / "s"), "--stages", "screen"],
           "has no [[stages]]: leave --stages out")
