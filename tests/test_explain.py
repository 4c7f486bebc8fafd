"""Tests for the explainability analysis (nnrl.explain, nnrl.analysis.plots)."""

import contextlib
import io
import json
import os
import re
import shutil

import jax
import jax.numpy as jnp
import matplotlib.image
import numpy as np
import pytest
from hand_actors import drawn_actor, hand_actor, uniform_states

import nnrl
from nnrl import explain as explain_cli
from nnrl.analysis import explain, faithfulness
from nnrl.runs import run_folder
from nnrl.runs.trained_run import TrainedRun

OBSERVATION_NAMES = ("cart position", "cart velocity", "pole angle", "pole angular velocity")
ACTION_NAMES = ("forward", "backward")
OUTPUTS = ("part_based.png", "input_optimisation.png", "deletion.png", "explain.json", "explain.md")


def test_parameter_stats():
  params = hand_actor(([[0.0], [2.0]], [0.0]), ([[-1.0]], [0.5]), ([[1.0, 3.0]], [0.0, 4.0]))
  stats = explain.parameter_stats(params)  # 9 parameters, 3 of them exactly 0
  assert float(stats["min_param"]) == -1.0
  np.testing.assert_allclose(stats["zero_share"], 1 / 3, rtol=1e-6)


def _assert_png(path, min_bytes=20_000):
  assert os.path.getsize(path) > min_bytes
  image = matplotlib.image.imread(path)
  assert image.ndim == 3 and min(image.shape[:2]) > 300


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory):
  """A run folder with two seeds of a non-negative "asga" and a signed "unconstrained"
  actor; its config also lists "csga-kaiming", whose params folder is missing."""
  run_dir = str(tmp_path_factory.mktemp("fake") / "run")
  os.makedirs(run_dir)
  # The layout nnrl.train writes: the format marker, and the env with its time limit in plan.env.
  config = {"format": run_folder.FORMAT, "methods": ["asga", "unconstrained", "csga-kaiming"], "seeds": 2,
            "env_model": "rolling", "mjcf": None, "reset_noise": 0.05,
            "plan": {"env": {"model": "rolling", "control_dt": 0.032, "episode_length": 30}}}
  with open(os.path.join(run_dir, "config.json"), "w") as f:
    json.dump(config, f)
  inits = {"asga": nnrl.exponential(3.0), "unconstrained": jax.nn.initializers.lecun_normal()}
  for method, init in inits.items():
    actors = [drawn_actor(init, seed=s) for s in range(2)]
    critics = [{"Dense_0": {"kernel": jnp.zeros((4, 1)), "bias": jnp.zeros(1)}}] * 2  # unused
    stack = lambda trees: jax.tree.map(lambda *x: jnp.stack(x), *trees)
    run_folder.save_params(run_dir, method, {"actor": stack(actors), "critic": stack(critics)})
  return run_dir


@pytest.fixture(scope="module")
def explained(fake_run):
  """explain_run on the fake run's given states, once for the tests that read its outputs: (results, stderr)."""
  stderr = io.StringIO()
  with contextlib.redirect_stderr(stderr):
    results = explain.explain_run(fake_run, states=uniform_states(32), steps=50)
  return results, stderr.getvalue()


def test_explain_run_writes_all_outputs_and_skips_missing_method(fake_run, explained):
  run_dir = fake_run
  results, stderr = explained
  assert "skipping csga-kaiming" in stderr
  out = os.path.join(run_dir, "explain")
  for name in OUTPUTS:
    assert os.path.getsize(os.path.join(out, name)) > 1000, name
  # Figures of the non-negative and of the signed actor.
  for method in ("asga", "unconstrained"):
    _assert_png(os.path.join(out, f"part_based_{method}.png"))
    _assert_png(os.path.join(out, f"input_optimisation_{method}.png"))
  with open(os.path.join(out, "explain.json")) as f:
    assert json.load(f) == json.loads(json.dumps(results))
  assert sorted(results["methods"]) == ["asga", "unconstrained"]
  asga, signed = results["methods"]["asga"], results["methods"]["unconstrained"]
  assert len(asga["per_seed"]) == 2 and asga["mean"]["cancellation_ratio"] == 0.0
  assert asga["mean"]["min_param"] >= 0.0
  assert signed["mean"]["cancellation_ratio"] > 0.0 and signed["mean"]["min_param"] < 0.0
  moved = signed["per_seed"][0]["input_optimisation"]["forward"]["most_moved_input"]
  assert moved in OBSERVATION_NAMES + ("none",)
  with open(os.path.join(out, "explain.md")) as f:
    table = f.read()
  assert "| asga | 2 |" in table and "| unconstrained | 1 |" in table
  # The faithfulness and compactness of every explanation, per seed and over seeds.
  for method in ("asga", "unconstrained"):
    numbers = results["methods"][method]["mean"]["faithfulness"]
    assert 0.0 <= numbers["state_share"] <= 1.0 and 0.0 <= numbers["parts_for_90pct"] <= 4.0
    assert set(numbers["explanations"]) == set(faithfulness.EXPLANATIONS)
    for name, curves in numbers["explanations"].items():
      assert all(len(curves[f"{kind}_curve{norm}"]) == 5 for kind in ("deletion", "insertion") for norm in ("", "_normalised"))
      np.testing.assert_allclose(curves["deletion_curve_normalised"][0], 0.0, atol=1e-6)
    assert numbers["ig_completeness_error_max"] < 0.05  # IG's own check, up to its Riemann sum
    assert numbers["shapley_efficiency_error_max"] < 1e-4
  random = results["methods"]["asga"]["per_seed"][1]["faithfulness"]["explanations"]["random"]
  assert random["aopc"] == pytest.approx(np.mean([random["deletion_curve"][0] - c for c in random["deletion_curve"]]),
                                         abs=1e-5)
  difference = results["faithfulness_comparisons"]["unconstrained"]["state_share"]
  assert difference[1] <= difference[0] <= difference[2] or np.isnan(difference[1])
  assert results["faithfulness_comparisons"]["unconstrained"]["seeds"] == 2  # seed 0 with 0, 1 with 1
  assert "faithfulness_comparisons_balanced_seeds" not in results  # given states: no episodes to balance
  _assert_png(os.path.join(out, "deletion.png"))
  assert "## Faithfulness and compactness of the explanations" in table
  assert "asga minus each method" in table and "## Figure 3 over seeds" in table


def _numbers(tree):
  """Every number in a JSON tree."""
  if isinstance(tree, dict):
    return [x for v in tree.values() for x in _numbers(v)]
  if isinstance(tree, list):
    return [x for v in tree for x in _numbers(v)]
  return [float(tree)] if isinstance(tree, (int, float)) and not isinstance(tree, bool) else []


def test_every_number_explain_md_reports_is_in_explain_json(fake_run, explained):
  with open(os.path.join(fake_run, "explain", "explain.json")) as f:
    results = json.load(f)
  with open(os.path.join(fake_run, "explain", "explain.md")) as f:
    report = f.read()
  section = report[report.index("## Figure 3 over seeds"):report.index("## Per seed")]
  comparisons = [results[k] for k in results if k.startswith("faithfulness_comparisons")]
  shown = 0
  for row in (line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| ---")):
    method = row.split("|")[1].strip()
    # A row's numbers come from its method's entry, or from the comparisons with it.
    known = np.asarray([x for x in _numbers([results["methods"].get(method, {})] + [c.get(method, {}) for c in comparisons])
                        if np.isfinite(x)] or [np.nan])
    for text in re.findall(r"(?<![\w.])[+-]?\d+\.\d+(?:e[+-]\d+)?", row):
      value, decimals = float(text), len(text.split("e")[0].split(".")[1])
      tolerance = 0.5 * 10.0 ** -decimals * (abs(value) if "e" in text else 1.0) * 1.0001
      assert np.any(np.abs(known - value) <= tolerance + 1e-12), f"{text} in explain.md ({method}) is not in explain.json"
      shown += 1
  assert shown > 200  # every explanation of both methods, their differences, Figure 3
  # And every explanation carries every number, per seed and over seeds.
  for method in results["methods"].values():
    for numbers in [method["mean"]["faithfulness"]] + [n["faithfulness"] for n in method["per_seed"]]:
      for name, values in numbers["explanations"].items():
        expected = {"aopc", "aopc_deletion_normalised", "aopc_insertion_normalised", "deletion_curve",
                    "insertion_curve", "deletion_curve_normalised", "insertion_curve_normalised"}
        expected |= {"parts_for_90pct"} if name != "random" else set()
        expected |= {"rank_agreement_with_shapley"} if name not in ("random", faithfulness.REFERENCE) else set()
        assert set(values) == expected, name
    assert set(method["explanation_differences"]) == set(faithfulness.EXPLANATIONS) - {"paper_parts"}
    optimisation = method["mean"]["input_optimisation"]["forward"]
    assert sum(optimisation["most_moved_counts"].values()) == len(method["per_seed"])
    assert 0.0 <= optimisation["agreement_with_shapley_share"] <= 1.0


@pytest.mark.slow
def test_a_symmetric_range_run_is_read_on_the_unit_range(fake_run, tmp_path, capsys):
  # The actors trained on [-1, 1] are read as the same actors on (x + 1) / 2: their numbers are
  # those of a unit-range run of the rewritten actors on the mapped states, and a non-negative
  # actor cancels nothing (on [-1, 1] inputs its first layer would).
  from nnrl.analysis import attribution
  symmetric_run, unit_run = str(tmp_path / "symmetric"), str(tmp_path / "unit")
  for run_dir in (symmetric_run, unit_run):
    shutil.copytree(fake_run, run_dir, ignore=shutil.ignore_patterns("explain"))
  config_path = os.path.join(symmetric_run, "config.json")
  with open(config_path) as f:
    config = json.load(f)
  config["plan"]["env"]["observation_range"] = "symmetric"
  with open(config_path, "w") as f:
    json.dump(config, f)
  saved = run_folder.load_params(fake_run, "asga")
  run_folder.save_params(unit_run, "asga", {**saved, "actor": jax.vmap(attribution.unit_range_params)(saved["actor"])})
  states = 2 * uniform_states(32) - 1
  read = explain.explain_run(symmetric_run, states=states, methods=["asga"], steps=50)
  assert "warning" not in capsys.readouterr().err
  unit = explain.explain_run(unit_run, states=(states + 1) / 2, methods=["asga"], steps=50)
  assert read["settings"]["observation_range"] == "symmetric" and "(x + 1) / 2" in read["settings"]["inputs_read_as"]
  mine, theirs = read["methods"]["asga"]["mean"], unit["methods"]["asga"]["mean"]
  assert mine["cancellation_ratio"] == 0.0 and mine["min_param"] >= 0.0
  assert float(explain.cancellation_ratio(jax.tree.map(lambda x: x[0], saved["actor"]), states)["total"]) > 0.0
  np.testing.assert_allclose(_numbers(mine["faithfulness"]), _numbers(theirs["faithfulness"]), rtol=1e-4, atol=1e-5)
  with open(os.path.join(symmetric_run, "explain", "explain.md")) as f:
    assert "(x + 1) / 2" in f.read()


def test_explain_run_rolls_out_the_env(fake_run, tmp_path):
  out_dir = str(tmp_path / "out")
  results = explain.explain_run(fake_run, out_dir, methods=["unconstrained"], episodes=2, steps=20)
  for name in OUTPUTS:
    assert os.path.isfile(os.path.join(out_dir, name))
  per_seed = results["methods"]["unconstrained"]["per_seed"]
  assert all(0 < s["num_states"] <= 2 * 30 for s in per_seed)
  assert all(0 < s["greedy_return"] <= 30 for s in per_seed)
  assert results["faithfulness_comparisons_balanced_seeds"] == {}  # one method: nothing to compare


def test_cli_rejects_bad_input_and_writes_nothing(tmp_path, capsys):
  empty = tmp_path / "not_a_run"
  empty.mkdir()
  assert explain_cli.main([str(empty)]) == 2
  err = capsys.readouterr().err.strip()
  assert err.startswith("nnrl.explain: error:") and "\n" not in err
  assert explain_cli.main([str(tmp_path / "missing")]) == 2
  (empty / "config.json").write_text(json.dumps({"methods": ["asga"], "seeds": 1}))
  assert explain_cli.main([str(empty)]) == 2  # no nnrl format marker
  (empty / "config.json").write_text(json.dumps({"format": run_folder.FORMAT, "methods": ["asga"], "seeds": 1}))
  assert explain_cli.main([str(empty)]) == 2  # no params folder
  assert explain_cli.main([str(empty), "--methods", "nope"]) == 2
  assert sorted(os.listdir(empty)) == ["config.json"]
  with pytest.raises(SystemExit) as exit_info:
    explain_cli.main(["--help"])
  assert exit_info.value.code == 0


def test_a_seed_balances_within_ten_percent_of_the_best_seeds_greedy_return():
  # The tuned run's best actors last 176.25 steps on average from explain's 16 starts (two starts
  # end at step 45 for every actor): a seed at 174.9 balances, one at 131.1 or 20.6 does not.
  methods = {"asga": {"per_seed": [{"greedy_return": 176.25}, {"greedy_return": 174.9}]},
             "unconstrained": {"per_seed": [{"greedy_return": 131.1}, {"greedy_return": 20.6}]}}
  threshold = explain.balanced_return(methods)
  assert threshold == pytest.approx(0.9 * 176.25)
  assert [r >= threshold for r in (176.25, 174.9, 131.1, 20.6)] == [True, True, False, False]
