"""Shared fixtures. Compiled trainers are built once per session and shared by tests."""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")
os.environ.setdefault("MPLBACKEND", "Agg")

import shutil  # noqa: E402
import tempfile  # noqa: E402

# Tests build the same programs more than once (a run and its reproduction from
# Result.config, one seed and many): a compilation cache shared by the test processes,
# the benchmark scripts and notebook kernels they start (through the environment) compiles
# each program once. It lives in a fresh folder that is removed at the end of the session.
_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                               tempfile.mkdtemp(prefix="pgjax-test-xla-cache-"))
# Programs that compile in under a second are not stored: writing and looking up the many
# small eager programs cost more than compiling them again (test_envs.py: 8% faster).
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


def pytest_unconfigure(config: object) -> None:
    if not hasattr(config, "workerinput") and "pgjax-test-xla-cache-" in _CACHE:
        shutil.rmtree(_CACHE, ignore_errors=True)
