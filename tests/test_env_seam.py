"""The environment seam (issue 29): what a run knows of its env comes from one registry entry.

A second env, registered from outside nnrl (tests/point_mass.py), trains through the command
line, is explained, and is read back through ``TrainedRun``; the cart-pole's registry entry
agrees with the env class it names.
"""

import inspect
import json
import os

import pytest

import point_mass
from nnrl.runs.trained_run import Refused, TrainedRun
from nnrl.settings.config import TrainConfig, UsageError, make_plan
from nnrl.settings.envs import ENVS, WHEELED_CARTPOLE, EnvConfig, EnvSpec, env_spec, make_env, register_env
from nnrl.train import main

TINY = ["--preset", "vectorised", "--methods", "asga", "--seeds", "2", "--episodes", "40",
        "--num-envs", "4", "--rollout-length", "10", "--minibatch-size", "8", "--update-epochs", "2",
        "--updates-per-chunk", "5", "--eval-episodes", "4", "--no-progress", "--no-render", "--cpu-devices", "1"]


def test_the_cartpole_entry_is_the_cartpole_class():
  from nnrl.envs import wheeled_cartpole as wc
  defaults = inspect.signature(wc.WheeledCartPole.__init__).parameters
  entry = WHEELED_CARTPOLE.defaults
  assert (entry.model, entry.reset_noise, entry.observation_range) == tuple(
      defaults[name].default for name in ("model", "reset_noise", "observation_range"))
  assert set(WHEELED_CARTPOLE.settings) == set(defaults) - {"self"}
  assert entry.episode_length == wc.EPISODE_LENGTH == wc.WheeledCartPole.episode_length
  assert set(WHEELED_CARTPOLE.choices["model"]) == set(wc.MODEL_FILES)
  assert WHEELED_CARTPOLE.choices["observation_range"] == wc.OBSERVATION_RANGE_CHOICES
  assert (WHEELED_CARTPOLE.observation_names, WHEELED_CARTPOLE.action_names) == (wc.OBSERVATION_NAMES,
                                                                                 wc.ACTION_NAMES)
  assert WHEELED_CARTPOLE.factory() is wc.WheeledCartPole


def test_make_env_builds_the_settings_it_is_given():
  env = make_env(EnvConfig(name="wheeled-cartpole", episode_length=195, model="rolling", reset_noise=0.0,
                           observation_range="symmetric"))
  assert (env.reset_noise, env.observation_range, env.model_name) == (0.0, "symmetric", "rolling")
  assert make_env(point_mass.SPEC.defaults).reset_noise == 0.3
  with pytest.raises(ValueError, match="unknown env 'nope': choose from wheeled-cartpole"):
    make_env(EnvConfig(name="nope", episode_length=5))


def test_a_registry_entry_is_checked():
  with pytest.raises(ValueError, match="unknown setting 'gravity'"):
    EnvSpec(name="x", make=dict, defaults=EnvConfig(name="x", episode_length=5), settings=("gravity",),
            observation_names=("a",), action_names=("l", "r"))
  with pytest.raises(ValueError, match="figure state 'f' has 1 values, not one per observation"):
    EnvSpec(name="x", make=dict, defaults=EnvConfig(name="x", episode_length=5), settings=(),
            observation_names=("a", "b"), action_names=("l", "r"), figure_states={"f": (0.5,)})
  with pytest.raises(ValueError, match="an env named 'wheeled-cartpole' is registered already"):
    register_env(EnvSpec(name="wheeled-cartpole", make=dict, defaults=EnvConfig(name="wheeled-cartpole",
                                                                                episode_length=5),
                         settings=(), observation_names=("a",), action_names=("l", "r")))
  register_env(point_mass.SPEC)  # registering the same entry again changes nothing
  assert ENVS["point-mass"] is point_mass.SPEC and env_spec("point-mass") is point_mass.SPEC


def test_a_plan_takes_the_envs_settings_and_its_time_limit():
  plan = make_plan(TrainConfig(env="point-mass", preset="vectorised", methods=("asga",)))
  assert plan.env == point_mass.SPEC.defaults and plan.agent_config.episode_length == point_mass.EPISODE_LENGTH
  # A preset's env settings reach an env that takes them (deepbots' rest starts), and no other.
  rest = make_plan(TrainConfig(env="point-mass", preset="deepbots", methods=("asga",), minibatch_size=8))
  assert (rest.env.reset_noise, rest.env.observation_range) == (0.0, None)
  assert make_plan(TrainConfig(env="point-mass", reset_noise=0.1)).env.reset_noise == 0.1
  for changes, flag in (({"observation_range": "unit"}, "--observation-range"), ({"env_model": "contact"}, "--env-model"),
                        ({"mjcf": "model.xml"}, "--mjcf")):
    with pytest.raises(UsageError, match=f"^{flag} does not apply to env 'point-mass' \\(its settings: --reset-noise\\)$"):
      make_plan(TrainConfig(env="point-mass", **changes))


def test_a_registered_env_trains_is_explained_and_reads_back(tmp_path):
  out = str(tmp_path / "run")
  assert main([*TINY, "--env", "point-mass", "--out", out]) == 0
  with open(os.path.join(out, "config.json")) as f:
    recorded = json.load(f)
  assert recorded["env"] == "point-mass"
  assert recorded["plan"]["env"] == {"name": "point-mass", "reset_noise": 0.3, "control_dt": point_mass.DT,
                                     "episode_length": point_mass.EPISODE_LENGTH}
  assert recorded["plan"]["agent_config"]["episode_length"] == point_mass.EPISODE_LENGTH

  run = TrainedRun.open(out)
  assert run.env_config() == point_mass.SPEC.defaults and run.env_spec() is point_mass.SPEC
  assert isinstance(run.make_env(), point_mass.PointMass)
  with open(os.path.join(out, "results", "asga.json")) as f:
    evaluation = json.load(f)["evaluation"]
  assert len(evaluation) == 2 and all(0 < r <= point_mass.EPISODE_LENGTH for r in evaluation)
  # The explanations speak of the env's inputs, actions and states.
  with open(os.path.join(out, "explain", "explain.json")) as f:
    explained = json.load(f)
  assert explained["settings"]["figure_states"] == {k: list(v) for k, v in point_mass.SPEC.figure_states.items()}
  assert f"up to {point_mass.EPISODE_LENGTH} steps" in explained["settings"]["states"]
  per_seed = explained["methods"]["asga"]["per_seed"]
  assert len(per_seed) == 2 and all(0 < s["greedy_return"] <= point_mass.EPISODE_LENGTH for s in per_seed)
  assert per_seed[0]["min_param"] >= 0  # asga's actor stays non-negative in any env
  with open(os.path.join(out, "explain", "explain.md")) as f:
    assert "push right" in f.read()
  assert os.path.isfile(os.path.join(out, "explain", "part_based_asga.png"))
  with open(os.path.join(out, "table.md")) as f:
    assert f"maximum return {point_mass.EPISODE_LENGTH}." in f.read()
  # A finished run resumes as one (its env's settings checked against the record).
  assert main(["--resume", out, "--no-progress", "--no-explain"]) == 0


def test_a_run_in_an_env_not_registered_here_is_refused_in_one_line(tmp_path):
  run = TrainedRun(str(tmp_path), {"methods": ["asga"], "plan": {"env": {"name": "moon-lander", "episode_length": 9}}})
  with pytest.raises(Refused, match="trained in an env not registered here: unknown env 'moon-lander'"):
    run.env_config()


def test_older_run_folders_read_as_the_cartpole():
  # config.json layouts from before the env had a name: the cart-pole, its defaults where unrecorded.
  read = lambda config: TrainedRun("run", config).env_config()
  assert read({"env": {}}) == EnvConfig(name="wheeled-cartpole", episode_length=195)
  assert read({"env": {"reset_noise": 0.1, "control_dt": 0.032}, "episode_length": 50}) == EnvConfig(
      name="wheeled-cartpole", episode_length=50, reset_noise=0.1)
  assert read({"env_model": "contact", "mjcf": None, "reset_noise": 0.02, "episode_length": 100}) == EnvConfig(
      name="wheeled-cartpole", episode_length=100, model="contact", reset_noise=0.02)
  trainer = {"env_model": "rolling", "plan": {"env": {"model": "contact", "xml_path": None, "reset_noise": 0.03,
                                                      "episode_length": 60}}}
  assert read(trainer) == EnvConfig(name="wheeled-cartpole", episode_length=60, model="contact", reset_noise=0.03)
  assert read(trainer).settings() == {"model": "contact", "reset_noise": 0.03}


@pytest.mark.slow
def test_a_run_folder_from_before_the_env_had_a_name_still_resumes(tmp_path):
  # Today's config.json less what this change added ("env", and the name in plan.env) is what
  # main wrote before it (tests/golden/restructure.json: every other file the same, bit for bit).
  out = str(tmp_path / "run")
  cartpole = [a if a != "asga" else "csga-xavier" for a in TINY]
  assert main([*cartpole, "--no-explain", "--out", out]) == 0
  path = os.path.join(out, "config.json")
  with open(path) as f:
    config = json.load(f)
  del config["env"], config["plan"]["env"]["name"]
  with open(path, "w") as f:
    json.dump(config, f)
  assert TrainedRun.open(out).env_config().name == "wheeled-cartpole"
  assert main(["--resume", out, "--no-progress", "--no-explain"]) == 0
  # The record is checked as before: an env setting edited since the start is refused.
  config["reset_noise"] = 0.2
  with open(path, "w") as f:
    json.dump(config, f)
  assert main(["--resume", out, "--no-progress", "--no-explain"]) == 2


def test_the_command_lines_refuse_a_run_of_an_unregistered_env_writing_nothing(tmp_path):
  from cli_helpers import run_command, snapshot
  from nnrl.runs import run_folder
  run_dir = tmp_path / "run"
  (run_dir / "params").mkdir(parents=True)
  (run_dir / "params" / "asga.msgpack").write_bytes(b"")
  (run_dir / "config.json").write_text(json.dumps(
      {"format": run_folder.FORMAT, "methods": ["asga"], "seeds": 1, "env": "moon-lander",
       "plan": {"env": {"name": "moon-lander", "episode_length": 9}}}))
  before = snapshot(tmp_path)
  for module in ("nnrl.explain", "nnrl.render"):
    done = run_command([str(run_dir)], cwd=str(tmp_path), module=module, timeout=120)
    assert done.returncode == 2, (module, done.stderr)
    assert done.stderr.count("\n") == 1 and "unknown env 'moon-lander'" in done.stderr, (module, done.stderr)
  assert snapshot(tmp_path) == before  # no explain/ or videos/ folder, no lock left
