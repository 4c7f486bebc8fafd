"""How nnrl compiles the programs that a run executes once and briefly.

A run's initial states and a video's one-episode rollout run in milliseconds, and compiling
them at XLA's default optimisation level took seconds: on CPU the compile was nearly all of
their cost, paid on every cold start. They are compiled at backend optimisation level 0
(:func:`run_once_compiler_options`). Measured on an AMD EPYC (AVX2), 2 runs
(``python bench/compile_time.py``, bench/RESULTS.md): the initial states of two methods of each
preset took 3.3-7.4 s to compile and 0.7-2.0 s at level 0, running in 2-7 ms either way; a
video's one-episode rollout 5.1 -> 2.9 s, running in 5 -> 6 ms. Both give the same bits at
either level when compiled for nnrl's vector-ISA cap (AVX, no FMA; nnrl.training.vector_isa),
which its command lines set: the script compares every output leaf, and tests/test_golden.py's
digests, which cover the parameters trained from those states and the videos, hold. Compiled
for an ISA with FMA (a library user's process on an FMA CPU; ``XLA_FLAGS=--xla_cpu_max_isa=AVX2
python bench/compile_time.py --only run-once --uncapped``) the two levels give other last bits,
as contracting ``a * b + c`` into an FMA or not does.

Deliberately not the chunk program, the evaluation or the explanations' rollouts: they run
long enough that unoptimised code costs more than it saves (the evaluation, 100 untrained and
so short episodes of 2 runs: 7.1 -> 2.5 s to compile, 0.10 -> 0.89 s to run; a trained actor's
episodes are ten times longer, and a study's runs many more), and the chunk's bits differ at
level 0 (bench/RESULTS.md). The chunk programs' own options, which keep a run's numbers
independent of the runs beside it, are ``nnrl.training.devices.compiler_options``.
"""

from typing import Any

import jax


def run_once_compiler_options() -> dict[str, Any]:
  """``jax.jit(..., compiler_options=...)`` for a program that runs once, in milliseconds (module docstring).

  Level 0 on CPU; elsewhere (GPU), where it is not measured, nothing.
  """
  return {"xla_backend_optimization_level": 0} if jax.default_backend() == "cpu" else {}
