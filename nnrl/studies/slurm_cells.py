"""The Slurm executor of a study (``nnrl.studies.executors``): every cell a job submitted by submitit.

A stage's jobs live in ``<stage folder>/slurm/``: submitit's scripts, pickles and logs
(``<job id>_0_log.err`` holds the cell's own output) and ``jobs.json``, the job id of each
cell's latest job, written (atomically) as each is submitted. A later start reads it: a cell
whose job is still queued or running is collected, not submitted again; a cell whose job ended
unfinished is submitted again, and resumes (``runner.CellTask`` decides when it starts).

Each job asks for ``cpus_per_task`` (a cell on one device per core, 0, asks for a whole node:
``--exclusive``), ``gpus_per_node``, the partition and the time limit; Slurm sends the job
SIGUSR2 120 s before its time limit, and submitit's handler then stops it: the cell, told by
``CellTask``, saves a checkpoint first. ``cluster = "local"`` runs the same jobs as processes of
this machine (submitit's local executor; its job id is its controller's PID).
"""

import datetime
import json
import os
import shutil
import time

import submitit

from nnrl.runs import run_folder
from nnrl.settings.config import UsageError
from nnrl.studies import runner

RECORD = "jobs.json"
RECORD_FORMAT = "nnrl-study-jobs/1"
SIGNAL_DELAY_S = 120  # SIGUSR2 this long before the time limit: time for a chunk and a checkpoint
# Slurm's states of a job that has not ended (submitit also waits on UNKNOWN: sacct may not know a new job yet).
LIVE = {"PENDING", "RUNNING", "REQUEUED", "REQUEUE_FED", "REQUEUE_HOLD", "CONFIGURING", "COMPLETING", "RESIZING",
        "SUSPENDED", "SIGNALING", "STAGE_OUT", "READY"}
POLL_S = {"slurm": 5.0, "local": 1.0}


def check(options) -> None:
  """UsageError unless this machine can submit to the cluster."""
  if options.cluster == "slurm" and shutil.which("sbatch") is None:
    raise UsageError("--executor slurm: no sbatch on this machine's PATH: run the study on a node of the Slurm "
                     "cluster (a login node), or rehearse it here with --cluster local")


def job_parameters(options, spec, cell, cpus: int) -> dict:
  """``submitit.AutoExecutor.update_parameters`` of a cell's job."""
  parameters = {"name": f"nnrl-{spec.name}-{cell.name}", "timeout_min": options.time_min,
                "gpus_per_node": options.gpus, "slurm_signal_delay_s": SIGNAL_DELAY_S}
  if cpus:
    parameters["cpus_per_task"] = cpus
  else:
    parameters["slurm_exclusive"] = True
  if options.partition is not None:
    parameters["slurm_partition"] = options.partition
  return parameters


def _pid_alive(pid: str) -> bool:
  """Whether a submitit local controller with this PID runs (the local executor's job id)."""
  try:
    with open(f"/proc/{int(pid)}/cmdline", "rb") as f:
      return b"submitit" in f.read()
  except (OSError, ValueError):
    return False


class SlurmCells:
  """A stage's cells as submitit jobs (``executors.Cells``); a job is a ``submitit.Job``."""

  detaches = True

  def __init__(self, options, spec, study_dir: str):
    self.options, self.spec = options, spec
    self.folder = os.path.join(study_dir, runner.JOBS)
    self.what = "Slurm job" if options.cluster == "slurm" else "local submitit job"
    self._attached: set[str] = set()  # local jobs of an earlier start: their controller is no child of ours
    self._jobs = self._read()

  def _read(self) -> dict:
    try:
      with open(os.path.join(self.folder, RECORD)) as f:
        record = json.load(f)
    except FileNotFoundError:
      return {}
    except (OSError, ValueError) as error:
      raise UsageError(f"{os.path.join(self.folder, RECORD)} cannot be read ({type(error).__name__}): remove it "
                       "to submit every unfinished cell again") from None
    return record.get("cells", {}) if isinstance(record, dict) and record.get("format") == RECORD_FORMAT else {}

  def submit(self, cell, task: runner.CellTask, cpus: int):
    executor = submitit.AutoExecutor(folder=self.folder, cluster=self.options.cluster)  # fresh: no parameter stays
    executor.update_parameters(**job_parameters(self.options, self.spec, cell, cpus))
    try:
      job = executor.submit(task)
    except submitit.core.utils.FailedJobError as error:  # sbatch refused it: a partition that does not exist, say
      lines = [line.strip() for line in str(error).splitlines() if line.strip()]
      raise UsageError(f"cell {cell.name!r}: sbatch refused its job: {lines[-1] if lines else error}") from None
    self._jobs[cell.name] = {"job_id": job.job_id, "cluster": self.options.cluster,
                             "submitted": datetime.datetime.now().isoformat(timespec="seconds")}
    run_folder.write_json_atomic(os.path.join(self.folder, RECORD), {"format": RECORD_FORMAT, "cells": self._jobs})
    return job

  def attach(self, cell):
    entry = self._jobs.get(cell.name)
    if not isinstance(entry, dict) or entry.get("cluster") != self.options.cluster:
      return None
    job_id = str(entry.get("job_id"))
    if self.options.cluster == "local":
      if not _pid_alive(job_id):
        return None
      self._attached.add(job_id)
      return submitit.LocalJob(folder=self.folder, job_id=job_id)
    job = submitit.SlurmJob(folder=self.folder, job_id=job_id)
    return job if self._state(job) in LIVE else None  # UNKNOWN here: sacct forgot it long ago

  def _state(self, job) -> str:
    if self.options.cluster == "local":
      if job.job_id in self._attached:
        return "RUNNING" if _pid_alive(job.job_id) else "ENDED"
      return job.state
    return (job.watcher.get_state(job.job_id, mode="standard").split() or ["UNKNOWN"])[0]

  def finished(self, jobs: list) -> list[int]:
    time.sleep(POLL_S[self.options.cluster])
    return [index for index, job in enumerate(jobs)
            if job.paths.result_pickle.exists() or self._state(job) not in LIVE | {"UNKNOWN"}]

  def outcome(self, job) -> tuple[int | None, str]:
    state = self._state(job)
    if job.paths.result_pickle.exists():
      try:
        return job.result(), ""
      except (submitit.core.utils.FailedJobError, submitit.core.utils.UncompletedJobError):
        pass  # its time limit (submitit's handler raises), or an error in CellTask: its log says
    return None, f"{state}; its log: {job.paths.stderr}"

  def interrupt(self, jobs: list, force: bool) -> None:
    del jobs, force  # the jobs go on without the study process (scancel stops them)

  def describe(self, job) -> str:
    return f"{self.what} {job.job_id} (its output: {job.paths.stderr})"
