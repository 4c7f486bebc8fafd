"""What running a study's cells as Ray tasks costs on top of running them here, per cell.

``python bench/study_executors.py [--cells N] [--repeats K] [--append]`` (needs ``nnrl[ray]``)

A cell is the same ``python -m nnrl.train`` subprocess under either executor
(``nnrl.studies.runner.CellTask``); what Ray adds is its start, each task's submission,
scheduling and result, a worker process for the task, and the log streaming. Read on a local Ray
cluster of this machine's cores:

* the cluster's start (``ray.init``), paid once per study;
* a finished cell as a Ray task (``CellTask`` sees its results and returns at once, no
  subprocess): the first (a worker starts) and then the median of N one after another, and N
  submitted at once (wall time / N): Ray's own cost per cell;
* a tiny real cell (1 method, 2 seeds, 40 episodes, the XLA cache warmed first) run K times as
  the local executor runs it and K times as a Ray task, alternately: the difference of the
  medians is the overhead a study sees per cell (noisy on a loaded machine: the load is printed).

Prints a markdown table; ``--append`` appends it to bench/RESULTS.md. Timings are of this machine,
not of a cluster: a real one adds the network and the shared file system.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time

import _common

# The tests' tiny run (tests/cli_helpers.py's TINY), as a study of one cell.
SETTINGS = {"num_envs": 8, "rollout_length": 16, "minibatch_size": 32, "update_epochs": 2, "updates_per_chunk": 2,
            "eval_episodes": 8, "cpu_devices": 1, "explain": False}
TINY = ('name = "bench"\npreset = "vectorised"\nmethods = ["asga"]\nseeds = 2\nepisodes = 40\n\n[settings]\n'
        + "".join(f"{key} = {json.dumps(value)}\n" for key, value in SETTINGS.items()) + "\n[cells.one]\n")


def _tasks(root: str, name: str, count: int):
  """``count`` CellTasks of the tiny study's cell ``one``, each in a study folder of its own under root."""
  from nnrl.studies import runner
  from nnrl.studies.spec import design_cells, load_spec
  path = os.path.join(root, "spec.toml")
  with open(path, "w") as f:
    f.write(TINY)
  spec = load_spec(path)
  cell = design_cells(spec)[-1]
  return [runner.CellTask(spec, cell, os.path.join(root, f"{name}-{i}"), root) for i in range(count)]


def _timed(call) -> float:
  start = time.perf_counter()
  code = call()
  assert code == 0, f"the cell exited with code {code}"
  return time.perf_counter() - start


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--cells", type=int, default=8, help="finished cells for the dispatch readings")
  parser.add_argument("--repeats", type=int, default=3, help="tiny real cells per executor")
  parser.add_argument("--append", action="store_true", help="append the table to bench/RESULTS.md")
  args = parser.parse_args()
  root = tempfile.mkdtemp(prefix="nnrl-bench-executors-")
  os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(root, "xla-cache"))  # Ray's workers inherit it
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

  warm = _tasks(root, "warm", 1)[0]  # the program compiled once: the timed cells read it from the cache
  print(f"warming the XLA cache: {_timed(warm):.1f} s", file=sys.stderr)
  start = time.perf_counter()
  from nnrl.studies import ray_cells
  cluster = ray_cells.RayCluster(None)
  started = time.perf_counter() - start
  run = lambda task: lambda: ray_cells.ray.get(ray_cells._CELL.remote(task))  # noqa: E731
  first = _timed(run(warm))  # the cell is finished: the task returns at once
  one_by_one = statistics.median(_timed(run(warm)) for _ in range(args.cells))
  start = time.perf_counter()
  assert ray_cells.ray.get([ray_cells._CELL.remote(warm) for _ in range(args.cells)]) == [0] * args.cells
  at_once = (time.perf_counter() - start) / args.cells

  local_tasks, ray_tasks = _tasks(root, "local", args.repeats), _tasks(root, "ray", args.repeats)
  here, on_ray = [], []
  for local_task, ray_task in zip(local_tasks, ray_tasks):
    here.append(_timed(local_task))
    on_ray.append(_timed(run(ray_task)))
    print(f"tiny cell: here {here[-1]:.1f} s, as a Ray task {on_ray[-1]:.1f} s", file=sys.stderr)
  cluster.close()

  spread = lambda times: f"{min(times):.1f}-{max(times):.1f}"  # noqa: E731
  rows = [("a local Ray cluster's start (ray.init), once per study", started, ""),
          ("a finished cell as a Ray task, the first (a worker starts)", first, ""),
          (f"a finished cell as a Ray task, median of {args.cells} one after another", one_by_one, ""),
          (f"{args.cells} finished cells submitted at once, per cell", at_once, ""),
          (f"a tiny cell here (the local executor's subprocess), median of {args.repeats}", statistics.median(here),
           spread(here)),
          (f"the same cell as a Ray task, median of {args.repeats}", statistics.median(on_ray), spread(on_ray)),
          ("overhead per cell: the difference of the two medians",
           statistics.median(on_ray) - statistics.median(here), "")]
  import ray
  text = (f"### Study executors: Ray's cost per cell: {_common.machine()}, ray {ray.__version__}\n\n"
          f"Command: `python bench/study_executors.py --cells {args.cells} --repeats {args.repeats}`, "
          f"load {_common.load_average()} at the end\n\n| reading | s | range, s |\n| --- | ---: | ---: |\n"
          + "".join(f"| {name} | {seconds:.3f} | {shown} |\n" for name, seconds, shown in rows))
  _common.publish(text, append=args.append)


if __name__ == "__main__":
  main()
