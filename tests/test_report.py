"""Tests for Table 1 and Figure 1 (nnrl.analysis.report), by hand."""

import csv
import os

import numpy as np
import pytest

from nnrl.analysis import report


def _results(training, evaluation, failed=(), first_seed=0):
  runs = [{"seed": first_seed + s, "actor_lr": 0.1} for s in range(len(training))]
  return {"runs": runs, "training": training, "evaluation": evaluation, "min_actor_param": 0.0,
          "min_actor_param_per_run": [0.0] * len(training),
          "failed_runs": [{"seed": s, "actor_lr": 0.1, "update": 7} for s in failed]}


def test_rows_give_the_papers_mean_and_variance_beside_this_run():
  rows = report.table_rows({"asga": _results([10.0, 20.0], [100.0, 200.0]),
                            "unconstrained": _results([1.0, 3.0], [2.0, 4.0])})
  asga, unconstrained = rows
  assert (asga["training_mean"], asga["training_var"], asga["training_std"]) == (15.0, 25.0, 5.0)
  assert (asga["paper_training_mean"], asga["paper_training_var"]) == (89.45, 1.04)
  assert (asga["paper_evaluation_mean"], asga["paper_evaluation_var"]) == (140.4, 43.9)
  assert np.isnan(unconstrained["paper_training_mean"])  # not in the paper


def test_a_failed_run_is_named_and_left_out_of_the_means():
  results = _results([10.0, None, 20.0], [100.0, None, 200.0], failed=[1])
  row, = report.table_rows({"csga-kaiming": results})
  assert row["training_mean"] == 15.0 and row["scored_seeds"] == 2 and row["seeds"] == 3
  assert row["training_per_seed"] == "10.00 failed 20.00"
  assert row["failed_runs"] == "seed 1 at update 7"
  markdown = report.table_markdown([row])
  assert "| csga-kaiming | 10.00 failed 20.00 | 100.00 failed 200.00 | seed 1 at update 7 |" in markdown
  # (no "training, all episodes" in these results: a run from before it was recorded). Mean (std), the
  # paper's means, then the variances each beside the paper's: never "mean +- variance".
  assert ("| csga-kaiming | 15.00 (5.00) | - | 150.00 (50.00) | 62.83 | 89.00 | 25.00 | - | 39.64 | 2500.00 | 98.59 |"
          in markdown)
  assert "+-" not in markdown.split("\n\n")[0] and "mean (std) over 3 seeds (seeds 0-2)" in markdown


def test_comparisons_of_asga_with_each_baseline():
  results = {"asga": _results([30.0, 31.0, 32.0], [190.0, 195.0, 195.0]),
             "csga-kaiming": _results([10.0, 11.0, 12.0], [50.0, 60.0, 70.0]),
             "csga-xavier": _results([None, None, None], [None, None, None], failed=[0, 1, 2])}
  rows = report.comparison_rows(results)
  kaiming, xavier = rows
  assert kaiming["baseline"] == "csga-kaiming"
  assert kaiming["training_difference"] == pytest.approx(20.0)
  # Paired by seed, every difference is 20: the interval is that point; the sign-flip p of 3 seeds is 1/8.
  assert (kaiming["training_difference_low"], kaiming["training_difference_high"]) == pytest.approx((20.0, 20.0))
  assert kaiming["training_p"] == pytest.approx(1 / 8)
  assert kaiming["training_p_improvement"] == 1.0 and kaiming["evaluation_p_improvement"] == 1.0
  assert kaiming["training_difference_low"] > 0
  assert xavier == {"baseline": "csga-xavier"}  # no scored run: nothing to compare
  assert report.comparison_rows({"csga-kaiming": results["csga-kaiming"]}) == []  # no asga


def test_the_seeds_are_named():
  assert report.seed_ranges([32, 33, 34, 40, 7]) == "7, 32-34, 40" and report.seed_ranges([]) == "none"
  results = {"asga": _results([30.0, 31.0], [190.0, 195.0], first_seed=32)}
  assert report.run_seeds(results["asga"]) == [32, 33]
  assert "mean (std) over 2 seeds (seeds 32-33)" in report.table_markdown(report.table_rows(results))


def test_write_table_writes_markdown_and_csv(tmp_path):
  results = {"asga": _results([30.0, 31.0], [190.0, 195.0]), "csga-kaiming": _results([10.0, 11.0], [50.0, 60.0])}
  markdown = report.write_table(str(tmp_path), results, preset="paper")
  assert open(tmp_path / "table.md").read() == markdown
  assert "asga vs" in markdown and "| csga-kaiming | +20.00 [" in markdown and "(preset `paper`)" in markdown
  with open(tmp_path / "table.csv") as f:
    rows = {r["method"]: r for r in csv.DictReader(f)}
  assert float(rows["csga-kaiming"]["asga_minus_this_training_difference"]) == 20.0
  assert rows["asga"]["asga_minus_this_training_difference"] == ""


def test_select_runs_keeps_one_sweep_point():
  results = _results([1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0])
  results["runs"] = [{"seed": s, "actor_lr": lr} for lr in (0.1, 0.3) for s in (0, 1)]
  results["failed_runs"] = [{"seed": 1, "actor_lr": 0.3, "update": 2}]
  picked = report.select_runs(results, [2, 3])
  assert picked["training"] == [3.0, 4.0] and picked["failed_runs"] == results["failed_runs"]
  assert report.select_runs(results, [0, 1])["failed_runs"] == []


def test_moving_average_by_hand():
  np.testing.assert_allclose(report.moving_average(np.array([1.0, 2.0, 3.0, 4.0]), window=2), [1, 1.5, 2.5, 3.5])


def test_figure_is_written(tmp_path):
  logs = np.zeros((2, 50, 4))
  logs[..., 0] = np.arange(50)
  logs[..., 2] = 0.5
  report.plot_training(str(tmp_path / "training.png"), {"asga": logs})
  assert os.path.getsize(tmp_path / "training.png") > 1000
