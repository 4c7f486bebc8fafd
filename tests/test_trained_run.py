"""nnrl.runs.trained_run: the one reader of a finished run folder."""

import json
import os

import pytest

from nnrl.runs.trained_run import OUTPUT_KINDS, Refused, TrainedRun, acting_network, output_kind
from nnrl.runs import run_folder
from nnrl.video import panel


def _run(tmp_path, **config):
  (tmp_path / "config.json").write_text(json.dumps({"format": run_folder.FORMAT, **config}))
  return str(tmp_path)


def test_one_output_kind_vocabulary_from_the_family():
  assert output_kind("ppo", {"actor": {}, "critic": {}}) == "logits"
  assert output_kind("dqn", {"q": {}, "target": {}}) == "q_values"
  assert output_kind("dqn", {"q": {}, "target": {}, "value": {}, "target_value": {}}) == "advantages"
  assert (acting_network("ppo"), acting_network("dqn")) == ("actor", "q")
  assert set(panel.OUTPUT_NAMES) == set(OUTPUT_KINDS)  # the video speaks the same vocabulary


def test_open_refuses_what_is_not_a_run(tmp_path):
  with pytest.raises(Refused, match="config.json is missing") as refused:
    TrainedRun.open(str(tmp_path / "missing"))
  assert refused.value.code == 2
  (tmp_path / "config.json").write_text(json.dumps({"methods": ["asga"]}))
  with pytest.raises(Refused, match="not written by this version of nnrl"):
    TrainedRun.open(str(tmp_path))
  with pytest.raises(Refused, match="has no 'methods'"):
    TrainedRun.open(_run(tmp_path, seeds=2))


def test_runs_methods_family_and_lock(tmp_path):
  run = TrainedRun.open(_run(tmp_path, methods=["asga", "dqn-asga"], seeds=3, sweep=True,
                             sweep_actor_lrs=[0.1, 0.3]))
  assert run.num_runs == 6 and run.methods == ("asga", "dqn-asga")
  assert (run.family("asga"), run.family("dqn-asga")) == ("ppo", "dqn")
  assert run.check_methods(None) == ["asga", "dqn-asga"]
  with pytest.raises(Refused, match="has no method nope"):
    run.check_methods(["nope"])
  with pytest.raises(FileNotFoundError):
    run.acting_params("asga")
  lock = run_folder.RunLock(run.path).acquire("a test")
  try:
    with pytest.raises(Refused, match="in use") as refused:
      run.check_free()
    assert refused.value.code == 75
  finally:
    lock.release()
  with run.locked("a test"):
    assert os.path.exists(os.path.join(run.path, run_folder.LOCK_FILE))
