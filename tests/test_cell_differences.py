"""studies/cell_differences.py: one method across a study's cells, paired by seed (hand cases)."""

import importlib.util
import json
import os

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "studies", "cell_differences.py")
_spec = importlib.util.spec_from_file_location("cell_differences", SCRIPT)
cell_differences = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(cell_differences)


def _cell(stage, name, training, evaluation):
  os.makedirs(stage / "cells" / name / "results")
  with open(stage / "cells" / name / "results" / "asga.json", "w") as f:
    json.dump({"training": training, "evaluation": evaluation}, f)


def test_differences_are_paired_by_seed_and_a_failed_run_leaves_its_seed_out(tmp_path, capsys):
  _cell(tmp_path, "base", [1.0, None, 3.0], [5.0, 6.0, 7.0])
  # Seed 1 failed in base: paired, it leaves the pair, so the difference is exactly +1 on the
  # other two (unpaired means would give 16/3 - 2 = +3.3).
  _cell(tmp_path, "teacher", [2.0, 10.0, 4.0], [3.0, 4.0, 5.0])
  _cell(tmp_path, "pure", [9.0, 9.0, 9.0], [6.0, 7.0, 8.0])
  assert cell_differences.main([str(tmp_path), "--methods", "asga", "--cells", "teacher", "pure"]) == 0
  lines = capsys.readouterr().out.splitlines()
  assert lines[0] == "| method | score | teacher - base | pure - base |"
  assert lines[2] == "| asga | training | +1.0 [+1.0, +1.0] | - |"  # pure's training columns are skipped
  assert lines[3] == "| asga | evaluation | -2.0 [-2.0, -2.0] | +1.0 [+1.0, +1.0] |"


def test_a_missing_cell_is_one_line_exit_2(tmp_path, capsys):
  _cell(tmp_path, "base", [1.0, 2.0], [1.0, 2.0])
  assert cell_differences.main([str(tmp_path), "--cells", "nope"]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "has no cell 'nope'" in err[0]
