"""The run axis on the devices: how runs are spread, padded and brought back."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nnrl.compile_options import run_once_compiler_options
from nnrl.training import devices
from nnrl.settings.presets import PRESETS

VECTORISED = PRESETS["vectorised"].config  # an agent config's values are a preset's


@pytest.mark.parametrize("num_runs, num_devices, num_processes, expected", [
    (1, 2, 1, (1, 1)),  # one run: one device, no padding
    (2, 2, 1, (1, 2)),  # never one run per device: both stay together
    (3, 2, 1, (2, 2)),  # 2 + 2 (one padding run)
    (5, 2, 1, (2, 3)),  # 3 + 3 (one padding run)
    (20, 2, 1, (2, 10)),
    (5, 8, 1, (4, 2)),  # 4 devices x 2 (three padding runs)
    (7, 1, 1, (1, 7)),
    (2, 4, 2, (4, 2)),  # several processes: every device holds a share
    (1, 4, 2, (1, 1)),
])
def test_spread(num_runs, num_devices, num_processes, expected):
  used, per_device = devices.spread(num_runs, num_devices, num_processes)
  assert (used, per_device) == expected
  assert used * per_device >= num_runs


def test_one_device_layout_is_unsharded():
  layout = devices.run_layout(3, jax.devices()[:1])
  assert (layout.padded_runs, layout.sharding, layout.num_devices, layout.jit_shardings) == (3, None, 1, {})
  tree = {"x": jnp.arange(6.0).reshape(3, 2)}
  np.testing.assert_array_equal(layout.to_host(layout.place(tree))["x"], tree["x"])


def test_pad_runs_repeats_the_last_run():
  padded = devices.pad_runs({"x": jnp.array([[1, 2], [3, 4]])}, 4)
  np.testing.assert_array_equal(padded["x"], [[1, 2], [3, 4], [3, 4], [3, 4]])


@pytest.mark.parametrize("flags, expected", [
    ("", "--xla_cpu_max_isa=AVX"),
    ("--xla_cpu_max_isa=AVX2", "--xla_cpu_max_isa=AVX"),  # higher: capped
    ("--xla_cpu_max_isa=SSE4_2", "--xla_cpu_max_isa=SSE4_2"),  # lower: kept
    ("--xla_cpu_max_isa=AVX", "--xla_cpu_max_isa=AVX"),
    ("--xla_dump_to=/tmp/x --xla_cpu_max_isa=avx512", "--xla_dump_to=/tmp/x --xla_cpu_max_isa=AVX"),
    ("--xla_force_host_platform_device_count=2", "--xla_force_host_platform_device_count=2 --xla_cpu_max_isa=AVX"),
])
def test_the_vector_isa_cap_keeps_a_lower_one_and_every_other_flag(flags, expected):
  assert devices.capped_xla_flags(flags) == expected


def _in_a_fresh_process(code: str, xla_flags: str | None) -> str:
  import os
  import subprocess
  import sys
  env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
  if xla_flags is not None:
    env["XLA_FLAGS"] = xla_flags
  done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120, check=True)
  return done.stdout.strip() + done.stderr.strip()


@pytest.mark.skipif(__import__("platform").machine().lower() not in devices.X86_MACHINES, reason="x86 only")
def test_the_cap_is_set_before_jax_starts_and_said_when_too_late():
  set_first = "import os; from nnrl.training import devices; print(devices.cap_vector_isa(), os.environ['XLA_FLAGS'])"
  assert _in_a_fresh_process(set_first, "--xla_cpu_max_isa=AVX2") == "True --xla_cpu_max_isa=AVX"
  too_late = "import jax; jax.numpy.ones(1); from nnrl.training import devices; print(devices.cap_vector_isa())"
  said = _in_a_fresh_process(too_late, None)
  assert said.startswith("False") and "JAX started before the vector-ISA cap could be set" in said


def test_xla_accepts_the_compiler_options():
  # An option this jaxlib does not know fails the compile: the name must be XLA's. What the
  # options are for is tested below (a run does not depend on the runs beside it).
  options = devices.compiler_options()
  assert jax.jit(lambda x: x.sum(), compiler_options=options)(jnp.ones(3)) == 3.0


def _chunk_results(options, num_runs):
  from nnrl.agents import HParams, make_vectorised_ppo
  from nnrl.envs import WheeledCartPole
  from nnrl.methods import METHODS
  # Adam and larger minibatches: the setting where a reordered sum shows most.
  config = dataclasses.replace(VECTORISED, num_envs=8, rollout_length=32, minibatch_size=128, update_epochs=2,
                               episodes=1000, updates_per_chunk=2, actor_optimizer="adam", critic_optimizer="adam",
                               normalize_advantages=False)
  trainer = make_vectorised_ppo(config, WheeledCartPole(), METHODS["asga"])
  keys = jnp.stack([jax.random.PRNGKey(i) for i in range(num_runs)])
  hparams = HParams(0.01 * (1 + jnp.arange(num_runs, dtype=jnp.float32)), jnp.full((num_runs,), 0.005),
                    jnp.full((num_runs,), 10.0))
  state = jax.jit(jax.vmap(trainer.init), compiler_options=run_once_compiler_options())(keys, hparams)
  state, metrics = jax.jit(jax.vmap(trainer.run_chunk), compiler_options=options)(state)
  return jax.device_get((state.actor_params, state.critic_params, metrics))


@pytest.mark.slow
def test_a_run_does_not_depend_on_the_runs_beside_it():
  # What makes a sharded run equal a 1-device run: each run's numbers are the
  # same whether 3 or 5 runs share the device (5 seeds on one device or on two);
  # XLA's default options fail this (module docstring of nnrl.training.devices).
  three, five = (_chunk_results(devices.compiler_options(), n) for n in (3, 5))
  for a, b in zip(jax.tree.leaves(three), jax.tree.leaves(five), strict=True):
    np.testing.assert_array_equal(a, b[:3])
