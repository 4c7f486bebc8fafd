"""The vector-ISA cap of XLA:CPU, set in a command line's own process before JAX starts.

A run's numbers must not depend on the runs beside it, and on a CPU with FMA, XLA's
vectorised loops round some ``a * b + c`` once or twice depending on the batch's shape
(``nnrl.training.devices`` says how it was measured). Capping the vector ISA at AVX, the last
ISA without FMA, removes that; XLA reads the cap from ``XLA_FLAGS`` only when its CPU backend
starts. This is plain Python, apart from ``nnrl.training.devices`` (which needs JAX), because
the command lines call :func:`cap_vector_isa` first thing and refuse a bad command line
without loading JAX (issue 29); ``nnrl.training.devices`` re-exports its names.
"""

import os
import platform
import re
import sys

# The widest vector ISA nnrl's processes compile for on x86: AVX, the last without FMA
# (module docstring). XLA's names, narrowest first.
MAX_ISA = "AVX"
X86_ISAS = ("SSE4_2", "AVX", "AVX2", "AVX512", "AVX512_VNNI", "AVX512_BF16", "AMX")
X86_MACHINES = ("x86_64", "amd64")
_ISA_FLAG = re.compile(r"--xla_cpu_max_isa=(\S*)")


def capped_xla_flags(flags: str) -> str:
  """``flags`` (an ``XLA_FLAGS`` value) with the vector ISA capped at :data:`MAX_ISA`.

  A lower cap already there (``SSE4_2``) is kept; a higher one (``AVX2``) or none becomes
  ``MAX_ISA``. Any other flag is kept as it is.
  """
  found = _ISA_FLAG.findall(flags)
  current = found[-1].upper() if found else None
  if current in X86_ISAS and X86_ISAS.index(current) <= X86_ISAS.index(MAX_ISA):
    return flags
  return " ".join([_ISA_FLAG.sub("", flags).strip(), f"--xla_cpu_max_isa={MAX_ISA}"]).strip()


def cap_vector_isa() -> bool:
  """Caps this process's XLA:CPU at :data:`MAX_ISA` (module docstring); returns whether it holds.

  Called by nnrl's command lines first thing, before JAX starts its CPU backend: the cap is
  read then and never again. Only on x86 (elsewhere it returns False and changes nothing). If
  the backend already runs without the cap (nnrl.train.main called from a process that used
  JAX before), it says so on stderr once and returns False: runs then train as they would, but
  their bits may depend on the runs beside them.
  """
  if platform.machine().lower() not in X86_MACHINES:
    return False
  flags = os.environ.get("XLA_FLAGS", "")
  capped = capped_xla_flags(flags)
  if capped == flags:
    return True
  if "jax" in sys.modules:  # only then can its backend have started; not importing it keeps a refusal light
    from jax._src import xla_bridge  # pylint: disable=g-import-not-at-top
    if xla_bridge.backends_are_initialized():
      print(f"nnrl: JAX started before the vector-ISA cap could be set (XLA_FLAGS={capped!r} is what nnrl's "
            f"command lines use); a run's last bits may depend on the runs beside it", file=sys.stderr)
      return False
  os.environ["XLA_FLAGS"] = capped
  return True
