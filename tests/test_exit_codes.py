"""nnrl.runs.exit_codes: every command line's exit codes are declared there and nowhere else."""

import ast
import pathlib
import signal

from nnrl.runs import exit_codes

NNRL = pathlib.Path(__file__).resolve().parent.parent / "nnrl"


def test_a_signal_exits_as_the_shell_reports_it():
  assert exit_codes.interrupted_by(signal.SIGINT) == 130
  assert exit_codes.interrupted_by(signal.SIGTERM) == 143
  assert exit_codes.interrupted_by(None) == 130  # no signal recorded: as Ctrl-C
  assert exit_codes.interrupted_by(None, otherwise=1) == 1
  assert exit_codes.interrupted_by(signal.SIGHUP, otherwise=1) == 1  # not a signal a run stops on
  assert (exit_codes.EXIT_FAILED, exit_codes.EXIT_USAGE, exit_codes.EXIT_IO, exit_codes.EXIT_BUSY) == (1, 2, 74, 75)


def test_no_other_module_declares_an_exit_code():
  declared = []
  for path in NNRL.rglob("*.py"):
    if path == NNRL / "runs" / "exit_codes.py":
      continue
    for node in ast.walk(ast.parse(path.read_text())):
      if isinstance(node, (ast.Assign, ast.AnnAssign)):
        targets = node.targets if isinstance(node, ast.Assign) else [node.target]
        names = [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]
        declared += [f"{path.relative_to(NNRL.parent)}: {n}" for n in names if n.startswith("EXIT_")]
  assert not declared, declared
