"""Several processes (one per host, or several on one machine) as one mesh, through
``jax.distributed``: no transport of pgjax's own.

``pgjax.distributed.initialize(coordinator, num_processes, process_id)`` (or
``pgjax train --coordinator HOST:PORT --num-processes N --process-id I``, or the variables
``PGJAX_COORDINATOR``, ``PGJAX_NUM_PROCESSES``, ``PGJAX_PROCESS_ID``) joins the processes
before JAX starts its backend; then ``jax.devices()`` lists every process's devices and
``pgjax.train(..., devices=...)`` builds its mesh over them. Every process runs the same
training; only process 0 writes the run folder (metrics, checkpoints, policies, summary)
and shows progress. On CPUs the collectives go through gloo.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import numpy as np

from pgjax.settings import check_count

ENV_VARS = ("PGJAX_COORDINATOR", "PGJAX_NUM_PROCESSES", "PGJAX_PROCESS_ID")


def check_request(coordinator: Any, num_processes: Any, process_id: Any) -> tuple[str, int, int]:
    """``(coordinator, num_processes, process_id)`` checked: ``HOST:PORT``, a positive count,
    an id in ``0 .. num_processes - 1``.

    Raises:
        ValueError: naming the value and what is allowed.
    """
    host, sep, port = str(coordinator).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator={coordinator!r} is not allowed: HOST:PORT, e.g. "
                         "127.0.0.1:12355")
    check_count("num_processes", num_processes)
    check_count("process_id", process_id, 0)
    if process_id >= num_processes:
        raise ValueError(f"process_id={process_id} is not allowed: the {num_processes} "
                         f"processes are 0 .. {num_processes - 1}")
    return str(coordinator), int(num_processes), int(process_id)


def request_from_environment() -> tuple[str, int, int] | None:
    """The request in ``PGJAX_COORDINATOR``, ``PGJAX_NUM_PROCESSES``, ``PGJAX_PROCESS_ID``
    (``None`` when none is set; all three or none)."""
    values = [os.environ.get(name) for name in ENV_VARS]
    if not any(values):
        return None
    if not all(values):
        missing = [n for n, v in zip(ENV_VARS, values, strict=True) if not v]
        raise ValueError(f"{', '.join(missing)} not set: give all of {', '.join(ENV_VARS)}")
    try:
        count, index = int(values[1] or ""), int(values[2] or "")
    except ValueError:
        raise ValueError(f"PGJAX_NUM_PROCESSES={values[1]!r} and PGJAX_PROCESS_ID="
                         f"{values[2]!r} must be integers") from None
    return check_request(values[0], count, index)


def initialize(coordinator: str, num_processes: int, process_id: int) -> None:
    """Join ``num_processes`` processes (this one is ``process_id``) through
    ``jax.distributed.initialize``; call it before anything else uses JAX.

    Raises:
        ValueError: a malformed request (before anything connects).
    """
    coordinator, num_processes, process_id = check_request(coordinator, num_processes,
                                                           process_id)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)


def joined() -> bool:
    """Whether this process joined others through ``jax.distributed`` (asked without
    starting JAX's backend, so that ``plan`` can still choose the CPU device count)."""
    try:
        from jax._src import distributed

        return distributed.global_state.client is not None
    except (ImportError, AttributeError):
        return jax.process_count() > 1


def is_primary() -> bool:
    """Whether this is process 0, the one that writes files and shows progress."""
    return not joined() or jax.process_index() == 0


def multiprocess() -> bool:
    return joined() and jax.process_count() > 1


def barrier(name: str = "pgjax") -> None:
    """Wait until every process gets here (nothing with one process): the processes leave
    together, so that none sees another's exit as a failure."""
    if multiprocess():
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def to_host(tree: Any) -> Any:
    """Every array leaf as a numpy array of its whole value; arrays spread over several
    processes are gathered (a collective: every process must call it)."""

    def one(x: Any) -> Any:
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            from jax.experimental import multihost_utils

            if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
                data = multihost_utils.process_allgather(jax.random.key_data(x), tiled=True)
                return jax.random.wrap_key_data(jax.numpy.asarray(data),
                                                impl=str(jax.random.key_impl(x)))
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return x

    return jax.tree.map(one, tree)


def to_mesh(tree: Any, sharding: Any) -> Any:
    """Host values (or single-process arrays) placed with ``sharding``, which may span
    several processes (each process gives the same whole value and keeps its part)."""
    if not multiprocess():
        return jax.device_put(tree, sharding)

    def one(x: Any) -> Any:
        if hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            impl = str(jax.random.key_impl(x))
            data = one(jax.random.key_data(x))
            return jax.jit(lambda d: jax.random.wrap_key_data(d, impl=impl))(data)
        value = np.asarray(x)
        return jax.make_array_from_callback(value.shape, sharding, lambda idx: value[idx])

    return jax.tree.map(one, tree)


__all__ = ["barrier", "initialize", "is_primary", "request_from_environment", "to_host", "to_mesh"]
