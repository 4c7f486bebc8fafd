"""Short runs of each preset, digested: the bit-for-bit check of the restructure (issue 19).

Each case is the command a user types (``python -m nnrl.train ...``, in a subprocess), kept
tiny; :func:`digest_run` hashes what it writes: the trained parameters, the metrics CSVs, the
table, the results (without the wall-clock timings), explain.json and its figures, Figure 1,
and the videos. ``tests/test_golden.py`` re-runs the cases and compares the digests with
``tests/golden/restructure.json`` exactly.

The digests are of one machine's XLA:CPU build (jaxlib, its CPU and its flags): bitwise
results may differ on another CPU or another jaxlib. If the golden test fails there and
nothing in nnrl changed, regenerate the file on that machine, from a commit known to be good:

    python tests/golden/restructure.py --write      # all presets, about 2 minutes
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile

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


def run_case(preset: str, out: str) -> dict[str, str]:
  """Runs one case as a user would; returns its digests (raises if the command fails)."""
  command = [sys.executable, "-m", "nnrl.train", *COMMON, *CASES[preset], "--out", out]
  done = subprocess.run(command, capture_output=True, text=True, timeout=600)
  if done.returncode != 0:
    raise RuntimeError(f"{' '.join(command)} exited {done.returncode}:\n{done.stderr[-3000:]}")
  return digest_run(out)


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--write", action="store_true", help=f"write the digests to {GOLDEN}")
  parser.add_argument("--presets", nargs="+", default=list(CASES), choices=list(CASES))
  args = parser.parse_args()
  golden = {}
  if os.path.exists(GOLDEN):
    with open(GOLDEN) as f:
      golden = json.load(f)
  status = 0
  with tempfile.TemporaryDirectory() as tmp:
    for preset in args.presets:
      digests = run_case(preset, os.path.join(tmp, preset))
      if args.write:
        golden[preset] = {"command": ["python", "-m", "nnrl.train", *COMMON, *CASES[preset]], "digests": digests}
      else:
        same = golden.get(preset, {}).get("digests") == digests
        status |= not same
        print(f"{preset}: {'identical' if same else 'DIFFERENT'} ({len(digests)} files)")
  if args.write:
    with open(GOLDEN, "w") as f:
      json.dump(golden, f, indent=1, sort_keys=True)
      f.write("\n")
    print(f"wrote {GOLDEN}")
  return status


if __name__ == "__main__":
  sys.exit(main())
