"""Short runs of each preset, recorded: what a change of nnrl must keep (issues 19 and 25).

Each case is the command a user types (``python -m nnrl.train ...``, in a subprocess), kept
tiny. Two records of what it writes, in ``tests/golden/restructure.json``:

* its numbers (:func:`values_of_run`): every trained parameter, every training episode's
  return, length and chosen-action probability, every evaluation return. They hold on any
  x86 machine to :data:`RTOL` (``tests/test_golden.py`` always checks them);
* the sha256 of every file (:func:`digest_run`): the parameters, the metrics CSVs, the table,
  the results (without the wall-clock timings), explain.json and its figures, Figure 1, the
  videos, the checkpoints. Bitwise results belong to one XLA:CPU build on one CPU, so the
  digests are kept per machine fingerprint (:func:`fingerprint`: the CPU, its vector
  extensions, jaxlib, the XLA flags nnrl runs with) and checked exactly where it matches.

After a change that is meant to change the numbers (say why in the commit), rewrite both
from the new code; that drops the digests of other machines, which no longer hold:

    python tests/golden/restructure.py --write          # all presets, a few minutes
    python tests/golden/restructure.py --add-machine    # this machine's digests too, if its
                                                        # numbers match the recorded ones
    python tests/golden/restructure.py                  # compares, writes nothing
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import tempfile

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
GOLDEN = os.path.join(HERE, "restructure.json")

COMMON = ("--seeds", "2", "--eval-episodes", "3", "--cpu-devices", "1", "--no-progress")
CASES: dict[str, tuple[str, ...]] = {
    "paper": ("--preset", "paper", "--methods", "asga", "csga-kaiming", "--episodes", "6",
              "--updates-per-chunk", "3"),
    "vectorised": ("--preset", "vectorised", "--methods", "asga", "csga-xavier", "--episodes", "6",
                   "--num-envs", "4", "--rollout-length", "16", "--updates-per-chunk", "2"),
    "tuned": ("--preset", "tuned", "--methods", "asga", "unconstrained", "--episodes", "6", "--num-envs", "4",
              "--rollout-length", "16", "--minibatch-size", "16", "--updates-per-chunk", "2"),
    "dqn": ("--preset", "dqn", "--methods", "dqn-asga", "dqn", "--episodes", "6", "--num-envs", "2",
            "--buffer-size", "256", "--learning-starts", "32", "--minibatch-size", "16",
            "--updates-per-chunk", "20", "--epsilon-decay-steps", "100"),
}
# Wall-clock fields of results/<method>.json: the only outputs that differ between two runs.
TIMINGS = ("compile_s", "train_s", "steps_per_s")
# How far another machine's numbers may be from the recorded ones: relative, and absolute for
# values near 0. Measured on the AMD EPYC of the record: the paper case compiled for SSE4.2
# instead of AVX (other vector code, so other last bits) holds, its largest relative difference
# 1.6e-05 on a value within ATOL of 0; a 6-episode run is too short for an episode's length to move.
RTOL, ATOL = 1e-5, 1e-6
# The /proc/cpuinfo flags that change XLA:CPU's code for the host.
VECTOR_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")


def fingerprint() -> dict[str, str]:
  """What decides bitwise results here: the CPU, its vector extensions, jaxlib, nnrl's XLA flags."""
  sys.path.insert(0, os.path.dirname(os.path.dirname(HERE)))
  from nnrl.training import devices  # pylint: disable=g-import-not-at-top
  cpu, flags = platform.processor() or "unknown", set()
  try:
    with open("/proc/cpuinfo") as f:
      for line in f:
        key, _, value = line.partition(":")
        if key.strip() == "model name":
          cpu = value.strip()
        elif key.strip() == "flags":
          flags = set(value.split())
  except OSError:
    pass
  return {"cpu": cpu, "machine": platform.machine(), "vector_extensions": " ".join(f for f in VECTOR_FLAGS if f in flags),
          "jaxlib": importlib.metadata.version("jaxlib"),
          "xla_flags": devices.capped_xla_flags(os.environ.get("XLA_FLAGS", ""))}


def fingerprint_key(print_: dict[str, str]) -> str:
  return _sha(json.dumps(print_, sort_keys=True).encode())[:12]


def values_of_run(run_dir: str) -> dict[str, dict[str, list[float]]]:
  """{method: {"params", "episodes", "evaluation": flat lists of floats}} of a finished run."""
  sys.path.insert(0, os.path.dirname(os.path.dirname(HERE)))
  import jax  # pylint: disable=g-import-not-at-top
  from nnrl.runs import run_folder  # pylint: disable=g-import-not-at-top
  values = {}
  for name in sorted(os.listdir(os.path.join(run_dir, "results"))):
    method = name.removesuffix(".json")
    with open(os.path.join(run_dir, "results", name)) as f:
      evaluation = json.load(f)["evaluation_returns"]
    with open(os.path.join(run_dir, "metrics", f"{method}.csv")) as f:
      rows = list(csv.DictReader(f))
    params = jax.tree.leaves(run_folder.load_params(run_dir, method))
    values[method] = {
        "params": np.concatenate([np.ravel(x) for x in params]).astype(float).tolist(),
        "episodes": [float(row[k]) for row in rows for k in ("return", "length", "chosen_prob")],
        "evaluation": np.ravel(evaluation).astype(float).tolist()}
  return values


def largest_difference(recorded, actual) -> float:
  """The largest relative difference of any value from its recorded one (ATOL below 1)."""
  largest = 0.0
  for method in set(recorded) & set(actual):
    for part in ("params", "episodes", "evaluation"):
      a, r = (np.asarray(x.get(method, {}).get(part, []), float) for x in (actual, recorded))
      if a.shape == r.shape and a.size:
        largest = max(largest, float(np.max(np.abs(a - r) / np.maximum(np.abs(r), ATOL))))
  return largest


def compare_values(recorded, actual) -> list[str]:
  """What differs beyond RTOL / ATOL, one line each (empty: the numbers hold)."""
  problems = []
  for method in sorted(set(recorded) | set(actual)):
    for part in ("params", "episodes", "evaluation"):
      a = np.asarray(actual.get(method, {}).get(part, []), float)
      r = np.asarray(recorded.get(method, {}).get(part, []), float)
      if a.shape != r.shape:
        problems.append(f"{method} {part}: {a.size} values, {r.size} recorded")
        continue
      bad = ~np.isclose(a, r, rtol=RTOL, atol=ATOL)
      if bad.any():
        relative = np.max(np.abs(a - r) / np.maximum(np.abs(r), ATOL))
        problems.append(f"{method} {part}: {int(bad.sum())} of {a.size} differ (max relative {relative:.2g})")
  return problems


def _sha(data: bytes) -> str:
  return hashlib.sha256(data).hexdigest()


def digest_run(run_dir: str) -> dict[str, str]:
  """{relative path: sha256} of everything a run wrote but TensorBoard and the lock.

  config.json, explain.json and explain.md are digested without the run folder's path and the
  MJCF's folder (where nnrl is checked out or installed: a clone elsewhere must match).
  """
  digests = {}
  with open(os.path.join(run_dir, "config.json")) as f:
    xml_path = json.load(f).get("plan", {}).get("env", {}).get("xml_path") or ""
  # Where nnrl's MJCF lies (the checkout or the installed package): explain.json and
  # explain.md name it in their description of the states.
  mjcf_folder = (os.path.dirname(xml_path) + os.sep).encode() if xml_path else None
  for root, dirs, files in os.walk(run_dir):
    dirs[:] = sorted(d for d in dirs if d != "tensorboard")  # event files hold wall times
    for name in sorted(files):
      path = os.path.join(root, name)
      rel = os.path.relpath(path, run_dir)
      if name.startswith(".") or name.endswith(".tmp"):
        continue
      with open(path, "rb") as f:
        data = f.read()
      if rel.startswith("results" + os.sep):
        results = json.loads(data)
        for key in TIMINGS:
          results.pop(key, None)
        data = json.dumps(results, sort_keys=True).encode()
      elif rel == "config.json":
        config = json.loads(data)
        config["out"] = None
        env = config.get("plan", {}).get("env", {})
        if env.get("xml_path"):
          env["xml_path"] = os.path.basename(env["xml_path"])
        data = json.dumps(config, sort_keys=True).encode()
      elif mjcf_folder and rel.startswith("explain" + os.sep) and name.endswith((".json", ".md")):
        data = data.replace(mjcf_folder, b"")
      digests[rel] = _sha(data)
  return digests


def run_case(preset: str, out: str) -> tuple[dict[str, str], dict]:
  """Runs one case as a user would; returns (its digests, its values); raises if it fails."""
  command = [sys.executable, "-m", "nnrl.train", *COMMON, *CASES[preset], "--out", out]
  done = subprocess.run(command, capture_output=True, text=True, timeout=600)
  if done.returncode != 0:
    raise RuntimeError(f"{' '.join(command)} exited {done.returncode}:\n{done.stderr[-3000:]}")
  return digest_run(out), values_of_run(out)


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  action = parser.add_mutually_exclusive_group()
  action.add_argument("--write", action="store_true", help=f"record the numbers and this machine's digests in {GOLDEN}")
  action.add_argument("--add-machine", action="store_true", help="add this machine's digests (its numbers must match)")
  parser.add_argument("--presets", nargs="+", default=list(CASES), choices=list(CASES))
  args = parser.parse_args()
  golden = {}
  if os.path.exists(GOLDEN):
    with open(GOLDEN) as f:
      golden = json.load(f)
  machine = fingerprint()
  key = fingerprint_key(machine)
  print(f"this machine: {key} {machine}")
  status = 0
  with tempfile.TemporaryDirectory() as tmp:
    for preset in args.presets:
      digests, values = run_case(preset, os.path.join(tmp, preset))
      recorded = golden.get(preset, {})
      problems = compare_values(recorded.get("values", {}), values)
      if args.write:
        golden[preset] = {"command": ["python", "-m", "nnrl.train", *COMMON, *CASES[preset]], "values": values,
                          "digests": {key: digests}}
        continue
      if args.add_machine:
        if problems:
          print(f"{preset}: numbers differ from the recorded ones, digests not added: {problems}")
          status = 1
        else:
          recorded["digests"][key] = digests
        continue
      same = recorded.get("digests", {}).get(key)
      largest = largest_difference(recorded.get("values", {}), values)
      print(f"{preset}: numbers {'hold' if not problems else 'DIFFER: ' + '; '.join(problems)} (largest relative "
            f"difference {largest:.2g}); digests "
            + ("not recorded for this machine" if same is None else "identical" if same == digests else "DIFFERENT"))
      status |= bool(problems) or (same is not None and same != digests)
  if args.write or args.add_machine:
    used = {k for case in golden.values() if isinstance(case, dict) and "digests" in case for k in case["digests"]}
    golden["machines"] = {k: v for k, v in {**golden.get("machines", {}), key: machine}.items() if k in used}
    with open(GOLDEN, "w") as f:
      json.dump(golden, f, indent=1, sort_keys=True)
      f.write("\n")
    print(f"wrote {GOLDEN}")
  return status


if __name__ == "__main__":
  sys.exit(main())
