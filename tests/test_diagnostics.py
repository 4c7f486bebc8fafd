"""Tests of nnrl.analysis.diagnostics and its command line, python -m nnrl.diagnose."""

import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from cli_helpers import run_command, snapshot
from nnrl.analysis import diagnostics
from nnrl.runs import run_folder
from nnrl.runs.trained_run import TrainedRun
from nnrl.settings.config import TrainConfig, config_to_json

PAPER_RUN = ["--preset", "paper", "--methods", "asga", "csga-kaiming", "--seeds", "3", "--episodes", "8",
             "--eval-episodes", "2", "--no-progress", "--no-explain", "--no-render", "--cpu-devices", "1"]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("paper") / "run")
  result = run_command(PAPER_RUN + ["--out", out], cwd=os.path.dirname(out))
  assert result.returncode == 0, result.stderr
  return out


def test_first_episode_at_or_above_by_hand():
  assert diagnostics.first_episode_at_or_above([0.5, 0.94, 0.95, 0.99]) == 2
  assert diagnostics.first_episode_at_or_above([0.5, 0.6]) is None
  assert diagnostics.first_episode_at_or_above([0.99], threshold=0.999) is None


def test_constant_units_by_hand():
  # Inputs in [0, 1]; hidden_0 unit 0 has weights 0 and bias 0 (never fires), unit 1 bias 5
  # (always past the cap of 2), unit 2 weight 1 on input 0 (varies); hidden_1 copies them.
  kernel0 = np.zeros((4, 3), np.float32)
  kernel0[0, 2] = 1.0
  params = {
      "hidden_0": {"kernel": jnp.asarray(kernel0), "bias": jnp.asarray([0.0, 5.0, 0.0])},
      "hidden_1": {"kernel": jnp.eye(3), "bias": jnp.zeros(3)},
      "output": {"kernel": jnp.ones((3, 2)), "bias": jnp.zeros(2)},
  }
  states = jnp.asarray([[0.1, 0.5, 0.5, 0.5], [0.9, 0.5, 0.5, 0.5], [5.0, 0.5, 0.5, 0.5]])
  alive = jnp.asarray([1.0, 1.0, 0.0])  # the third state was not visited: its saturated unit 2 does not count
  shares = diagnostics.constant_unit_shares(params, states, alive)
  assert shares == {"never_fire": 2 / 6, "always_saturated": 2 / 6}


@pytest.mark.slow
def test_the_first_update_is_rebuilt_from_the_seed(paper_run):
  # The first episode the diagnostics roll out is the run's own first training episode.
  run = TrainedRun.open(paper_run)
  with open(os.path.join(paper_run, "metrics", "asga.csv")) as f:
    header = f.readline().strip().split(",")
    table = np.loadtxt(f, delimiter=",", ndmin=2)
  first = table[table[:, header.index("episode")] == 0]
  gradients = diagnostics.first_update_gradients(run, "asga")
  np.testing.assert_array_equal(gradients["episode_length"], first[:, header.index("length")])
  assert gradients["grad_norm/output"].shape == (3,) and np.all(gradients["param_norm/hidden_0"] > 0)
  # One SGD step (lr 0.1) of the clipped gradient, then |.|: the layer moves at most lr x clip x
  # its gradient norm (abs can only shorten the step), and not by nothing.
  bound = 0.1 * gradients["clip_factor"] * gradients["grad_norm/output"] / gradients["param_norm/output"]
  assert np.all(gradients["relative_step/output"] <= bound * (1 + 1e-5))
  assert np.all(gradients["relative_step/output"] > 0)
  assert np.all((gradients["clip_factor"] > 0) & (gradients["clip_factor"] <= 1))


@pytest.mark.slow
def test_the_command_line_prints_the_methods_asked_for_and_writes_only_its_json(paper_run, tmp_path):
  before = snapshot(paper_run)
  target = str(tmp_path / "numbers.json")
  result = run_command([paper_run, "--methods", "csga-kaiming", "--json", target], cwd=str(tmp_path),
                       module="nnrl.diagnose")
  assert result.returncode == 0, result.stderr
  assert "| csga-kaiming |" in result.stdout and "| asga |" not in result.stdout
  numbers = json.load(open(target))[paper_run]
  assert list(numbers) == ["csga-kaiming"] and len(numbers["csga-kaiming"]["first_deterministic_episode"]) == 3
  assert snapshot(paper_run) == before


@pytest.mark.slow
@pytest.mark.parametrize("args, message", [
    (["{tmp}/missing"], "config.json is missing"),
    (["{run}", "--methods", "unconstrained"], "has no method unconstrained"),
    (["{run}", "--threshold", "0.3"], "must be in (0.5, 1]"),
    (["{vectorised}"], "measured for episodic-ppo runs, not vectorised-ppo"),
])
def test_bad_input_is_one_line_exit_2(paper_run, tmp_path, args, message):
  vectorised = str(tmp_path / "vectorised")  # a vectorised run's record (nothing else is read)
  os.makedirs(vectorised)
  with open(os.path.join(vectorised, "config.json"), "w") as f:
    json.dump({"format": run_folder.FORMAT, **config_to_json(TrainConfig(preset="vectorised", methods=("asga",))),
               "plan": {"agent": "vectorised-ppo"}}, f)
  args = [a.format(tmp=tmp_path, run=paper_run, vectorised=vectorised) for a in args]
  result = run_command(args, cwd=str(tmp_path), module="nnrl.diagnose")
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("nnrl.diagnose: error: "), result.stderr
  assert message in lines[0]
