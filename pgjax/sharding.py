"""The same trainer over several devices: a ``jax.sharding.Mesh`` with two axes.

``runs``: the seeds and configurations of ``pgjax.train(num_seeds=..., sweep=...)``, which
are independent, split across devices. Each device computes its own runs (``shard_map``),
``run_batch`` at a time (``BatchedTrainer``): the program of a device is the one a single
device runs on each group, so for a given ``run_batch`` the results are bitwise those of
one device, whatever the number of devices (in processes that see the same devices: XLA
compiles for the devices a process has). (A vmap over all of a device's runs would not
be: XLA's CPU code for a reduction depends on how many rows it reduces.) With an ``envs``
axis of several devices as well, a device's runs are vmapped together
(``vmap(spmd_axis_name="runs")``).

``envs``: one run's batch of environments split across devices; the learner's update
averages over the whole batch, so XLA's SPMD partitioner inserts the all-reduces of the
gradients and normaliser statistics, and the parameters stay replicated. Results equal the
unsharded run up to floating-point reduction order.

``pgjax.train(..., devices=N, env_devices=M)`` makes the mesh ``[N / M, M]`` of the first
``N`` devices (``devices="all"``: every device). No ``pmap``: ``jit`` with ``NamedSharding``
and sharding constraints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from pgjax.settings import check_count

RUNS = "runs"
ENVS = "envs"


@dataclass(frozen=True)
class DeviceLayout:
    """A mesh of ``runs x envs`` devices (``runs * envs`` devices in all)."""

    mesh: Mesh
    runs: int
    envs: int

    @property
    def num_devices(self) -> int:
        return self.runs * self.envs

    def runs_sharding(self) -> NamedSharding:
        """Leading axis split over ``runs``, the rest replicated."""
        return NamedSharding(self.mesh, P(RUNS))

    def replicated(self) -> NamedSharding:
        return NamedSharding(self.mesh, P())


def device_layout(devices: int | str | None, env_devices: int = 1, *, num_runs: int,
                  num_envs: int | None) -> DeviceLayout | None:
    """Check a device request against the machine and the run, before anything compiles.

    Args:
        devices: how many devices (``"all"``: every device JAX sees; ``None`` or 1 with
            ``env_devices=1``: no mesh, the plain single-device trainer).
        env_devices: devices of the ``envs`` axis; the ``runs`` axis gets
            ``devices / env_devices``.
        num_runs: runs of the call (seeds x configurations).
        num_envs: environments of one run (``None`` for methods whose batch cannot be
            split).

    Returns:
        The layout, or ``None`` for one device.

    Raises:
        ValueError: naming the axis, its size and the device count: more devices than
            exist, ``env_devices`` that does not divide ``devices``, runs or environments
            that do not divide by their axis.
    """
    available = jax.devices()
    if devices is None:
        count = 1
    elif devices == "all":
        count = len(available)
    elif isinstance(devices, str):
        raise ValueError(f"devices={devices!r} is not allowed: a positive integer or 'all'")
    else:
        count = check_count("devices", devices)
    envs = check_count("env_devices", env_devices)
    if count > len(available):
        raise ValueError(f"devices={count} is not allowed: this machine has {len(available)} "
                         f"{available[0].platform} device(s) (on a CPU, "
                         "XLA_FLAGS=--xla_force_host_platform_device_count=N makes N)")
    if count % envs:
        raise ValueError(f"env_devices={envs} does not divide devices={count}: the mesh is "
                         f"runs x envs = devices")
    runs = count // envs
    if runs > 1 and num_runs % runs:
        raise ValueError(f"the runs axis has {runs} devices ({count} devices / env_devices="
                         f"{envs}) but there are {num_runs} run(s): the runs (seeds x "
                         "configurations) must divide by the runs axis")
    if envs > 1:
        if num_envs is None:
            raise ValueError(f"env_devices={envs} is not allowed for this method: its batch "
                             "of environments cannot be split across devices")
        if num_envs % envs:
            raise ValueError(f"the envs axis has {envs} devices but num_envs={num_envs} does "
                             f"not divide by it: choose num_envs a multiple of {envs}")
    if count == 1:
        return None
    mesh = Mesh(np.asarray(available[:count]).reshape(runs, envs), (RUNS, ENVS))
    return DeviceLayout(mesh, runs, envs)


def shard_envs(tree: Any, layout: DeviceLayout | None, axis: int = 0) -> Any:
    """Constrain axis ``axis`` (the environments) of every array leaf of ``tree`` to the
    ``envs`` axis of the mesh (identity without a layout or with one env device)."""
    if layout is None or layout.envs == 1:
        return tree

    def one(x: Any) -> Any:
        if not hasattr(x, "ndim") or x.ndim <= axis:
            return x
        spec = P(*([None] * axis), ENVS)
        return jax.lax.with_sharding_constraint(x, NamedSharding(layout.mesh, spec))

    return jax.tree.map(one, tree)


def place_carry(layout: DeviceLayout | None, carry: Any, batched: bool) -> Any:
    """A carry restored on the host laid out on the mesh: the leading run axis split over
    ``runs`` (when there are several runs and devices on that axis), the rest replicated
    (the partitioner splits the environments where the trainer constrains them)."""
    if layout is None:
        return carry
    from pgjax.distributed import to_mesh

    split = layout.runs_sharding() if batched and layout.runs > 1 else layout.replicated()
    return to_mesh(carry, split)


__all__ = ["DeviceLayout", "ENVS", "RUNS", "device_layout", "place_carry", "shard_envs"]
