"""The console scripts (``nnrl-train``, ...) that ``pip install`` puts beside ``python -m nnrl.<command>``."""

import importlib.metadata
import os
import subprocess
import sys

import pytest

COMMANDS = ("train", "explain", "render", "study", "diagnose")


def test_the_installed_package_declares_a_script_per_command():
  scripts = {e.name: e.value for e in importlib.metadata.entry_points(group="console_scripts")
             if e.value.startswith("nnrl.")}
  assert scripts == {f"nnrl-{c}": f"nnrl.{c}:main" for c in COMMANDS}


@pytest.mark.parametrize("command", COMMANDS)
def test_each_script_runs_and_refuses_bad_input_as_its_module_does(command):
  script = os.path.join(os.path.dirname(sys.executable), f"nnrl-{command}")
  assert os.path.exists(script), f"{script} is missing: pip install the package"
  shown = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=120)
  assert shown.returncode == 0 and "usage" in shown.stdout.lower(), shown.stderr[-500:]
  refused = subprocess.run([script, "--no-such-flag"], capture_output=True, text=True, timeout=120)
  assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1, refused.stderr[-500:]
