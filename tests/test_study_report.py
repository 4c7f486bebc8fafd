"""The study report's readers and statistics on a hand-made cell folder (no training)."""

import json
import os

import numpy as np
import pytest

from nnrl.studies import report
from nnrl.studies.spec import Cell, Spec


def _cell(root, method, returns_per_run, training, evaluation, nonfinite):
  os.makedirs(os.path.join(root, "results"), exist_ok=True)
  os.makedirs(os.path.join(root, "metrics"), exist_ok=True)
  with open(os.path.join(root, "results", f"{method}.json"), "w") as f:
    json.dump({"training": training, "evaluation": evaluation, "nonfinite_update": nonfinite}, f)
  lines = ["run,seed,actor_lr,episode,return,length,chosen_prob,update"]
  for run, returns in enumerate(returns_per_run):
    lines += [f"{run},{run},0.1,{e},{r:g},{int(r)},0.500000,{e}" for e, r in enumerate(returns)]
  with open(os.path.join(root, "metrics", f"{method}.csv"), "w") as f:
    f.write("\n".join(lines) + "\n")


def _spec():
  return Spec(path="s.toml", name="s", preset="paper", methods=("asga", "unconstrained"), seeds=3, episodes=4,
              design="one-at-a-time", proposed="asga", settings={}, factors={}, cells={})


def test_load_method_scores_every_episode_and_leaves_failed_runs_out(tmp_path):
  root = str(tmp_path)
  _cell(root, "asga", [[10, 20, 30, 40], [1, 1, 1, 1], [5, 5]], [35.0, None, 5.0], [40.0, None, 5.0], [-1, 3, -1])
  data = report.load_method(root, "asga")
  assert data["training-all"] == [25.0, None, 5.0]
  assert data["training"] == [35.0, None, 5.0] and data["evaluation"] == [40.0, None, 5.0]
  assert [list(r) for r in data["returns"]] == [[10, 20, 30, 40], [5, 5]]


def test_cell_statistics_by_hand(tmp_path):
  root = str(tmp_path)
  _cell(root, "asga", [[30, 30], [40, 40], [50, 50]], [30.0, 40.0, 50.0], [30.0, 40.0, 50.0], [-1, -1, -1])
  _cell(root, "unconstrained", [[10, 10], [20, 20], [60, 60]], [10.0, 20.0, 60.0], [10.0, 20.0, 60.0], [-1, -1, -1])
  spec = _spec()
  data = {m: report.load_method(root, m) for m in spec.methods}
  rows = report.cell_statistics(data, spec, reps=500)
  assert len(rows) == 6  # 3 scores x 2 methods
  row = next(r for r in rows if r["method"] == "unconstrained" and r["score"] == "evaluation")
  assert row["mean"] == pytest.approx(30.0) and row["iqm"] == pytest.approx(30.0)  # 3 runs: none trimmed
  # asga beats 10 and 20 with each of its runs, 60 with none: 6 of 9 pairs.
  assert row["p_improvement"] == pytest.approx(6 / 9)
  assert row["mean_difference"] == pytest.approx(10.0)
  assert row["difference_low"] <= 10.0 <= row["difference_high"]
  assert "p_improvement" not in next(r for r in rows if r["method"] == "asga")
  text = report.study_csv(rows)
  assert text.splitlines()[0] == ",".join(report.CSV_FIELDS)
  cells = [Cell("base", (), {"episodes": 2}, {})]
  markdown = report.study_markdown(spec, cells, [{"cell": "base", **r} for r in rows], 500)
  assert "| base | unconstrained | 3 | 30.00 [" in markdown and "P(asga > method)" in markdown


def test_learning_curve_is_the_iqm_of_the_moving_average():
  returns = [np.arange(1.0, 6.0), np.arange(1.0, 6.0) * 2, np.arange(1.0, 7.0)]  # the last run is cut to 5
  episodes, value, low, high = report.learning_curve(returns, reps=200)
  np.testing.assert_array_equal(episodes, [1, 2, 3, 4, 5])
  np.testing.assert_allclose(report.moving_average([1.0, 2.0, 3.0, 4.0], window=2), [1.0, 1.5, 2.5, 3.5])
  # Three runs: the IQM trims none; moving average of 1..5 is 1, 1.5, 2, 2.5, 3.
  np.testing.assert_allclose(value, np.array([1.0, 1.5, 2.0, 2.5, 3.0]) * (1 + 2 + 1) / 3)
  assert np.all(low <= value) and np.all(value <= high)


def test_reading_effects_by_hand():
  # Base: asga 1, kaiming 3, xavier 2 (asga last); cell: asga 5 (first, the paper's order).
  # asga - kaiming: -2 in the base, +2 in the cell: the cell's reading changes it by +4; with
  # every run alike the bootstrap interval is that point.
  def scores(asga, kaiming, xavier):
    return {m: {s: [v, v, v] for s in report.SCORES} for m, v in
            (("asga", asga), ("csga-kaiming", kaiming), ("csga-xavier", xavier))}
  spec = Spec(path="s.toml", name="s", preset="paper", methods=("asga", "csga-kaiming", "csga-xavier"), seeds=3,
              episodes=4, design="one-at-a-time", proposed="asga", settings={}, factors={}, cells={})
  cells = [Cell("base", (), {}, {}), Cell("x=y", (("x", "y"),), {}, {})]
  data = {"base": scores(1.0, 3.0, 2.0), "x=y": scores(5.0, 3.0, 2.0)}
  cell_rows = [{"cell": c.name, **r} for c in cells for r in report.cell_statistics(data[c.name], spec, reps=200)]
  rows = report.reading_effects(data, spec, cells, cell_rows, reps=200)
  kaiming = [r for r in rows if r["score"] == "training" and r["baseline"] == "csga-kaiming"]
  base, cell = kaiming
  assert (base["difference"], base["paper_order"], "effect" in base) == (-2.0, False, False)
  assert (cell["difference"], cell["effect"], cell["effect_low"], cell["effect_high"]) == (2.0, 4.0, 4.0, 4.0)
  assert cell["paper_order"]
  assert report.reading_effects({"x=y": scores(5.0, 3.0, 2.0)}, spec, cells[1:], cell_rows) == []  # no base: nothing
  assert "| x=y | csga-kaiming | 2.00 [2.00, 2.00] | 4.00 [4.00, 4.00] | yes |" in report.effects_markdown(spec, rows)
