"""Shared test set-up: a persistent XLA compilation cache for the session.

Many tests compile the same small training program (in this process and in
subprocesses of ``python -m nnrl.train``); the cache makes the second compile
of an identical program a disk read.
"""

import os
import tempfile

_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "nnrl-test-jax-cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
