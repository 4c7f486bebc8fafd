"""A short run of every preset writes what it wrote when tests/golden/restructure.json was recorded.

Every case runs ``python -m nnrl.train`` in a subprocess, as a user does (tests/golden/
restructure.py has the commands and how the record is made). Two checks:

* always, on any machine: its numbers (every parameter, every episode's return, length and
  chosen-action probability, every evaluation return) equal the recorded ones to
  ``restructure.RTOL`` (relative) / ``ATOL``;
* where this machine's fingerprint (CPU, vector extensions, jaxlib, nnrl's XLA flags) has
  recorded digests: every file it writes, bit for bit. Elsewhere the test says so in a
  warning naming the fingerprint, and ``python tests/golden/restructure.py --add-machine``
  records this machine's digests once its numbers hold.

The ``paper`` case is in the default suite (about a minute); the other presets are slow-marked.
"""

import json
import warnings

import pytest
import restructure  # tests/golden, which tests/conftest.py puts on sys.path

with open(restructure.GOLDEN) as _f:
  GOLDEN = json.load(_f)


@pytest.mark.parametrize("preset", [
    "paper",
    pytest.param("vectorised", marks=pytest.mark.slow),
    pytest.param("tuned", marks=pytest.mark.slow),
    pytest.param("dqn", marks=pytest.mark.slow),
])
def test_a_short_run_writes_what_it_wrote_before(preset, tmp_path, request):
  recorded = GOLDEN[preset]
  assert recorded["command"][3:] == [*restructure.COMMON, *restructure.CASES[preset]]
  if preset == "paper":  # run once per session, its digests taken at once (tests/conftest.py)
    _, digests, values = request.getfixturevalue("golden_paper_run")
  else:
    digests, values = restructure.run_case(preset, str(tmp_path / preset))
  problems = restructure.compare_values(recorded["values"], values)
  assert not problems, f"{preset}: the numbers differ from the recorded ones: {problems}"
  machine = restructure.fingerprint()
  key = restructure.fingerprint_key(machine)
  if key not in recorded["digests"]:
    warnings.warn(f"{preset}: numbers checked to rtol {restructure.RTOL}; no digests recorded for this machine "
                  f"({key}: {machine}), so files were not compared bit for bit "
                  f"(recorded: {', '.join(recorded['digests'])})")
    return
  expected = recorded["digests"][key]
  changed = sorted(k for k in set(digests) | set(expected) if digests.get(k) != expected.get(k))
  assert not changed, f"{preset}: these outputs differ from the ones recorded on this machine ({key}): {changed}"


def test_the_value_check_can_fail():
  # The tolerance check is what other machines rely on: a change beyond it must be caught.
  recorded = GOLDEN["paper"]["values"]
  method = next(iter(recorded))
  moved = {m: dict(v) for m, v in recorded.items()}
  moved[method]["params"] = [p + 2 * (restructure.ATOL + restructure.RTOL * abs(p)) for p in moved[method]["params"]]
  assert restructure.compare_values(recorded, recorded) == []
  n = len(moved[method]["params"])
  problems = restructure.compare_values(recorded, moved)
  assert len(problems) == 1 and problems[0].startswith(f"{method} params: {n} of {n} differ"), problems
