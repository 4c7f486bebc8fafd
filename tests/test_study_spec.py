"""The study spec: parsing, design expansion, the train commands, and every bad input.

Every bad input gets exit code 2, one line on stderr (``nnrl.study: error: ...``) and leaves
the file system as it was; these run ``nnrl.study.main`` in-process (fast), and a few run the
real ``python -m nnrl.study`` in a subprocess.
"""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from nnrl import study
from nnrl.runs import run_folder
from nnrl.studies import runner
from nnrl.settings.config import TrainConfig, config_to_json, make_plan
from nnrl.studies.spec import (cell_dir, check_cells, design_cells, flag_arguments, load_spec, train_command,
                               train_config)

HEAD = """
name = "s"
preset = "vectorised"
methods = ["asga", "unconstrained"]
seeds = 3
episodes = 50
"""
TWO_FACTORS = HEAD + """
[settings]
eval_episodes = 8
explain = false

[factors.opt]
paper = {}
adam = { actor_optimizer = "adam", actor_lr = 0.001 }

[factors.start]
noise = {}
rest = { reset_noise = 0.0 }
wide = { reset_noise = 0.1 }

[cells.mix]
actor_optimizer = "adam"
reset_noise = 0.0
eval_episodes = 16
"""


def _spec(tmp_path, text, name="spec.toml"):
  path = tmp_path / name
  path.write_text(textwrap.dedent(text))
  return str(path)


def _snapshot(root):
  found = {}
  for directory, folders, files in os.walk(root):
    for name in folders + files:
      stat = os.lstat(os.path.join(directory, name))
      found[os.path.relpath(os.path.join(directory, name), root)] = (stat.st_size, stat.st_mtime_ns)
  return found


def test_one_at_a_time_changes_each_factor_alone(tmp_path):
  spec = load_spec(_spec(tmp_path, TWO_FACTORS))
  cells = design_cells(spec)
  assert [c.name for c in cells] == ["base", "opt=adam", "start=rest", "start=wide", "mix"]
  base, adam, rest, _, mix = cells
  assert base.settings == {"episodes": 50, "eval_episodes": 8, "explain": False} and base.changes == {}
  assert adam.settings == {**base.settings, "actor_optimizer": "adam", "actor_lr": 0.001}
  assert rest.levels == (("start", "rest"),) and rest.changes == {"reset_noise": 0.0}
  # An extra cell's own table wins over [settings].
  assert mix.extra and mix.settings == {"episodes": 50, "eval_episodes": 16, "explain": False,
                                        "actor_optimizer": "adam", "reset_noise": 0.0}
  assert spec.proposed == "asga" and spec.baselines == ("unconstrained",) and spec.design == "one-at-a-time"


def test_full_factorial_gives_every_combination(tmp_path):
  spec = load_spec(_spec(tmp_path, TWO_FACTORS.replace('episodes = 50', 'episodes = 50\ndesign = "full-factorial"')))
  names = [c.name for c in design_cells(spec)]
  assert names == ["base", "start=rest", "start=wide", "opt=adam", "opt=adam+start=rest", "opt=adam+start=wide",
                   "mix"]
  both = design_cells(spec)[4]
  assert both.changes == {"actor_optimizer": "adam", "actor_lr": 0.001, "reset_noise": 0.0}


def test_commands_are_the_command_line_of_nnrl_train(tmp_path):
  spec = load_spec(_spec(tmp_path, TWO_FACTORS))
  cells = check_cells(spec, "out")
  assert train_command(spec, cells[1], "out", resume=False) == [
      "--preset", "vectorised", "--methods", "asga", "unconstrained", "--seeds", "3", "--first-seed", "0",
      "--episodes=50", "--eval-episodes=8", "--no-explain", "--actor-optimizer=adam", "--actor-lr=0.001",
      "--out", os.path.join("out", "cells", "opt=adam"), "--no-render", "--no-progress"]
  assert train_command(spec, cells[1], "out", resume=True) == ["--resume", os.path.join("out", "cells", "opt=adam"),
                                                                "--no-progress"]
  assert flag_arguments({"explain": True, "reset_noise": -0.5, "num_envs": 8, "env_model": "contact",
                         "actor_lr": 1e-05}) == ["--explain", "--reset-noise=-0.5", "--num-envs=8",
                                                 "--env-model=contact", "--actor-lr=1e-05"]
  assert cell_dir("out", cells[0]) == os.path.join("out", "cells", "base")


def test_the_normalised_spec_fills_the_defaults(tmp_path):
  spec = load_spec(_spec(tmp_path, HEAD + "[factors.f]\na = {}\nb = { reset_noise = 0.0 }\n"))
  assert spec.normalised() == {"name": "s", "preset": "vectorised", "methods": ["asga", "unconstrained"], "seeds": 3,
                               "episodes": 50, "design": "one-at-a-time", "proposed": "asga", "settings": {},
                               "factors": {"f": {"a": {}, "b": {"reset_noise": 0.0}}}, "cells": {}}


def _fake_run(spec, cell_name, path, **changes):
  """A cell folder as nnrl.train leaves it after writing its config.json (no checkpoint yet)."""
  cell = next(c for c in design_cells(spec) if c.name == cell_name)
  os.makedirs(path)
  config = train_config(spec, cell.settings, path, "test")
  with open(os.path.join(path, "config.json"), "w") as f:
    json.dump({"format": run_folder.FORMAT, **config_to_json(config), **changes}, f)


def test_the_cell_states(tmp_path):
  path = str(tmp_path / "cell")
  assert runner.cell_state(path, ["asga"]) == "new"
  os.makedirs(os.path.join(path, "results"))
  with open(os.path.join(path, "config.json"), "w") as f:
    json.dump({"format": run_folder.FORMAT}, f)
  assert runner.cell_state(path, ["asga"]) == "started"
  open(run_folder.results_path(path, "asga"), "w").close()
  assert runner.cell_state(path, ["asga"]) == "started"  # the table is written after the last method
  open(os.path.join(path, "table.md"), "w").close()
  assert runner.cell_state(path, ["asga"]) == "finished"
  assert runner.cell_state(path, ["asga", "unconstrained"]) == "started"


def test_dry_run_lists_the_cells_and_writes_nothing(tmp_path, capsys):
  spec = _spec(tmp_path, TWO_FACTORS)
  before = _snapshot(tmp_path)
  assert study.main([spec, "--out", str(tmp_path / "study"), "--dry-run"]) == 0
  out = capsys.readouterr().out
  assert "study 's': 5 cells x 2 methods x 3 seeds, one-at-a-time, seeds 0-2" in out
  assert "opt=adam [new]: opt = adam: actor_optimizer = \"adam\", actor_lr = 0.001" in out
  assert f"--out {tmp_path}/study/cells/start=wide --no-render --no-progress" in out
  assert _snapshot(tmp_path) == before


def test_an_existing_study_shows_its_cells_states(tmp_path, capsys):
  """A folder started from the same spec is accepted; a started cell is resumed."""
  spec_path = _spec(tmp_path, TWO_FACTORS)
  spec = load_spec(spec_path)
  out = str(tmp_path / "study")
  lock, _ = runner.start_study_folder(out, spec)
  lock.release()
  started = os.path.join(out, "cells", "opt=adam")
  _fake_run(spec, "opt=adam", started)
  assert study.main([spec_path, "--out", out, "--dry-run"]) == 0
  printed = capsys.readouterr().out
  assert "opt=adam [started]" in printed and f"--resume {started} --no-progress" in printed
  assert "base [new]" in printed


# (id, spec text or None for the two-factor spec, extra arguments, text the one error line must contain).
BAD_SPECS = [
    ("missing-spec", "MISSING", [], "no such spec file"),
    ("spec-is-a-folder", "FOLDER", [], "is a folder, not a spec file"),
    ("malformed-toml", "name = ", [], "malformed TOML"),
    ("binary-spec", "BINARY", [], "not a TOML file"),
    ("unknown-top-key", HEAD + "seed = 3\n", [], "unknown key 'seed'"),
    ("missing-seeds", HEAD.replace("seeds = 3", ""), [], "key 'seeds' is missing"),
    ("seeds-a-string", HEAD.replace("seeds = 3", 'seeds = "3"'), [], "'seeds' must be an integer, got a string"),
    ("seeds-a-bool", HEAD.replace("seeds = 3", "seeds = true"), [], "'seeds' must be an integer"),
    ("zero-seeds", HEAD.replace("seeds = 3", "seeds = 0") + "[cells.c]\n", [], "--seeds must be > 0"),
    ("unknown-method", HEAD.replace('"unconstrained"', '"nope"') + "[cells.c]\n", [], "unknown method 'nope'"),
    ("empty-methods", HEAD.replace('["asga", "unconstrained"]', "[]"), [], "'methods' must be a non-empty list"),
    ("unknown-preset", HEAD.replace('"vectorised"', '"foo"') + "[cells.c]\n", [], "unknown preset 'foo'"),
    ("unknown-design", HEAD + 'design = "latin"\n', [], "unknown design 'latin'"),
    ("proposed-not-a-method", HEAD + 'proposed = "csga-xavier"\n', [], "'proposed' 'csga-xavier' is not one of"),
    ("bad-study-name", HEAD.replace('name = "s"', 'name = "../x"'), [], "study name '../x' must be"),
    ("nothing-to-compare", HEAD, [], "no factors and no cells"),
    ("unknown-setting", HEAD + "[factors.f]\na = {}\nb = { actor_lrr = 0.1 }\n", [],
     "[factors.f] level 'b': unknown key 'actor_lrr'"),
    ("dashed-setting", HEAD + "[factors.f]\na = {}\nb = { actor-lr = 0.1 }\n", [], "write it 'actor_lr'"),
    ("study-owned-setting", HEAD + "[factors.f]\na = {}\nb = { seeds = 5 }\n", [], "'seeds' cannot be set here"),
    ("sweep-setting", HEAD + "[cells.c]\nsweep = true\n", [], "'sweep' cannot be set here"),
    ("wrong-type", HEAD + "[factors.f]\na = {}\nb = { reset_noise = \"0\" }\n", [],
     "'reset_noise' is \"0\", expected null or a number"),
    ("float-for-int", HEAD + "[factors.f]\na = {}\nb = { num_envs = 8.0 }\n", [], "expected null or an integer"),
    ("nested-value", HEAD + "[factors.f]\na = {}\nb = { reset_noise = { x = 1 } }\n", [],
     "must be a number, a string or a boolean, got a table"),
    ("invalid-value", HEAD + "[factors.f]\na = {}\nb = { actor_lr = -1.0 }\n", [],
     "[factors.f] level 'b': --actor-lr must be > 0"),
    ("level-the-agent-lacks", HEAD.replace('"vectorised"', '"paper"') + "[factors.f]\na = {}\nb = { num_envs = 16 }\n",
     [], "--num-envs does not apply to preset 'paper' (agent episodic-ppo)"),
    ("invalid-settings-table", HEAD + "[settings]\neval_episodes = 0\n[cells.c]\n", [],
     "[settings]: --eval-episodes must be > 0"),
    ("invalid-extra-cell", HEAD + "[cells.c]\nminibatch_size = 48\n", [], "[cells.c]: minibatch-size 48 does not divide"),
    ("no-base-level", HEAD + "[factors.f]\na = { reset_noise = 0.0 }\nb = { reset_noise = 0.1 }\n", [],
     "[factors.f] has 0 base levels"),
    ("two-base-levels", HEAD + "[factors.f]\na = {}\nb = {}\n", [], "[factors.f] has 2 base levels"),
    ("only-a-base-level", HEAD + "[factors.f]\na = {}\n", [], "has only its base level"),
    ("factor-not-a-table", HEAD + "[factors]\nf = 3\n", [], "[factors.f] must be a table of named levels"),
    ("bad-level-name", HEAD + "[factors.f]\na = {}\n\"b c\" = { reset_noise = 0.0 }\n", [], "level name 'b c'"),
    ("cell-named-base", HEAD + "[cells.base]\nreset_noise = 0.0\n", [], "'base' is the name of the design's base cell"),
    ("factorial-conflict", HEAD + 'design = "full-factorial"\n[factors.f]\na = {}\nb = { reset_noise = 0.0 }\n'
     "[factors.g]\na = {}\nb = { reset_noise = 0.1 }\n", [], "factors 'f' and 'g' both set 'reset_noise'"),
    ("factorial-invalid-combination", HEAD + 'design = "full-factorial"\n[factors.f]\na = {}\nb = { num_envs = 5 }\n'
     "[factors.g]\na = {}\nb = { minibatch_size = 64 }\n", [], "cell 'f=b+g=b': minibatch-size 64 does not divide"),
    ("unknown-env-model", HEAD + "[factors.f]\na = {}\nb = { env_model = \"foo\" }\n", [],
     "[factors.f] level 'b': --env-model 'foo' is not one of rolling, contact"),
    ("missing-mjcf", HEAD + "[cells.c]\nmjcf = \"/nonexistent/model.xml\"\n", [],
     "cell 'c': /nonexistent/model.xml: MJCF file not found"),
    ("out-of-memory", HEAD.replace("seeds = 3", "seeds = 20000").replace("episodes = 50", "episodes = 1000000")
     + "[settings]\nupdates_per_chunk = 10\n[cells.c]\n", ["--dry-run"],
     "GiB of memory"),
    ("no-spec-argument", "NOARGS", [], "the following arguments are required: SPEC"),
    ("unknown-flag", None, ["--bogus"], "Unrecognized options: --bogus"),
    ("typo", None, ["--sedes", "2"], "Unrecognized options: --sedes, 2 (did you mean --seeds?)"),
    ("empty-cells", None, ["--cells"], "--cells is empty"),
    ("unknown-executor", None, ["--executor", "k8s"], "--executor 'k8s' is not one of local, ray, slurm"),
    ("empty-out", None, ["--out", " "], "--out is empty"),
]


def _bad_case(tmp_path, text, extra):
  if text == "NOARGS":
    return list(extra)
  if text == "MISSING":
    return [str(tmp_path / "nope.toml"), *extra]
  if text == "FOLDER":
    return [str(tmp_path), *extra]
  if text == "BINARY":
    path = tmp_path / "spec.toml"
    path.write_bytes(b"\xff\xfe\x00name")
    return [str(path), *extra]
  return [_spec(tmp_path, TWO_FACTORS if text is None else text), *extra]


def _expect_refusal(capsys, tmp_path, argv, message, monkeypatch):
  monkeypatch.setattr(runner.CellLoop, "run", lambda self: pytest.fail("a bad input reached the cell loop"))
  before = _snapshot(tmp_path)
  assert study.main(argv) == 2
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and err.startswith("nnrl.study: error: "), err
  assert message in err, err
  assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("case", BAD_SPECS, ids=[c[0] for c in BAD_SPECS])
def test_bad_spec(case, tmp_path, capsys, monkeypatch):
  _, text, extra, message = case
  monkeypatch.chdir(tmp_path)
  argv = _bad_case(tmp_path, text, extra)
  _expect_refusal(capsys, tmp_path, argv, message, monkeypatch)
  assert not os.path.exists(tmp_path / "runs")


def _nnrl_study_folder(tmp_path, spec_path):
  out = str(tmp_path / "study")
  lock, _ = runner.start_study_folder(out, load_spec(spec_path))
  lock.release()
  return out


def _foreign_folder(tmp_path, spec_path):
  out = tmp_path / "study"
  out.mkdir()
  (out / "thesis.tex").write_text("draft")
  return str(out)


def _foreign_marker(tmp_path, spec_path):
  out = tmp_path / "study"
  out.mkdir()
  (out / "study.json").write_text(json.dumps({"name": "app"}))
  return str(out)


def _unreadable_marker(tmp_path, spec_path):
  out = tmp_path / "study"
  out.mkdir()
  (out / "study.json").write_text("{not json")
  return str(out)


def _changed_spec(tmp_path, spec_path):
  out = _nnrl_study_folder(tmp_path, spec_path)
  _fake_run(load_spec(spec_path), "base", os.path.join(out, "cells", "base"))
  with open(spec_path, "w") as f:
    f.write(textwrap.dedent(TWO_FACTORS).replace("seeds = 3", "seeds = 4"))
  return out


def _foreign_file_in_study(tmp_path, spec_path):
  out = _nnrl_study_folder(tmp_path, spec_path)
  with open(os.path.join(out, "notes.txt"), "w") as f:
    f.write("mine")
  return out


def _unknown_cell_folder(tmp_path, spec_path):
  out = _nnrl_study_folder(tmp_path, spec_path)
  os.makedirs(os.path.join(out, "cells", "other"))
  return out


def _foreign_cell_folder(tmp_path, spec_path):
  out = _nnrl_study_folder(tmp_path, spec_path)
  os.makedirs(os.path.join(out, "cells", "base"))
  with open(os.path.join(out, "cells", "base", "data.csv"), "w") as f:
    f.write("1,2")
  return out


def _cell_of_other_settings(tmp_path, spec_path):
  out = _nnrl_study_folder(tmp_path, spec_path)
  _fake_run(load_spec(spec_path), "start=rest", os.path.join(out, "cells", "start=rest"), reset_noise=0.3)
  return out


def _out_is_a_file(tmp_path, spec_path):
  path = tmp_path / "study"
  path.write_text("a file")
  return str(path)


def _out_under_a_file(tmp_path, spec_path):
  (tmp_path / "a_file").write_text("a file")
  return str(tmp_path / "a_file" / "study")


BAD_FOLDERS = [
    ("foreign-folder", _foreign_folder, "is a non-empty folder that is not an nnrl study"),
    ("foreign-marker", _foreign_marker, "its study.json was not written by nnrl"),
    ("unreadable-marker", _unreadable_marker, "its study.json cannot be read"),
    ("changed-spec", _changed_spec, "'cells/base' holds a run whose seeds is 3, but the cell's is 4"),
    ("foreign-file-in-study", _foreign_file_in_study, "holds 'notes.txt', which nnrl.study does not write"),
    ("unknown-cell-folder", _unknown_cell_folder, "holds 'cells/other', which is not a cell of this spec"),
    ("foreign-cell-folder", _foreign_cell_folder, "'cells/base' is not an nnrl run (it has no config.json)"),
    ("cell-of-other-settings", _cell_of_other_settings,
     "'cells/start=rest' holds a run whose reset_noise is 0.3, but the cell's is 0.0"),
    ("out-is-a-file", _out_is_a_file, "exists and is not a folder"),
]


@pytest.mark.parametrize("case", BAD_FOLDERS, ids=[c[0] for c in BAD_FOLDERS])
@pytest.mark.parametrize("dry_run", [False, True], ids=["run", "dry-run"])
def test_bad_study_folder(case, dry_run, tmp_path, capsys, monkeypatch):
  _, make, message = case
  spec_path = _spec(tmp_path, TWO_FACTORS)
  out = make(tmp_path, spec_path)
  _expect_refusal(capsys, tmp_path, [spec_path, "--out", out, *(["--dry-run"] if dry_run else [])], message,
                  monkeypatch)


def test_out_under_a_file_is_refused(tmp_path, capsys, monkeypatch):
  spec_path = _spec(tmp_path, TWO_FACTORS)
  _expect_refusal(capsys, tmp_path, [spec_path, "--out", _out_under_a_file(tmp_path, spec_path)], "cannot be created",
                  monkeypatch)


def test_a_study_folder_in_use_is_refused(tmp_path, capsys, monkeypatch):
  spec_path = _spec(tmp_path, TWO_FACTORS)
  out = _nnrl_study_folder(tmp_path, spec_path)
  lock = run_folder.RunLock(out)
  child = subprocess.Popen([sys.executable, "-c", f"import fcntl, os, sys, time\nfd = os.open({lock.path!r}, os.O_RDWR)\n"
                            "fcntl.flock(fd, fcntl.LOCK_EX)\nos.write(fd, b'123 nnrl.study')\nprint('ok', flush=True)\n"
                            "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
  try:
    assert child.stdout.readline() == "ok\n"
    monkeypatch.setattr(runner.CellLoop, "run", lambda self: pytest.fail("a folder in use reached the cell loop"))
    assert study.main([spec_path, "--out", out]) == 75
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is in use by process" in err
  finally:
    child.kill()
    child.wait()


def test_the_real_command_line_refuses_in_one_line(tmp_path):
  """Through python -m nnrl.study: exit code 2, one line, nothing written."""
  spec_path = _spec(tmp_path, HEAD + "[factors.f]\na = {}\nb = { num_envs = 0 }\n")
  before = _snapshot(tmp_path)
  done = subprocess.run([sys.executable, "-m", "nnrl.study", spec_path], cwd=tmp_path, capture_output=True, text=True,
                        timeout=120)
  assert done.returncode == 2, done.stderr
  assert done.stderr.count("\n") == 1 and "level 'b': --num-envs must be > 0" in done.stderr
  assert _snapshot(tmp_path) == before
  shown = subprocess.run([sys.executable, "-m", "nnrl.study", "--help"], capture_output=True, text=True, timeout=120)
  assert shown.returncode == 0 and "--dry-run" in shown.stdout


def test_the_shipped_readings_study_is_valid():
  path = os.path.join(os.path.dirname(__file__), os.pardir, "studies", "readings.toml")
  spec = load_spec(path)
  cells = check_cells(spec, "runs/studies/readings")
  assert (spec.preset, spec.methods, spec.seeds, spec.episodes, spec.design) == (
      "paper", ("asga", "csga-kaiming", "csga-xavier", "unconstrained"), 32, 10_000, "one-at-a-time")
  assert [c.name for c in cells] == [
      "base", "advantage=mc", "minibatch=episode", "actor_optimizer=deepbots", "critic_optimizer=deepbots",
      "start_state=rest", "actor_bias=zero", "observations=symmetric", "gradient_clipping=none", "deepbots-code",
      "authors-guess"]
  # The Deepbots cell is the deepbots preset, written out on the paper preset.
  deepbots = next(c for c in cells if c.name == "deepbots-code")
  cell = make_plan(train_config(spec, deepbots.settings, "x", "test"))
  preset = make_plan(TrainConfig(preset="deepbots", methods=spec.methods, seeds=spec.seeds, episodes=spec.episodes,
                                 out="x"))
  assert cell.agent_config == preset.agent_config
  assert (cell.actor_lrs, cell.critic_lr, cell.exponential_rate, cell.env) == (
      preset.actor_lrs, preset.critic_lr, preset.exponential_rate, preset.env)


def test_a_failed_write_is_one_line_and_exit_74(tmp_path):
  """A file-size limit of 0 (Python ignores SIGXFSZ: the write fails with EFBIG) stops the study at its first write."""
  spec_path = _spec(tmp_path, TWO_FACTORS)
  done = subprocess.run(["bash", "-c", 'ulimit -f 0 && exec "$0" -m nnrl.study "$1" --out "$2"', sys.executable,
                         spec_path, str(tmp_path / "study")], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                        env={k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"})
  assert done.returncode == 74, done.stderr
  assert done.stderr.count("\n") == 1 and done.stderr.startswith("nnrl.study: error: cannot write "), done.stderr
  assert ".lock: File too large" in done.stderr
  assert not os.path.exists(tmp_path / "study" / "study.json")
  assert not os.path.exists(tmp_path / "study" / "cells")


def test_a_grown_spec_keeps_the_cells_it_shares(tmp_path, capsys, monkeypatch):
  # A new level and a new cell: the old cells are kept (one finished, one started), the new
  # ones are new; a level taken away leaves a cell folder that is no longer the spec's: refused.
  spec_path = _spec(tmp_path, TWO_FACTORS)
  out = _nnrl_study_folder(tmp_path, spec_path)
  spec = load_spec(spec_path)
  _fake_run(spec, "base", os.path.join(out, "cells", "base"))
  _fake_run(spec, "start=rest", os.path.join(out, "cells", "start=rest"))
  os.makedirs(os.path.join(out, "cells", "base", "results"))
  for method in spec.methods:
    run_folder.write_json_atomic(run_folder.results_path(os.path.join(out, "cells", "base"), method), {})
  open(os.path.join(out, "cells", "base", "table.md"), "w").close()
  grown = TWO_FACTORS.replace('wide = { reset_noise = 0.1 }', 'wide = { reset_noise = 0.1 }\nwider = { reset_noise = 0.2 }')
  grown += '\n[cells.late]\nreset_noise = 0.02\n'
  with open(spec_path, "w") as f:
    f.write(textwrap.dedent(grown))
  monkeypatch.chdir(tmp_path)
  assert study.main([spec_path, "--out", out, "--dry-run"]) == 0
  listed = dict(line.split(": ", 1)[0].split(" ") for line in capsys.readouterr().out.splitlines()[1::2])
  assert listed["base"] == "[finished]" and listed["start=rest"] == "[started]"
  assert listed["start=wider"] == "[new]" and listed["late"] == "[new]"
  lock, _ = runner.start_study_folder(out, load_spec(spec_path))
  lock.release()
  assert json.load(open(os.path.join(out, "study.json")))["spec"] == load_spec(spec_path).normalised()
  assert "cells that still fit are kept" in capsys.readouterr().err
  with open(spec_path, "w") as f:  # 'rest' taken away: its cell folder is not the spec's any more
    f.write(textwrap.dedent(grown.replace("rest = { reset_noise = 0.0 }\n", "")))
  _expect_refusal(capsys, tmp_path, [spec_path, "--out", out], "holds 'cells/start=rest', which is not a cell of this spec",
                  monkeypatch)


def test_cells_picks_the_cells_to_run_and_seeds_overrides_the_spec(tmp_path, capsys, monkeypatch):
  spec_path = _spec(tmp_path, TWO_FACTORS)
  monkeypatch.chdir(tmp_path)
  out = str(tmp_path / "study")
  assert study.main([spec_path, "--out", out, "--dry-run", "--cells", "base", "mix", "--seeds", "2"]) == 0
  printed = capsys.readouterr().out
  assert printed.startswith("study 's': 2 cells x 2 methods x 2 seeds")
  assert [line.split(" ")[0] for line in printed.splitlines()[1::2]] == ["base", "mix"]
  assert "--seeds 2 " in printed
  _expect_refusal(capsys, tmp_path, [spec_path, "--out", out, "--cells", "nope"],
                  "--cells: 'nope' is not a cell of", monkeypatch)
  _expect_refusal(capsys, tmp_path, [spec_path, "--out", out, "--seeds", "0"], "--seeds must be > 0", monkeypatch)


def test_a_study_varies_a_setting_added_since_as_any_other(tmp_path):
  # --entropy-coef (issue 29: declared once, in nnrl/settings/config.py) is a spec's level at once.
  spec = load_spec(_spec(tmp_path, HEAD + "[factors.entropy]\nnone = {}\nsome = { entropy_coef = 0.01 }\n"))
  cells = {cell.name: cell for cell in design_cells(spec)}
  plan = make_plan(train_config(spec, cells["entropy=some"].settings, "x", "test"))
  assert plan.agent_config.entropy_coef == 0.01
  assert "--entropy-coef=0.01" in train_command(spec, cells["entropy=some"], "x", resume=False)
