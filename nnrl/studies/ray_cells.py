"""The Ray executor of a study (``nnrl.studies.executors``): every cell a Ray task.

:class:`RayCluster` connects once for the whole study (``ray.init``): to ``--ray-address``, to
``RAY_ADDRESS``, else to a local cluster of this machine's cores that it starts and stops.
:class:`RayCells` submits a stage's cells, each the task :func:`cell` asking for the cell's cores
and GPUs, with Ray's own retries off (``max_retries=0``): the study retries a cell itself, from its
last checkpoint, and only where ``--retries`` says. The cells' output comes back through Ray's
log streaming, each line after ``(cell pid=...)``.
"""

import os
import socket

import ray

from nnrl.settings.config import UsageError
from nnrl.studies import runner


def cell(task: runner.CellTask) -> int:
  """One cell's ``python -m nnrl.train`` (named so that Ray's log lines read ``(cell pid=...)``)."""
  return task()


_CELL = ray.remote(max_retries=0, retry_exceptions=False)(cell)


def _largest_node(resource: str = "CPU") -> int:
  """The CPUs (or GPUs) of the cluster's largest live node."""
  return int(max((node["Resources"].get(resource, 0) for node in ray.nodes() if node["Alive"]), default=0))


def _first_line(error: BaseException) -> str:
  text = str(error).strip()
  return f"{type(error).__name__}: {text.splitlines()[0]}" if text else type(error).__name__


def _probe(where: str, label: str, seconds: float = 10.0) -> None:
  """UsageError unless something answers at a ``host:port`` (or ``ray://host:port``) address: ray.init
  itself retries an address where nothing listens for minutes, printing a warning every few seconds."""
  host, _, port = where.removeprefix("ray://").rpartition(":")
  if not host or not port.isdigit():
    return  # "auto", "local": Ray's own words follow
  try:
    socket.create_connection((host.strip("[]"), int(port)), timeout=seconds).close()
  except OSError as error:
    raise UsageError(f"{label} {where!r}: no Ray cluster answers there within {seconds:.0f} s "
                     f"({error.strerror or error}): start one (ray start --head) or give its head's host:port") from None


class RayCluster:
  """The study's connection to Ray."""

  def __init__(self, address: str | None):
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")  # two cells' equal lines are two lines, not "[repeated 2x]"
    where = address or os.environ.get("RAY_ADDRESS")
    if where:
      _probe(where, "--ray-address" if address else "RAY_ADDRESS")
    try:
      ray.init(address=address, include_dashboard=False, logging_level="WARNING", log_to_driver=True)
    except Exception as error:  # ConnectionError, ValueError, RuntimeError: Ray's words, first line
      shown = f"--ray-address {where!r}" if where else "a local Ray cluster"
      raise UsageError(f"{shown}: Ray cannot start or connect: {_first_line(error)}") from None
    runner.say(f"Ray: {'connected to ' + where if where else 'started a local cluster'} "
               f"({len([n for n in ray.nodes() if n['Alive']])} nodes, {_largest_node()} CPUs on the largest)")

  def check(self, cpus: dict[str, int], gpus: int) -> None:
    """UsageError unless some node has the cores each cell asks for (0: a node to itself) and its GPUs
    (Ray would keep such a task waiting for ever)."""
    largest = _largest_node()
    for name, count in cpus.items():
      if count > largest:
        raise UsageError(f"cell {name!r} asks for {count} cores (--cpus, or its cpu_devices), but the largest node "
                         f"of the Ray cluster has {largest}: ask for fewer")
    if gpus > _largest_node("GPU"):
      raise UsageError(f"--gpus {gpus}: no node of the Ray cluster has {gpus} GPUs (the most is "
                       f"{_largest_node('GPU')})")

  def close(self) -> None:
    ray.shutdown()


class RayCells:
  """A stage's cells as Ray tasks (``executors.Cells``); a job is the task's ObjectRef."""

  what = "Ray task"
  detaches = False

  def __init__(self, options):
    self.gpus = options.gpus
    self._shown: dict = {}

  def submit(self, cell, task: runner.CellTask, cpus: int):
    cores = cpus or _largest_node()
    job = _CELL.options(num_cpus=cores, num_gpus=self.gpus, name=f"nnrl {cell.name}").remote(task)
    self._shown[job] = f"a Ray task ({cores} cores" + (f", {self.gpus} GPUs)" if self.gpus else ")")
    return job

  def attach(self, cell):
    del cell
    return None  # a study's tasks end with its driver: nothing to collect

  def finished(self, jobs: list) -> list[int]:
    ready, _ = ray.wait(jobs, num_returns=1, timeout=1.0)
    if ready:
      ready = set(ray.wait(jobs, num_returns=len(jobs), timeout=0)[0])
    return [index for index, job in enumerate(jobs) if job in ready]

  def outcome(self, job) -> tuple[int | None, str]:
    try:
      return ray.get(job), ""
    except ray.exceptions.RayTaskError as error:  # raised in the task: its cwd missing on that node, say
      return None, _first_line(error.cause if error.cause is not None else error)
    except ray.exceptions.RayError as error:  # its worker or node died, or it was cancelled
      return None, _first_line(error)

  def interrupt(self, jobs: list, force: bool) -> None:
    for job in jobs:
      ray.cancel(job, force=force)

  def describe(self, job) -> str:
    return self._shown.get(job, "a Ray task")
