"""Several runs as one program: ``BatchedTrainer`` (groups of ``run_batch`` runs, vmapped;
the groups mapped; ``shard_map`` over the runs axis of a mesh) and ``run_batch_size``."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from pgjax.settings import check_count
from pgjax.sharding import RUNS, DeviceLayout
from pgjax.trainer.loop import TrainCarry, Trainer, TrainOutput
from pgjax.types import Array, Metrics, PRNGKey


def run_batch_size(run_batch: int | str | None, num_runs: int, run_devices: int = 1,
                   machine_devices: int | None = None) -> int:
    """How many runs one device computes side by side (vmapped); ``BatchedTrainer``.

    Args:
        run_batch: a positive integer that divides the runs of a device, ``"all"`` (every
            run of a device at once), or ``None``: ``num_runs / L`` with ``L`` the least
            common multiple of the device counts the runs can be split over on this machine
            (those ``d <= machine_devices`` that divide ``num_runs``), so that every such
            device count computes the same groups and their results agree to the bit. On a
            machine of one device that is every run at once; on a machine of 8 GPUs, 8 runs
            on one device go one at a time (``"all"`` is faster there).
        num_runs: the runs (seeds x configurations).
        run_devices: the devices of the mesh's runs axis (they divide ``num_runs``).
        machine_devices: the devices JAX sees (default: ``jax.device_count()``).

    Raises:
        ValueError: naming ``run_batch``, its value and what is allowed.
    """
    per_device = max(1, int(num_runs) // max(1, int(run_devices)))
    if run_batch is None:
        machine = int(machine_devices or jax.device_count())
        splits = [d for d in range(1, min(machine, int(num_runs)) + 1) if num_runs % d == 0]
        return int(num_runs) // math.lcm(*splits)
    if run_batch == "all":
        return per_device
    if isinstance(run_batch, bool) or not isinstance(run_batch, int | np.integer) \
            or run_batch < 1:
        raise ValueError(f"run_batch={run_batch!r} is not allowed: a positive integer, "
                         "'all' or None (see pgjax.trainer.run_batch_size)")
    if per_device % int(run_batch):
        raise ValueError(f"run_batch={run_batch} is not allowed: it must divide the "
                         f"{per_device} run(s) of each device (seeds x configurations "
                         "/ the devices of the runs axis); a resumed run can be given "
                         "another run_batch")
    return int(run_batch)


def resolved_run_batch(run_batch: int | str | None, num_runs: int,
                       layout: DeviceLayout | None) -> int:
    """``run_batch`` as ``BatchedTrainer`` uses it for ``num_runs`` runs on ``layout``
    (1 for one run, which is computed unbatched); ``ValueError`` as ``run_batch_size``."""
    run_devices = layout.runs if layout is not None else 1
    size = run_batch_size(run_batch, num_runs, run_devices)
    if layout is not None and layout.runs > 1 and layout.envs > 1 and num_runs > 1:
        # on a runs x envs mesh the partitioner splits one vmap over the runs
        per_device = num_runs // layout.runs
        if run_batch not in (None, "all", per_device):
            raise ValueError(f"run_batch={run_batch!r} is not allowed with env_devices="
                             f"{layout.envs} and {layout.runs} devices on the runs axis: a "
                             f"device's {per_device} run(s) are vmapped together there "
                             "('all' or None)")
        return per_device
    return 1 if num_runs == 1 else size


class BatchedTrainer:
    """``num_runs`` runs of a ``Trainer`` as a leading axis; one run unbatched.

    ``init(keys[R], hparams)``, ``run(carry, hparams, n)`` and ``finish(carry)`` have the
    ``Trainer``'s meaning with a leading run axis. With ``hparams_axis=0`` the
    hyperparameters have a leading axis of ``R`` (one configuration per run), otherwise
    they are shared.

    The runs are computed ``run_batch`` at a time (``run_batch_size``): each group of
    ``run_batch`` runs side by side (``vmap``), the groups one after another
    (``lax.map``). On a mesh whose runs axis has several devices, each device computes
    its own runs that way (``shard_map``), so it runs the very program one device runs on
    a group: results do not depend on the number of devices, to the bit, for a given
    ``run_batch``. (XLA's CPU code for a reduction depends on how many rows it reduces,
    so a vmap over all of a device's runs would differ in the last bits between 4 runs
    on one device and 2 runs on each of 2.) With ``run_batch=1`` every run is bitwise the
    same run made alone; ``run_batch_size`` gives the default. With ``num_runs == 1`` the
    run is computed unbatched and ``finalize`` adds the run axis to the outputs. With an
    ``envs`` axis of several devices as well, a device's runs are vmapped together
    (``spmd_axis_name="runs"``): that axis's results are only equal up to reduction order
    anyway.
    """

    def __init__(self, trainer: Trainer, num_runs: int, hparams_axis: int | None = None,
                 run_batch: int | str | None = None):
        check_count("num_runs", num_runs)
        self.trainer = trainer
        self.num_runs = int(num_runs)
        self.hparams_axis = hparams_axis
        self.num_iterations = trainer.num_iterations
        self.steps_per_iteration = trainer.steps_per_iteration
        self.time_axis = 0 if self.num_runs == 1 else 1
        self.layout = layout = trainer.layout
        self.nan_only = trainer.nan_only
        self.state_finite = trainer.state_finite
        run_devices = layout.runs if layout is not None else 1
        if self.num_runs % run_devices:
            raise ValueError(f"the runs axis has {run_devices} devices but there are "
                             f"{self.num_runs} run(s): the runs must divide by it")
        self.run_batch = resolved_run_batch(run_batch, self.num_runs, layout)
        # How the runs are laid out: "map" (groups one after another, on one device or on
        # each device of the runs axis via shard_map) or "spmd" (vmap with the runs axis
        # split by the partitioner, when the envs axis is split too).
        self._shard_runs = run_devices > 1
        self._spmd = layout is not None and layout.runs > 1 and layout.envs > 1

    def _over_runs(self, fn: Callable[..., Any], args: tuple[Any, ...],
                   axes: tuple[int | None, ...]) -> Any:
        """``fn`` of every run: ``args`` with ``axes[i] == 0`` have the leading run axis,
        the others are shared; the outputs get the leading run axis."""
        if self._spmd:
            return jax.vmap(fn, in_axes=axes, spmd_axis_name=RUNS)(*args)

        def local(*a: Any) -> Any:
            mapped = tuple(x for x, ax in zip(a, axes, strict=True) if ax is not None)

            def one(m: tuple[Any, ...]) -> Any:
                it = iter(m)
                return fn(*(next(it) if ax is not None else x
                            for x, ax in zip(a, axes, strict=True)))

            if self.run_batch == 1:  # the body is the unbatched run itself
                return jax.lax.map(one, mapped)
            # groups of run_batch (reshaped here: lax.map's batch_size fails on
            # zero-size leaves, such as the returns of eval_episodes=0)
            n, g = jax.tree.leaves(mapped)[0].shape[0], self.run_batch
            groups = jax.tree.map(lambda x: x.reshape((n // g, g) + x.shape[1:]), mapped)
            out = jax.lax.map(jax.vmap(one), groups)
            return jax.tree.map(lambda x: x.reshape((n,) + x.shape[2:]), out)

        if not self._shard_runs:
            return local(*args)
        assert self.layout is not None
        specs = tuple(P(RUNS) if ax is not None else P() for ax in axes)
        return jax.shard_map(local, mesh=self.layout.mesh, in_specs=specs,
                             out_specs=P(RUNS), check_vma=False)(*args)

    def _one(self, hparams: Any) -> Any:
        if self.hparams_axis is None:
            return hparams
        return jax.tree.map(lambda x: x[0], hparams)

    def init(self, keys: PRNGKey, hparams: Any) -> TrainCarry:
        if self.num_runs == 1:
            return self.trainer.init(keys[0], self._one(hparams))
        return self._over_runs(  # type: ignore[no-any-return]
            self.trainer.init, (keys, hparams), (0, self.hparams_axis))

    def run(self, carry: TrainCarry, hparams: Any, num_iterations: int,
            start: Array | None = None, limit: int | None = None
            ) -> tuple[TrainCarry, Metrics]:
        if self.num_runs == 1:
            return self.trainer.run(carry, self._one(hparams), num_iterations, None, start,
                                    limit)
        return self._over_runs(  # type: ignore[no-any-return]
            lambda c, h, i0: self.trainer.run(c, h, num_iterations, None, i0, limit),
            (carry, hparams, start), (0, self.hparams_axis, None))

    def finish(self, carry: TrainCarry) -> Array:
        if self.num_runs == 1:
            return self.trainer.finish(carry)
        return self._over_runs(self.trainer.finish, (carry,), (0,))  # type: ignore

    def finalize(self, out: TrainOutput) -> TrainOutput:
        """The outputs with the leading run axis."""
        if self.num_runs == 1:
            return jax.tree.map(lambda x: jnp.asarray(x)[None], out)  # type: ignore
        return out


