"""Bit for bit: a short run of every preset writes exactly what it wrote before the restructure.

The commands and the digests are in ``tests/golden/restructure.json`` (recorded with the code
before issue 19 moved it, by ``tests/golden/restructure.py --write``). Every case runs
``python -m nnrl.train`` in a subprocess, as a user does, and compares the sha256 of each
file it writes (parameters, metrics, table, results without timings, explain.json and its
figures, Figure 1, videos, checkpoints, config.json) with the recorded one.

The digests are of this machine's XLA:CPU build: bitwise results can differ on another CPU
or another jaxlib. If only that changed, regenerate the file there from a known-good commit:
``python tests/golden/restructure.py --write``; ``python tests/golden/restructure.py``
compares without writing. The ``paper`` case is in the default suite (about a minute); the
other presets are slow-marked.
"""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "golden"))
import restructure  # noqa: E402

with open(restructure.GOLDEN) as _f:
  GOLDEN = json.load(_f)


@pytest.mark.parametrize("preset", [
    "paper",
    pytest.param("vectorised", marks=pytest.mark.slow),
    pytest.param("tuned", marks=pytest.mark.slow),
    pytest.param("dqn", marks=pytest.mark.slow),
])
def test_a_short_run_writes_what_it_wrote_before(preset, tmp_path):
  recorded = GOLDEN[preset]
  assert recorded["command"][3:] == [*restructure.COMMON, *restructure.CASES[preset]]
  digests = restructure.run_case(preset, str(tmp_path / preset))
  changed = sorted(k for k in set(digests) | set(recorded["digests"]) if digests.get(k) != recorded["digests"].get(k))
  assert not changed, f"{preset}: these outputs differ from the recorded ones: {changed}"
