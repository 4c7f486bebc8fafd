"""A run's configuration, checked the same way from the command line and from config.json.

* the typed loader of config.json (``nnrl.settings.config.config_from_json``): every wrong JSON type,
  unknown or missing key and null is one line naming the file, the key, the value and what is
  allowed;
* ``--resume`` of a folder whose config.json was edited, through the real command line: one
  line, exit 2, the folder untouched, or, for an edit that changes only how the run finishes,
  a normal resume; a config that disagrees with the checkpoints (2 seeds saved, 3 asked for)
  is refused;
* a property-based fuzz of config.json (hypothesis): swapped types, dropped and added keys,
  nested values, huge numbers, NaN as a string, unicode, truncated JSON;
* the coordinator address, and chunk sizes that shrink to fit short runs.
"""

import contextlib
import io
import json
import os
import re
import shutil
import socket

import hypothesis
import hypothesis.strategies as st
import pytest

from cli_helpers import TINY, run_command, snapshot as _snapshot
from nnrl.runs import run_folder
from nnrl.settings.config import (ADDED_SETTINGS, DISTILLATION_SETTINGS, INVOCATION_SETTINGS, TrainConfig, UsageError,
                                  config_from_json, config_to_json, make_plan)
from nnrl.training.output import resolve

def _cli(args, cwd):
  return run_command(args, cwd, timeout=300)


def _valid_json() -> dict:
  """What a new run writes (the plan aside): every setting, in JSON types."""
  from nnrl.settings.config import config_to_json
  return dict(config_to_json(TrainConfig()), format=run_folder.FORMAT, plan={})


# -- the typed loader ----------------------------------------------------------------------------
@pytest.mark.parametrize("key, value, message", [
    ("seeds", "two", "'seeds' is \"two\", expected an integer"),
    ("seeds", 3.5, "'seeds' is 3.5, expected an integer"),
    ("seeds", True, "'seeds' is true, expected an integer"),
    ("seeds", None, "'seeds' is null, expected an integer"),
    ("seeds", [2], "'seeds' is [2], expected an integer"),
    ("methods", "asga", "'methods' is \"asga\", expected a list of strings"),
    ("methods", ["asga", 3], "'methods' is [\"asga\", 3], expected a list of strings"),
    ("episodes", "100", "'episodes' is \"100\", expected null or an integer"),
    ("actor_lr", "NaN", "'actor_lr' is \"NaN\", expected null or a number"),
    ("overwrite", 0, "'overwrite' is 0, expected true or false"),
    ("preset", {"name": "paper"}, "'preset' is {\"name\": \"paper\"}, expected a string"),
    ("sweep_actor_lrs", [0.1, "x"], "'sweep_actor_lrs' is [0.1, \"x\"], expected a list of numbers"),
    ("reset_noise", "\u00e9" * 100, "'reset_noise' is \"" + "\u00e9" * 56 + "...,"),
])
def test_a_wrong_json_type_is_one_line_naming_file_key_value_and_type(key, value, message):
  data = _valid_json()
  data[key] = value
  with pytest.raises(UsageError) as caught:
    config_from_json(data, "run/config.json")
  assert str(caught.value).startswith("run/config.json: ") and message.rstrip(",") in str(caught.value)
  assert "\n" not in str(caught.value)


def test_unknown_missing_and_non_object_configs_are_refused():
  data = _valid_json()
  with pytest.raises(UsageError, match="unknown key 'sedes'"):
    config_from_json(dict(data, sedes=2), "c.json")
  del data["seeds"]
  with pytest.raises(UsageError, match="c.json: key 'seeds' is missing"):
    config_from_json(data, "c.json")
  with pytest.raises(UsageError, match="holds list, expected an object"):
    config_from_json([1, 2], "c.json")


def test_json_numbers_become_the_field_types_and_invocation_settings_may_be_absent():
  data = _valid_json()
  data.update(actor_lr=1, sweep_actor_lrs=[1, 0.5], methods=["asga"])
  for key in INVOCATION_SETTINGS:
    data.pop(key, None)
  config = config_from_json(data)
  assert config.actor_lr == 1.0 and isinstance(config.actor_lr, float)
  assert config.sweep_actor_lrs == (1.0, 0.5) and config.methods == ("asga",)
  assert config == TrainConfig(actor_lr=1.0, sweep_actor_lrs=(1.0, 0.5), methods=("asga",))


# -- --resume of an edited folder, through the command line ---------------------------------------
@pytest.fixture(scope="module")
def finished_run(finished_tiny_run):
  return finished_tiny_run  # tests/conftest.py: one per session, read only


def _edited(finished_run, where, edit):
  run = os.path.join(where, "run")
  shutil.copytree(finished_run, run)
  path = os.path.join(run, "config.json")
  data = json.load(open(path))
  edit(data)
  with open(path, "w") as f:
    json.dump(data, f)
  return run


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(seeds="two"), "'seeds' is \"two\", expected an integer"),
    (lambda d: d.update(seeds=3.5), "'seeds' is 3.5, expected an integer"),
    (lambda d: d.update(methods="asga"), "'methods' is \"asga\", expected a list of strings"),
    (lambda d: d.update(episodes=-3), "config.json: --episodes must be > 0, got -3"),
    (lambda d: d.update(seeds=3), "its settings give runs = 3, but the run was started with 2"),
    (lambda d: d.update(episodes=120), "its settings give agent_config.episodes = 120, but the run was started "
                                       "with 60"),
    (lambda d: d.update(actor_lr=0.2), "actor_lrs = [0.2], but the run was started with [0.1]"),
    (lambda d: d.pop("plan"), "key 'plan' is missing"),
    (lambda d: d.update(episodes=10**30), "--episodes must be at most 10,000,000"),
    (lambda d: d.update(first_seed=3), "its settings give first_seed = 3, but the run was started with 0"),
    (lambda d: d.update(first_seed=-1), "config.json: --first-seed must be >= 0, got -1"),
])
def test_resume_of_an_edited_config_is_one_line_exit_2_nothing_written(finished_run, tmp_path, edit, message):
  run = _edited(finished_run, str(tmp_path), edit)
  before = _snapshot(str(tmp_path))
  result = _cli(["--resume", run], cwd=str(tmp_path))
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 2 and len(lines) == 1, result.stderr[-2000:]
  assert lines[0].startswith(f"nnrl.train: error: {run}/config.json: ") and message in lines[0], lines[0]
  assert _snapshot(str(tmp_path)) == before


def test_resume_after_editing_how_the_run_finishes_resumes(finished_run, tmp_path):
  run = _edited(finished_run, str(tmp_path), lambda d: d.update(eval_episodes=5, checkpoint_every=3))
  result = _cli(["--resume", run], cwd=str(tmp_path))
  assert result.returncode == 0, result.stderr
  assert "asga: already trained, kept" in result.stderr
  assert os.path.getsize(os.path.join(run, "table.md")) > 0


def test_a_run_from_before_first_seed_existed_resumes_as_seeds_from_0(finished_run, tmp_path):
  # Neither its settings nor its recorded plan name a first seed: it trained seeds 0..N-1.
  run = _edited(finished_run, str(tmp_path), lambda d: (d.pop("first_seed"), d["plan"].pop("first_seed")))
  result = _cli(["--resume", run], cwd=str(tmp_path))
  assert result.returncode == 0 and "asga: already trained, kept" in result.stderr, result.stderr[-2000:]
  assert resolve(TrainConfig(resume=run))[0].seeds == range(0, 2)


# -- --first-seed: the seeds a run trains ------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["--first-seed=-1"], "--first-seed must be >= 0, got -1"),
    (["--first-seed", "2147483647"], "--first-seed 2,147,483,647 with --seeds 2 goes past seed 2,147,483,647"),
    (["--first-seed", "x"], "Error parsing --first-seed"),
])
def test_a_bad_first_seed_is_one_line_exit_2_nothing_written(tmp_path, args, message):
  result = _cli(TINY + ["--out", str(tmp_path / "run"), *args], cwd=str(tmp_path))
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 2 and len(lines) == 1, result.stderr[-2000:]
  assert lines[0].startswith("nnrl.train: error: ") and message in lines[0], lines[0]
  assert os.listdir(tmp_path) == []


def test_the_plan_names_the_seeds_and_their_keys():
  plan = make_plan(TrainConfig(seeds=3, first_seed=32, sweep=True, sweep_actor_lrs=(0.1, 0.3)))
  assert plan.seeds == range(32, 35)
  assert plan.run_labels() == [(0.1, 32), (0.1, 33), (0.1, 34), (0.3, 32), (0.3, 33), (0.3, 34)]
  assert plan.run_label(4) == "seed 33 (actor lr 0.3)"
  assert make_plan(TrainConfig(seeds=2)).run_labels() == [(0.1, 0), (0.1, 1)]


@pytest.fixture(scope="module")
def first_seed_run(tmp_path_factory):
  out = str(tmp_path_factory.mktemp("first_seed") / "run")
  result = _cli(TINY + ["--first-seed", "1", "--out", out], cwd=os.path.dirname(out))
  assert result.returncode == 0, result.stderr
  return out


def _seed_rows(run, seed):
  with open(os.path.join(run, "metrics", "asga.csv")) as f:
    header, *rows = [line.split(",") for line in f.read().splitlines()]
  return [row[header.index("episode"):] for row in rows if row[header.index("seed")] == str(seed)]


def test_first_seed_trains_seeds_k_on_and_seed_k_is_the_same_run(finished_run, first_seed_run):
  config = run_folder.load_config(first_seed_run)
  assert config["first_seed"] == 1 and config["plan"]["first_seed"] == 1
  results = json.load(open(os.path.join(first_seed_run, "results", "asga.json")))
  assert results["first_seed"] == 1 and [r["seed"] for r in results["runs"]] == [1, 2]
  assert "(seeds 1-2)" in open(os.path.join(first_seed_run, "table.md")).read()
  # Seed 1 is run 0 here and run 1 of the run from seed 0: PRNGKey(1) both times, the same run.
  reference = json.load(open(os.path.join(finished_run, "results", "asga.json")))
  assert [r["seed"] for r in reference["runs"]] == [0, 1]
  # (not env_steps: a vectorised run that is done keeps counting its batch's steps until every run is)
  for key in ("training", "training_all", "evaluation", "evaluation_returns", "episodes"):
    assert results[key][0] == reference[key][1], key
    assert results[key][1] != reference[key][0] or key == "episodes", key  # seed 2 is not seed 0
  assert _seed_rows(first_seed_run, 1) == _seed_rows(finished_run, 1) and _seed_rows(first_seed_run, 1)
  assert not _seed_rows(first_seed_run, 0)


def test_resume_keeps_the_first_seed(first_seed_run, tmp_path):
  # Killed after its last checkpoint, before the results: --resume evaluates the restored runs
  # again, from their seeds' keys, so it writes what the uninterrupted run wrote only if it kept them.
  run = os.path.join(str(tmp_path), "run")
  shutil.copytree(first_seed_run, run)
  for name in ("results", "metrics", "params"):
    shutil.rmtree(os.path.join(run, name))
  os.remove(os.path.join(run, "table.md"))
  result = _cli(["--resume", run], cwd=str(tmp_path))
  assert result.returncode == 0, result.stderr[-2000:]
  assert run_folder.load_config(run)["first_seed"] == 1
  resumed, original = (json.load(open(os.path.join(r, "results", "asga.json"))) for r in (run, first_seed_run))
  assert [r["seed"] for r in resumed["runs"]] == [1, 2]
  for key in ("training", "evaluation", "evaluation_returns", "episodes"):
    assert resumed[key] == original[key], key
  assert _seed_rows(run, 2) == _seed_rows(first_seed_run, 2)


# -- the fuzz --------------------------------------------------------------------------------
_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12) | st.sampled_from(["NaN", "inf", "asga", "paper", "", "\u2603", "1e400", "null"]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=5)


@st.composite
def _mutation(draw, keys):
  """(description, function of the config.json text -> the mutated text)."""
  kind = draw(st.sampled_from(["replace", "drop", "add", "nest", "truncate", "plan"]))
  if kind == "truncate":
    cut = draw(st.integers(0, 2000))
    return f"truncate at {cut}", lambda text: text[:cut]
  key = draw(st.sampled_from(sorted(keys)))
  value = draw(_JSON)
  def edit(text):
    data = json.loads(text)
    if kind == "replace":
      data[key] = value
    elif kind == "drop":
      data.pop(key)
    elif kind == "add":
      data[key + "_" + str(value)[:8]] = value
    elif kind == "nest":
      data[key] = {key: data[key]}
    else:  # inside the recorded plan
      data["plan"][draw_plan_key] = value
    return json.dumps(data)
  draw_plan_key = draw(st.sampled_from(["agent", "runs", "actor_lrs", "critic_lr", "agent_config", "env"]))
  return f"{kind} {key} -> {value!r}", edit


def _fuzz(finished_run, scratch, mutation):
  from nnrl.train import main
  description, edit = mutation
  run = os.path.join(scratch, "run")
  shutil.rmtree(run, ignore_errors=True)
  shutil.copytree(finished_run, run)
  path = os.path.join(run, "config.json")
  with open(path) as f:
    text = edit(f.read())
  with open(path, "w") as f:
    f.write(text)
  try:
    mutated = json.loads(text)
  except ValueError:
    mutated = None
  # Turning the explanations or the videos on is a valid edit, but a slow one: not drawn.
  hypothesis.assume(not (isinstance(mutated, dict) and (mutated.get("explain") is True
                                                         or mutated.get("render") is True)))
  before = _snapshot(run)
  err = io.StringIO()
  with contextlib.redirect_stderr(err):
    code = main(["--resume", run, "--no-progress"])
  lines = err.getvalue().strip().splitlines()
  if code == 2:
    assert len(lines) == 1 and lines[0].startswith("nnrl.train: error: "), (description, lines)
    assert _snapshot(run) == before, description
  else:  # still valid and still the run its checkpoints hold: it resumes normally
    assert code == 0, (description, err.getvalue()[-2000:])
    assert "asga: already trained, kept" in err.getvalue(), description
    config = resolve(TrainConfig(resume=run))[0].config
    assert config.seeds == 2 and config.methods == ("asga",), description


def _fuzz_test(examples):
  @hypothesis.settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                       suppress_health_check=list(hypothesis.HealthCheck))
  @hypothesis.given(mutation=_mutation(set(_valid_json())))
  def fuzz(finished_run, tmp_path_factory, mutation):
    _fuzz(finished_run, str(tmp_path_factory.getbasetemp()), mutation)
  return fuzz


test_fuzzed_config_is_refused_in_one_line_or_resumes = _fuzz_test(40)
test_fuzzed_config_many_examples = pytest.mark.slow(_fuzz_test(400))


# -- the coordinator and short runs ---------------------------------------------------------------
@pytest.mark.parametrize("address", ["localhost:99999", "localhost:0", "localhost", ":80", "host:x", "[::1]:"])
def test_a_coordinator_address_must_be_host_and_a_port_in_range(address):
  with pytest.raises(UsageError, match="is not host:port with a port in 1..65535"):
    make_plan(TrainConfig(coordinator=address, num_processes=2))


def test_a_coordinator_with_one_process_is_refused():
  with pytest.raises(UsageError, match="--coordinator localhost:1234 joins several processes"):
    make_plan(TrainConfig(coordinator="localhost:1234"))
  assert make_plan(TrainConfig(coordinator="[::1]:1234", num_processes=2)).config.num_processes == 2


def test_an_unreachable_coordinator_fails_in_bounded_time_with_one_line(tmp_path):
  with socket.socket() as probe:  # a port nobody listens on
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
  result = _cli(TINY + ["--out", str(tmp_path / "run"), "--coordinator", f"127.0.0.1:{port}", "--num-processes",
                        "2", "--process-id", "1", "--coordinator-timeout", "2"], cwd=str(tmp_path))
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 2 and len(lines) == 1, result.stderr[-2000:]
  assert "process 1 could not reach process 0 within 2 s" in lines[0]
  assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("preset, method", [("paper", "asga"), ("deepbots", "asga"), ("vectorised", "asga"),
                                            ("tuned", "asga"), ("dqn", "dqn-asga")])
@pytest.mark.parametrize("episodes", [1, 7, 50])
def test_a_short_run_shrinks_the_presets_chunk_to_fit(preset, method, episodes):
  plan = make_plan(TrainConfig(preset=preset, methods=(method,), episodes=episodes))
  assert plan.agent_config.updates_per_chunk == min(plan.agent_config.max_updates,
                                                    make_plan(TrainConfig(preset=preset, methods=(method,)))
                                                    .agent_config.updates_per_chunk)
  with pytest.raises(UsageError, match="is more than the"):  # one the user set is still checked
    make_plan(TrainConfig(preset=preset, methods=(method,), episodes=episodes, updates_per_chunk=10**6))


@pytest.mark.slow
@pytest.mark.parametrize("preset, method", [("paper", "asga"), ("deepbots", "asga"), ("vectorised", "asga"),
                                            ("tuned", "asga"), ("dqn", "dqn-asga")])
def test_a_three_episode_run_of_every_preset_trains(tmp_path, preset, method):
  # Through the command line: the preset's chunk shrunk to the run's few updates still trains
  # and reports (slow: a compile per preset).
  out = str(tmp_path / "run")
  result = _cli(["--preset", preset, "--methods", method, "--seeds", "2", "--episodes", "3", "--eval-episodes", "2",
                 "--no-explain", "--no-render", "--no-progress", "--cpu-devices", "1", "--out", out], cwd=str(tmp_path))
  assert result.returncode == 0, result.stderr[-2000:]
  assert json.load(open(os.path.join(out, "results", f"{method}.json")))["episodes"] == [3, 3]


# -- the readings of issue 21 as settings ---------------------------------------------------------
@pytest.mark.parametrize("changes, message", [
    ({"advantage": "td"}, "advantage 'td' is not one of gae, mc"),
    ({"preset": "vectorised", "advantage": "mc"}, "--advantage does not apply to preset 'vectorised'"),
    ({"max_grad_norm": -1.0}, "max-grad-norm must be >= 0 (0: no clipping), got -1.0"),
    ({"max_grad_norm": float("inf")}, "--max-grad-norm must be a finite number, got inf"),
    ({"actor_bias_init": -0.1}, "actor-bias-init must be a number >= 0"),
    ({"preset": "dqn", "methods": ("dqn-asga",), "actor_bias_init": 0.0},
     "--actor-bias-init does not apply to preset 'dqn'"),
    ({"observation_range": "wide"}, "--observation-range 'wide' is not one of unit, symmetric"),
])
def test_a_bad_reading_is_refused_naming_it(changes, message):
  with pytest.raises(UsageError, match=re.escape(message)):
    make_plan(TrainConfig(**changes))


def test_the_deepbots_preset_is_the_deepbots_agent_and_the_flags_still_win():
  plan = make_plan(TrainConfig(preset="deepbots"))
  cfg = plan.agent_config
  assert (cfg.advantage, cfg.minibatch_size, cfg.update_epochs, cfg.actor_optimizer, cfg.critic_optimizer,
          cfg.max_grad_norm, cfg.normalize_advantages) == ("mc", 195, 5, "adam", "adam", 0.5, False)
  assert (plan.actor_lrs, plan.critic_lr, plan.env.reset_noise, plan.env.observation_range) == ((1e-3,), 3e-3, 0.0,
                                                                                                "symmetric")
  plan = make_plan(TrainConfig(preset="deepbots", reset_noise=0.05, observation_range="unit", advantage="gae"))
  assert (plan.env.reset_noise, plan.env.observation_range, plan.agent_config.advantage) == (0.05, "unit", "gae")
  paper = make_plan(TrainConfig())
  assert (paper.env.reset_noise, paper.env.observation_range, paper.agent_config.advantage) == (0.05, "unit", "gae")


def test_a_config_json_from_before_the_reading_settings_loads_with_their_defaults():
  # Runs recorded before these settings existed trained with their defaults: they still resume.
  data = _valid_json()
  for key in ADDED_SETTINGS:
    data.pop(key, None)  # a run without a teacher does not record the distillation settings at all
  assert config_from_json(data) == config_from_json(_valid_json())


def test_a_run_without_a_teacher_records_no_distillation_setting():
  # So its config.json is the one nnrl wrote before distillation existed (tests/golden).
  assert not set(DISTILLATION_SETTINGS) & set(_valid_json())
  with_teacher = config_to_json(TrainConfig(teacher="runs/teacher", distill_kl=1.0))
  assert {k: with_teacher[k] for k in ("teacher", "distill_kl", "distill_only")} == {
      "teacher": "runs/teacher", "distill_kl": 1.0, "distill_only": False}
  assert config_from_json(dict(with_teacher, format=run_folder.FORMAT, plan={})).teacher == "runs/teacher"


def test_the_entropy_coefficient_is_a_setting_of_the_ppo_agents():
  # Added after the declarations (issue 29): one field in nnrl/settings/config.py, one check in
  # nnrl/agents/configs.py; the command line, its help, config.json and resume follow.
  for preset in ("paper", "deepbots", "vectorised", "tuned"):
    assert make_plan(TrainConfig(preset=preset)).agent_config.entropy_coef == 0.0  # the paper has none
    assert make_plan(TrainConfig(preset=preset, entropy_coef=0.01)).agent_config.entropy_coef == 0.01
  with pytest.raises(UsageError, match="^--entropy-coef does not apply to preset 'dqn' \\(agent dqn\\)"):
    make_plan(TrainConfig(preset="dqn", methods=("dqn",), entropy_coef=0.01))
  with pytest.raises(UsageError, match="^entropy-coef must be >= 0 \\(0: no entropy bonus\\), got -0.1$"):
    make_plan(TrainConfig(entropy_coef=-0.1))
  with pytest.raises(UsageError, match="^--entropy-coef must be a finite number, got inf$"):
    make_plan(TrainConfig(entropy_coef=float("inf")))
  # A run folder from before it existed lacks it, and trained with the preset's (no override).
  data = _valid_json()
  del data["entropy_coef"]
  assert config_from_json(data).entropy_coef is None
  from nnrl.train import parse_args
  assert parse_args(["--entropy-coef", "0.02"]).entropy_coef == 0.02
