"""The five command lines' one style (``nnrl.command_line``), as users run them (subprocesses):

* every ``--help`` renders, with its groups and the names the commands share (``RUN_DIR``,
  ``--methods``, ``--out``, ``--seeds``), choices listed and no ``(default: None)``;
* a typo is one line with exit code 2 naming the flag meant;
* tyro's error boxes, Unicode or ASCII, wrapped or not, become one line.
"""

import dataclasses
import os
from typing import Literal

import pytest

from cli_helpers import run_command
from nnrl import command_line

# (module, what its help must show)
HELPS = [
    ("nnrl.train", ["PPO options", "DQN options", "devices and processes options", "outputs options",
                    "--preset {paper,deepbots,vectorised,tuned,dqn}", "--env-model {rolling,contact}",
                    "--actor-optimizer {sgd,adam}", "--observation-range {unit,symmetric}", "--methods [{asga,",
                    "--seeds INT", "--out STR", "(optional)"]),
    ("nnrl.explain", ["RUN_DIR", "--methods METHOD", "--out STR", "(default: RUN_DIR/explain)"]),
    ("nnrl.render", ["RUN_DIR", "--methods METHOD", "--out STR", "(default: RUN_DIR/videos)", "--format {gif,mp4}",
                     "--reference {0,baseline}"]),
    ("nnrl.study", ["SPEC", "where the cells run options", "--executor {local,ray,slurm}", "--seeds N", "--out STR",
                    "--cluster {slurm,local}"]),
    ("nnrl.diagnose", ["RUN_DIR [RUN_DIR ...]", "--methods METHOD", "--threshold FLOAT"]),
]
# (module, arguments with a misspelt flag, the flag meant); the run folder need not exist: the
# command line is refused before it is read.
TYPOS = [
    ("nnrl.train", ["--sedes", "3"], "--seeds"),
    ("nnrl.train", ["--no-explian"], "--explain or --no-explain"),
    ("nnrl.explain", ["runs/x", "--metods", "asga"], "--methods"),
    ("nnrl.render", ["runs/x", "--fromat", "mp4"], "--format"),
    ("nnrl.study", ["spec.toml", "--sedes", "2"], "--seeds"),
    ("nnrl.diagnose", ["runs/x", "--treshold", "0.9"], "--threshold"),
]


@pytest.mark.parametrize("module, shown", HELPS, ids=[h[0] for h in HELPS])
def test_every_help_renders_its_groups_choices_and_defaults_once(module, shown, tmp_path):
  result = run_command(["--help"], cwd=str(tmp_path), module=module, timeout=120, env=dict(os.environ, COLUMNS="200"))
  assert result.returncode == 0 and result.stderr == "", result.stderr[-2000:]
  assert result.stdout.startswith(f"usage: python -m {module} ")
  for text in shown:
    assert text in result.stdout, text
  assert "(default: None)" not in result.stdout and "{None}" not in result.stdout
  assert "--methods [STR" not in result.stdout and "--methods STR" not in result.stdout
  assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("module, args, meant", TYPOS, ids=[f"{t[0]}-{t[2]}" for t in TYPOS])
def test_a_typo_is_one_line_naming_the_flag_meant_exit_2(module, args, meant, tmp_path):
  result = run_command(args, cwd=str(tmp_path), module=module, timeout=120)
  lines = result.stderr.strip().splitlines()
  assert result.returncode == 2 and len(lines) == 1, result.stderr[-2000:]
  assert lines[0].startswith(f"{module}: error: Unrecognized options: ")
  assert f"(did you mean {meant}" in lines[0] and lines[0].endswith(f"(see python -m {module} --help)"), lines[0]
  assert list(tmp_path.iterdir()) == []


UNICODE_CHOICE = """\
╭─ Invalid choice ─────────────────────────────────────────────────────────────╮
│ invalid choice 'foo' for argument '--preset'. Expected one of ('paper',      │
│ 'dqn').                                                                      │
│ ──────────────────────────────────────────────────────────────────────────── │
│ For full helptext, run p --help                                              │
╰──────────────────────────────────────────────────────────────────────────────╯
"""
ASCII_TYPO = """\
+- Unrecognized options -----------+
| Unrecognized options: --sedes, 3 |
| -------------------------------- |
| Perhaps you meant:               |
|     --seeds INT                  |
|         (default: 5)             |
|     --first-seed INT             |
|         (default: 0)             |
| -------------------------------- |
| For full helptext, run p --help  |
+----------------------------------+
"""
MISSING = """\
╭─ Required options ────────────────╮
│ Missing from p:                   │
│     RUN_DIR                       │
│         the run folder (required) │
│ ───────────────────────────────── │
│ For full helptext, run:           │
│     p --help                      │
╰───────────────────────────────────╯
"""
# Where tyro sees no terminal (pytest's capture, say) it draws no frame.
UNFRAMED = (" Value error                                                                    \n"
            " ------------------------------------------------------------------------------ \n"
            "  Error parsing --height: invalid literal for int() with base 10: 'tall'        \n"
            "  ------------------------------------------------------------------------------\n"
            "  Argument helptext:                                                            \n"
            "      --height INT                                                              \n"
            "      (default: 3)                                                              \n"
            "  ------------------------------------------------------------------------------\n"
            "  For full helptext, see                                                        \n"
            "  p --help                                                                      \n")
UNFRAMED_TYPO = (" Unrecognized options \n -------------------- \n  Unrecognized options: --sedes, 3\n  ---------\n"
                 "  Perhaps you meant:\n      --seeds INT\n          (default: 5)\n  ---------\n  For full helptext\n")
BAD_NUMBER = """\
╭─ Value error ──────────────────────────────────────────────────────╮
│ Error parsing --seeds: invalid literal for int() with base 10: 'x' │
│ ────────────────────────────────────────────────────────────────── │
│ Argument helptext:                                                 │
│     --seeds INT                                                    │
│     (default: 5)                                                   │
╰────────────────────────────────────────────────────────────────────╯
"""


@pytest.mark.parametrize("box, line", [
    (UNICODE_CHOICE, "--preset 'foo' is not one of paper, dqn"),
    (ASCII_TYPO, "Unrecognized options: --sedes, 3 (did you mean --seeds or --first-seed?)"),
    (MISSING, "the following arguments are required: RUN_DIR"),
    (BAD_NUMBER, "Error parsing --seeds: must be a whole number, got 'x'"),
    (UNFRAMED, "Error parsing --height: must be a whole number, got 'tall'"),
    (UNFRAMED_TYPO, "Unrecognized options: --sedes, 3 (did you mean --seeds?)"),
    ("something tyro has not said before\n", "something tyro has not said before"),
    ("", "malformed command line"),
], ids=["wrapped-choice", "ascii-typo", "missing", "bad-number", "unframed", "unframed-typo", "not-a-box", "empty"])
def test_a_box_becomes_one_line(box, line):
  assert command_line.one_line(box) == line


@dataclasses.dataclass(frozen=True)
class _Choices:
  optimizer: Literal["sgd", "adam"] | None = None
  preset: Literal["paper", "dqn"] = "paper"


@pytest.mark.parametrize("args, line", [
    (["--optimizer", "foo"], "--optimizer 'foo' is not one of sgd, adam (see p --help)"),  # in order, without None
    (["--optimizer", "None"], "Error parsing --optimizer: ['None'] does not match choices ('sgd', 'adam')"),
    (["--preset", "foo"], "--preset 'foo' is not one of paper, dqn (see p --help)"),
])
def test_a_bad_choice_names_the_choices_as_declared(args, line):
  with pytest.raises(command_line.UsageError) as error:
    command_line.parse(_Choices, args, "p", "")
  assert str(error.value).startswith(line.removesuffix(" (see p --help)")) and str(error.value).endswith("(see p --help)")
