"""How a training's runs (seeds x sweep points) spread over the visible devices.

``nnrl.train`` vmaps every run of a method into one program and shards the run
axis over the devices with a ``Mesh``, ``NamedSharding`` and ``shard_map`` (no
home-made distribution): each device computes its share of the runs, and nothing
crosses between runs, so the program needs no collectives.

A run's numbers must not depend on how many runs share its device, or a 2-device
run would differ from a 1-device run of the same seeds, and seed k of a 16-seed run
from seed k of a 32-seed run. Three things in XLA:CPU break that, and all are avoided:

* fused multiply-adds: on a CPU with FMA (AVX2, AVX-512), XLA:CPU's vectorised loops
  turn some ``a * b + c`` into one FMA, with one rounding instead of two, and whether
  an element takes that path depends on the shape of the whole vmapped batch.
  Measured on an AMD EPYC (AVX2): the observation ``0.5 + x * scale`` of one env step
  takes different bits for runs 0 and 1 in batches of 2, 4, 8, 16, 17 than in batches
  of 1, 3, 5-7, 9-15, from identical inputs, with the same optimised HLO for every
  batch (bench/batch_invariance.py). :func:`cap_vector_isa` (``nnrl.training.vector_isa``)
  compiles everything for AVX, which has no FMA: every element is then a product rounded
  and a sum rounded, whatever the vector width. XLA reads this cap (``--xla_cpu_max_isa``)
  only from ``XLA_FLAGS`` when its CPU backend starts (as a per-program compiler option it
  is accepted and ignored, measured), so nnrl's command lines set it in their own
  process before JAX starts, and never in a process that imports nnrl as a library.
  (Cost: 0.81x and 1.05x the env steps/s without it, 32 runs of two Algorithm 1 cells,
  bench/algorithm1_profile.py, one noisy run.)

* library fusions: XLA hands some reductions and elementwise fusions to the
  YNNPACK library, whose kernels split the work by the shape of the whole
  (vmapped) batch. :func:`compiler_options` turns them off; XLA's own loops then
  compute each run alike for any number of runs per device. Measured: a PPO
  update of 2, 3, 4, 6, 10 and 20 runs gives each run bitwise the same result
  with them off, and not with them on. (Cost: -10% to +7% of chunk speed.)
* a vmapped axis of size 1 is compiled as no axis at all (XLA drops size-1
  dimensions), which fuses and reduces differently. :func:`run_layout` therefore
  gives every device at least two runs, padding with copies of the last run.

Three more causes live in the agents and are avoided there (nnrl.agents): loss
metrics are summed in the minibatch loop instead of reduced afterwards; gradient
clipping is one multiplication by a per-run scale
(nnrl.agents.optimizers.clip_by_global_norm); and Adam's bias corrections are
per-run multiplications too (nnrl.agents.optimizers.adam), where optax divides by
a per-run scalar that XLA rewrites differently in a sharded program.

On one machine this holds bit for bit (tested on virtual CPU devices, with two
processes, and for 2 to 32 runs per device; with the cap on an AMD EPYC with AVX2,
before the cap on an Intel Xeon with AVX-512, where no batch showed the FMA effect).
With FMA gone and the library fusions off, what remains CPU-specific is the code
of XLA's own kernels for the host, so runs on two x86 CPUs may still differ in the
last bits (the golden digests record which CPU they belong to). Other backends
(GPU) and CPUs that are not x86 (whose FMA no ISA cap removes) get no cap and are
not checked here.
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

# Re-exported: the cap is set before JAX starts, so it lives in a module that needs no JAX.
from nnrl.training.vector_isa import MAX_ISA, X86_ISAS, X86_MACHINES, cap_vector_isa, capped_xla_flags  # noqa: F401

RUN_AXIS = "runs"
MIN_RUNS_PER_DEVICE = 2  # see the module docstring: a size-1 axis compiles differently


class RunLayout(NamedTuple):
  """The run axis on the devices.

  Attributes:
    num_runs: the real runs.
    padded_runs: the length of the run axis on the devices (real runs first,
      then copies of the last one, whose results are dropped).
    sharding: the sharding of the run axis, or None for one device.
  """

  num_runs: int
  padded_runs: int
  sharding: NamedSharding | None

  @property
  def num_devices(self) -> int:
    return 1 if self.sharding is None else self.sharding.mesh.devices.size

  def vmap(self, fn):
    """``jax.vmap(fn)`` over the run axis, each device looping over its own share.

    With several devices the vmapped function runs under ``jax.shard_map``: every device
    executes it on its local runs as a program of its own. A ``lax.while_loop`` whose trip
    count depends on the runs (an episode's length) then stops when the device's own runs
    are done, with no collective between the devices at every iteration.
    """
    batched = jax.vmap(fn)
    if self.sharding is None:
      return batched
    spec = PartitionSpec(RUN_AXIS)
    # check_vma off: MJX mixes the (replicated) model into the data, which the check rejects.
    return jax.shard_map(batched, mesh=self.sharding.mesh, in_specs=spec, out_specs=spec, check_vma=False)

  @property
  def jit_shardings(self) -> dict[str, Any]:
    """``jax.jit`` keywords that keep every leaf on the run axis.

    Explicit out-shardings matter: XLA would replicate zero-size leaves (MJX has
    some), and the next chunk could not take its own output as it is.
    """
    return {} if self.sharding is None else {"in_shardings": self.sharding, "out_shardings": self.sharding}

  def place(self, tree):
    """Pads the run axis of ``tree`` and puts it on the devices."""
    tree = pad_runs(tree, self.padded_runs)
    return tree if self.sharding is None else jax.device_put(tree, self.sharding)

  def to_host(self, tree):
    """Numpy copies of the real runs of a placed tree (on every process)."""
    return jax.tree.map(lambda x: x[:self.num_runs], to_host(tree))


def spread(num_runs: int, num_devices: int, num_processes: int = 1) -> tuple[int, int]:
  """How many devices take part and how many runs each holds: (devices, runs per device).

  Every device used holds the same number of runs, at least
  ``MIN_RUNS_PER_DEVICE`` when there are several runs (a single run stays alone
  on one device). One process uses at most ``num_runs - 1`` devices: 2 runs
  share one device, 3 take two (2 + 2, one of them padding). Across several
  processes every device takes part, since every process must hold a share.
  """
  used = num_devices if num_processes > 1 else max(1, min(num_devices, num_runs - 1))
  if num_runs == 1 or used == 1:
    return 1, num_runs
  return used, max(MIN_RUNS_PER_DEVICE, -(-num_runs // used))


def run_layout(num_runs: int, devices: list | None = None) -> RunLayout:
  """Spreads ``num_runs`` runs over ``devices`` (default: every visible device), see :func:`spread`."""
  devices = list(jax.devices() if devices is None else devices)
  used, per_device = spread(num_runs, len(devices), jax.process_count())
  if used == 1:
    return RunLayout(num_runs, num_runs, None)
  mesh = Mesh(np.array(devices[:used]), (RUN_AXIS,))
  return RunLayout(num_runs, per_device * used, NamedSharding(mesh, PartitionSpec(RUN_AXIS)))


def compiler_options() -> dict[str, str]:
  """XLA options for the vmapped run programs (``jax.jit(..., compiler_options=...)``).

  On CPU they turn off XLA's YNNPACK library fusions (the empty list of fusion
  types), so that a run's numbers do not depend on the runs beside it (module
  docstring). Deliberately a per-program option rather than ``XLA_FLAGS``: it
  changes nothing else in the user's process.
  """
  return {"xla_cpu_experimental_ynn_fusion_type": ""} if jax.default_backend() == "cpu" else {}


def pad_runs(tree, size: int):
  """Pads the leading (run) axis of every leaf to ``size`` with copies of the last run."""
  def pad(x):
    missing = size - x.shape[0]
    return x if missing == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], missing, axis=0)])
  return jax.tree.map(pad, tree)


def to_host(tree):
  """Numpy copies of a (possibly sharded) pytree, on every process.

  A leaf sharded over several hosts is gathered (``process_allgather``); a leaf
  this process holds whole is a ``device_get``.
  """
  leaves, treedef = jax.tree.flatten(tree)
  spread = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array) and not x.is_fully_addressable]
  host = jax.device_get([x if i not in spread else None for i, x in enumerate(leaves)])
  if spread:  # one collective for all of them; every process calls it alike
    from jax.experimental import multihost_utils
    gathered = multihost_utils.process_allgather([leaves[i] for i in spread], tiled=True)
    for i, x in zip(spread, gathered):
      host[i] = x
  return jax.tree.unflatten(treedef, host)
