"""studies/explanation_summary.py: a study's explanations across its cells, paired by seed (hand cases)."""

import csv
import importlib.util
import json
import os

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "studies", "explanation_summary.py")
_spec = importlib.util.spec_from_file_location("explanation_summary", SCRIPT)
explanation_summary = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(explanation_summary)


def _seed(seed, cancellation, greedy, parts_for_90):
  explanation = {"parts_for_90pct": parts_for_90, "aopc_deletion_normalised": 0.5, "rank_agreement_with_shapley": 0.25}
  return {"seed": seed, "cancellation_ratio": cancellation, "greedy_return": greedy,
          "faithfulness": {"explanations": {"paper_parts": explanation, "baseline_parts": dict(explanation)}}}


def _cell(root, name, seeds):
  os.makedirs(root / name)
  with open(root / name / "explain.json", "w") as f:
    json.dump({"methods": {"asga": {"per_seed": seeds}}}, f)


def test_means_and_paired_differences_by_hand(tmp_path, capsys):
  # Seed 34's parts_for_90 is NaN (undefined, as a normalised AOPC can be): left out like a None.
  _cell(tmp_path, "base", [_seed(32, 0.0, 10.0, 1.0), _seed(33, 0.0, 20.0, 2.0), _seed(34, 0.0, 60.0, float("nan"))])
  # Seed 33 has no greedy return (a failed run): paired, it leaves the pair, so greedy_return's
  # difference is exactly +5 on the other two (unpaired means would give 40 - 30 = +10). The cell
  # lists its seeds backwards: they pair by seed number, not by position.
  _cell(tmp_path, "teacher", [_seed(34, 0.0, 65.0, 2.0), _seed(33, 0.0, None, 1.0), _seed(32, 0.0, 15.0, 1.5)])
  out = tmp_path / "explanations.csv"
  assert explanation_summary.main([str(tmp_path), "--cells", "base", "teacher", "--methods", "asga",
                                   "--csv", str(out)]) == 0
  rows = {(r["cell"], r["score"]): r for r in csv.DictReader(open(out))}
  assert float(rows[("base", "greedy_return")]["mean"]) == 30.0 and rows[("base", "greedy_return")]["base_difference"] == ""
  teacher = rows[("teacher", "greedy_return")]
  assert float(teacher["mean"]) == 40.0 and teacher["seeds"] == "2"
  assert [float(teacher[k]) for k in ("base_difference", "base_difference_low", "base_difference_high")] == [5.0] * 3
  assert float(rows[("base", "parts_for_90")]["mean"]) == 1.5 and rows[("base", "parts_for_90")]["seeds"] == "2"
  parts = rows[("teacher", "parts_for_90")]  # 1.5 - 1 and 1 - 2 (seed 34 has no pair): mean -0.25
  assert float(parts["mean"]) == 1.5 and float(parts["base_difference"]) == -0.25
  assert float(rows[("teacher", "cancellation")]["base_difference"]) == 0.0
  text = capsys.readouterr().out
  assert "| teacher | 40.000 (+5.000 [+5.000, +5.000]) |" in text
  assert "| base | 1.500 |" in text  # parts_for_90 of the base cell: no difference printed


def test_another_seed_set_or_a_missing_cell_or_method_is_one_line_exit_2(tmp_path, capsys):
  _cell(tmp_path, "base", [_seed(0, 0.0, 1.0, 1.0)])
  _cell(tmp_path, "teacher", [_seed(1, 0.0, 1.0, 1.0)])
  _cell(tmp_path, "old", [{k: v for k, v in _seed(0, 0.0, 1.0, 1.0).items() if k != "faithfulness"}])
  for argv, message in ((["--cells", "teacher", "--methods", "asga"], "teacher and base explain other seeds for asga"),
                        (["--cells", "nope"], "has no nope/explain.json"),
                        (["--cells", "teacher", "--methods", "dqn"], "has no method 'dqn'"),
                        (["--cells", "old", "--methods", "asga"], "asga seed 0: no 'faithfulness' for parts_for_90")):
    assert explanation_summary.main([str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
