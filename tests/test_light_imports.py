"""Bad input is refused without loading JAX, optax, flax, MuJoCo or Brax (issue 29).

Each command runs as a user runs it, ``python -m nnrl.<command> ...`` in a fresh subprocess
(through ``runpy``, which is what ``-m`` does), and what it imported is read from
``sys.modules`` as the process exits: the test checks what was loaded, not how long it took.
"""

import os
import subprocess
import sys

import pytest

HEAVY = ("jax", "jaxlib", "optax", "flax", "mujoco", "brax")
# Runs ``python -m <argv[1]> <argv[2:]>``, then prints the top-level packages it imported, last.
PROBE = """
import runpy, sys
try:
  runpy.run_module(sys.argv.pop(1), run_name="__main__", alter_sys=True)
finally:
  print("IMPORTED " + " ".join(sorted({name.split(".")[0] for name in sys.modules})), file=sys.stderr)
"""
# (module, a bad command line, what the one line of refusal says). No run folder or spec exists:
# each is refused before one is read, or because none is there.
REFUSALS = [
    ("nnrl.train", ["--methods", "bogus"], "--methods 'bogus' is not one of asga, csga-kaiming"),
    ("nnrl.train", ["--preset", "bogus"], "--preset 'bogus' is not one of paper, deepbots"),
    ("nnrl.train", ["--sedes", "3"], "(did you mean --seeds?)"),
    ("nnrl.train", ["--seeds", "0"], "--seeds must be > 0, got 0"),
    ("nnrl.train", ["--minibatch-size", "500"], "minibatch-size 500 is larger than an episode can be"),  # validate()
    ("nnrl.train", ["--preset", "dqn", "--methods", "asga"], "method 'asga' trains a PPO agent"),
    ("nnrl.train", ["--pkt-layer", "output"], "--pkt-layer 'output' is not one of hidden_0, hidden_1"),
    ("nnrl.train", ["--resume", "missing"], "'missing' is not an nnrl run folder"),
    ("nnrl.train", ["--teacher", "missing", "--distill-kl", "1"], "--teacher 'missing': 'missing' is not an nnrl run"),
    ("nnrl.train", ["--out", f"{sys.executable}/run"], "run' cannot be created: Not a directory"),  # under a file
    ("nnrl.train", ["--out", "x" * 300], "cannot be created: File name too long"),
    ("nnrl.explain", ["runs/x", "--baseline", "2"], "argument --baseline: must be in [0, 1]"),
    ("nnrl.render", ["runs/x", "--format", "avi"], "--format 'avi' is not one of gif, mp4"),
    ("nnrl.study", ["spec.toml", "--executor", "bogus"], "--executor 'bogus' is not one of local, ray, slurm"),
    ("nnrl.study", ["missing.toml"], "missing.toml: no such spec file"),
    ("nnrl.diagnose", ["runs/x", "--threshold", "0.3"], "argument --threshold: must be in (0.5, 1]"),
]
COMMANDS = ["nnrl.train", "nnrl.explain", "nnrl.render", "nnrl.study", "nnrl.diagnose"]


def _run(code: str, args: list[str], cwd) -> tuple[subprocess.CompletedProcess, set[str]]:
  """``python -c code args`` in ``cwd``: its result, and the packages it had imported when it said "IMPORTED"."""
  result = subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, COLUMNS="200"))
  said = [line for line in result.stderr.splitlines() if line.startswith("IMPORTED ")]
  assert said, result.stderr[-2000:]
  return result, set(said[-1].split()[1:])


@pytest.mark.parametrize("module, args, said", REFUSALS, ids=[f"{m}-{' '.join(a)}" for m, a, _ in REFUSALS])
def test_bad_input_is_refused_without_loading_jax(module, args, said, tmp_path):
  result, imported = _run(PROBE, [module, *args], tmp_path)
  lines = result.stderr.splitlines()[:-1]
  assert result.returncode == 2 and len(lines) == 1 and said in lines[0], result.stderr[-2000:]
  assert lines[0].startswith(f"{module}: error: ")
  assert imported.isdisjoint(HEAVY), sorted(imported & set(HEAVY))
  assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("module", COMMANDS)
def test_help_loads_no_jax(module, tmp_path):
  result, imported = _run(PROBE, [module, "--help"], tmp_path)
  assert result.returncode == 0 and result.stdout.startswith(f"usage: python -m {module} "), result.stderr[-2000:]
  assert imported.isdisjoint(HEAVY), sorted(imported & set(HEAVY))


def test_import_nnrl_is_light_and_its_names_still_resolve(tmp_path):
  code = ("import sys, nnrl\n"
          "from nnrl import METHODS, PRESETS\n"
          "from nnrl.agents import CONFIGS, EpisodicPPOConfig, agent_name\n"
          "assert agent_name(PRESETS['paper'].config) == 'episodic-ppo' and METHODS['asga'].family == 'ppo'\n"
          "print('IMPORTED ' + ' '.join(sorted({n.split('.')[0] for n in sys.modules})), file=sys.stderr)\n"
          "from nnrl import asga\n"
          "assert nnrl.asga is asga and METHODS['asga'].projection is asga and METHODS['dqn'].projection is None\n"
          "nnrl.asga(); nnrl.non_negative(nnrl.csga()); nnrl.exponential(10.0)\n"
          "import nnrl.agents\n"
          "assert nnrl.agents.AGENTS['dqn'][0] is nnrl.agents.DQNConfig\n")
  result, imported = _run(code, [], tmp_path)
  assert result.returncode == 0, result.stderr[-2000:]
  assert imported.isdisjoint(HEAVY), sorted(imported & set(HEAVY))
