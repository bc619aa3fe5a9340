"""Metric loggers for TensorBoard and Weights & Biases.

The loggers take the metric rows a run writes to ``metrics.jsonl`` (see
``pgjax.writers.metrics_rows``): ``{"run": int, "iteration": int, "step_slots": int,
name: float or None, ...}``, a chunk's rows at a time, between compiled chunks.

* ``TensorBoardLogger`` writes TensorBoard event files (through tensorboardX, no
  TensorFlow), one folder per run, ``log_dir/run-0``, ``log_dir/run-1``, ...
* ``WandbLogger`` logs to Weights & Biases (an optional dependency,
  ``pip install "pgjax-rl[wandb]"``), one W&B run per pgjax run, grouped.

Both put every numeric value of a row (all keys but ``"run"``) at the step of the run's
``env_steps`` (environment steps on the x axis, as RL curves are read), or at its
``iteration`` for rows without ``env_steps``; None and NaN values are left out, and a
row without ``"run"`` is run 0.

Both have the shape of ``pgjax.runs.MetricLogger`` (``log(rows)`` after each compiled chunk,
``close()`` at the end), so they can be handed to a run folder's ``loggers``.

Learning curves of run folders are drawn by ``pgjax.plotting.plot_runs``.
"""

from __future__ import annotations

import itertools
import math
import numbers
import os
import secrets
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from pgjax.spec import config_label, configurations, num_seeds_of
from pgjax.types import DependencyError
from pgjax.writers import json_safe, scalar

X_AXES = ("env_steps", "time")
WANDB_MIN_VERSION = (0, 19, 10)  # the first wandb with reinit="create_new" (runs side by side)
WANDB_INSTALL = 'pip install "pgjax-rl[wandb]"'
# Keys of a metric row that are not metrics: the run index picks the folder / W&B run.
_NOT_LOGGED = ("run",)
# Keys of a metric row that plot_runs does not offer as metrics.
_NOT_PLOTTED = ("run", "iteration")


# --------------------------------------------------------------------------- rows


def _run_index(row: Mapping[str, Any], num_runs: int) -> int:
    run = row.get("run", 0)
    if isinstance(run, bool) or not isinstance(run, numbers.Integral) \
            or not 0 <= int(run) < num_runs:
        raise ValueError(f"a metric row has run={run!r}; expected an integer in "
                         f"[0, {num_runs}) (num_runs={num_runs}): {dict(row)!r}")
    return int(run)


def _row_step(row: Mapping[str, Any]) -> int:
    """The x position of a row: its ``env_steps``, else its ``iteration``."""
    for key in ("env_steps", "iteration"):
        x = scalar(row.get(key))
        if x is not None and math.isfinite(x):
            return int(round(x))
    raise ValueError(f"a metric row has neither a finite env_steps nor an iteration, so it "
                     f"has no step: {dict(row)!r}")


def _by_run(rows: Sequence[Mapping[str, Any]], num_runs: int
            ) -> dict[int, list[tuple[int, dict[str, float]]]]:
    """``run -> [(step, {name: value})]`` in order of iteration (then of arrival), with
    None, NaN and non-numeric values left out; every row is checked before anything is
    logged."""
    grouped: dict[int, list[tuple[float, int, int, dict[str, float]]]] = {}
    for order, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ValueError(f"a metric row must be a mapping, not {type(row).__name__}")
        run = _run_index(row, num_runs)
        step = _row_step(row)
        iteration = scalar(row.get("iteration"))
        values = {str(k): x for k, v in row.items()
                  if k not in _NOT_LOGGED and (x := scalar(v)) is not None}
        key = iteration if iteration is not None else float(step)
        grouped.setdefault(run, []).append((key, order, step, values))
    return {run: [(step, values) for _, _, step, values in sorted(items, key=lambda t: t[:2])]
            for run, items in sorted(grouped.items())}


def _check_num_runs(num_runs: Any) -> int:
    if isinstance(num_runs, bool) or not isinstance(num_runs, numbers.Integral) \
            or num_runs < 1:
        raise ValueError(f"num_runs={num_runs!r} is not allowed: an integer of at least 1")
    return int(num_runs)


# --------------------------------------------------------------------------- TensorBoard


class TensorBoardLogger:
    """Write metric rows as TensorBoard scalars, one event folder per run.

    Run ``i``'s scalars go to ``log_dir/run-<i>`` (also for a single run, ``run-0``, so
    that one layout holds for every run count and ``tensorboard --logdir`` pointed at a
    parent of several run folders overlays their seeds). Each numeric value of a row (every
    key but ``"run"``, so ``iteration`` and ``step_slots`` too) is the scalar tag of its
    name at step ``env_steps`` of that run (``iteration`` for a row without
    ``env_steps``); None and NaN are left out, +-inf is kept. Values are stored as float32,
    TensorBoard's scalar type.

    Events are written synchronously and the file is flushed at the end of every ``log``
    call, so a killed process leaves readable events up to its last ``log``. Every logger
    writes new event files (a resumed run adds files beside the old ones; TensorBoard
    reads them all). tensorboardX is imported when the logger is made.

    Args:
        log_dir: the parent folder of the run folders; created when missing.
        num_runs: runs of the rows (seeds x configurations); rows name their run in
            ``[0, num_runs)``.

    Raises:
        ValueError: ``num_runs`` is not a positive integer.

    Example::

        with TensorBoardLogger(out / "tensorboard", num_runs=4) as tb:
            tb.log(chunk_rows)   # after each compiled chunk
    """

    def __init__(self, log_dir: str | Path, num_runs: int = 1) -> None:
        from tensorboardX.event_file_writer import EventsWriter
        from tensorboardX.record_writer import directory_check

        self.num_runs = _check_num_runs(num_runs)
        self.log_dir = Path(log_dir)
        self.run_dirs = tuple(self.log_dir / f"run-{i}" for i in range(self.num_runs))
        # A suffix of our own: EventsWriter names files by the second and opens them with
        # "wb", so two loggers started in the same second would overwrite each other. The
        # nanoseconds first keep the files of a resumed run in order of time when sorted by
        # name, the order TensorBoard reads them in (a step going back purges later ones).
        suffix = f".{time.time_ns()}.{os.getpid()}.{secrets.token_hex(2)}.pgjax"
        self._writers: list[Any] = []
        try:
            for run_dir in self.run_dirs:
                directory_check(str(run_dir))
                self._writers.append(EventsWriter(os.path.join(run_dir, "events"), suffix))
        except BaseException:
            self.close()
            raise

    @property
    def closed(self) -> bool:
        """Whether ``close`` was called."""
        return not self._writers

    def log(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """Write a chunk's rows and flush.

        Args:
            rows: metric rows ``{"run", "iteration", name: value, ...}`` in any order
                (each run's rows are written in order of iteration).

        Raises:
            ValueError: the logger is closed, or a row has no valid run or no step (then
                nothing of this call is written).
        """
        from tensorboardX.proto.event_pb2 import Event
        from tensorboardX.proto.summary_pb2 import Summary

        if self.closed:
            raise ValueError("TensorBoardLogger.log: the logger is closed")
        grouped = _by_run(rows, self.num_runs)
        now = time.time()
        for run, items in grouped.items():
            writer = self._writers[run]
            for step, values in items:
                if not values:
                    continue
                summary = Summary(value=[Summary.Value(tag=k, simple_value=v)
                                         for k, v in values.items()])
                writer.write_event(Event(wall_time=now, step=step, summary=summary))
            writer.flush()

    def close(self) -> None:
        """Flush and close the event files; calling it again does nothing."""
        writers, self._writers = self._writers, []
        for writer in writers:
            writer.close()

    def __enter__(self) -> TensorBoardLogger:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"TensorBoardLogger({str(self.log_dir)!r}, num_runs={self.num_runs})"


# --------------------------------------------------------------------------- W&B


def _import_wandb() -> Any:
    try:
        import wandb
    except ImportError as exc:
        raise DependencyError(f"WandbLogger needs the wandb package, which is not installed: "
                              f"{WANDB_INSTALL}") from exc
    version = getattr(wandb, "__version__", "0")
    parts = []
    for part in str(version).split(".")[:3]:
        digits = "".join(itertools.takewhile(str.isdigit, part))
        parts.append(int(digits or 0))
    if tuple(parts) < WANDB_MIN_VERSION:
        need = ".".join(map(str, WANDB_MIN_VERSION))
        raise DependencyError(f"WandbLogger needs wandb>={need} (several runs side by side), "
                              f"found {version}: {WANDB_INSTALL}")
    return wandb


class WandbLogger:
    """Log metric rows to Weights & Biases: one W&B run per pgjax run (seed), in a group.

    Each pgjax run ``i`` gets its own W&B run, so seeds overlay and W&B's grouping draws
    their mean and spread; all of them share one group (``group``, else ``run_name``, else
    ``"<env>-<algo>-<random hex>"``) and are named ``"<run_name>-run<i>"`` (W&B's random
    names when ``run_name`` is None). For a single run there is one W&B run named
    ``run_name``, in ``group`` only when one is given. Each W&B run's config is ``config``
    with that run's own values: ``seed`` (``seed + i % num_seeds``), the swept values of
    its configuration, ``"run": i`` and ``"configuration"`` (its label, e.g.
    ``"learning_rate=0.001"``), so the UI can group a sweep by any hyperparameter.

    Each row is logged with ``step`` = the run's ``env_steps`` (``iteration`` without
    it), which W&B draws as its x axis (``_step``); keys are the metric names, every
    numeric value but ``"run"``; None and NaN are left out. W&B wants steps to increase
    within a run: a row at a smaller step than one already logged is dropped by W&B.

    wandb is imported when the logger is made (never by ``import pgjax``); it needs
    wandb>=0.19.10 (``reinit="create_new"``, several runs in one process).

    Args:
        project: the W&B project (None: wandb's default or ``$WANDB_PROJECT``).
        run_name: the name of the run, or the stem of the names of several runs.
        config: the run's settings (a ``config.json`` or ``pgjax.Result.config``); with
            ``"sweep"`` and ``"num_seeds"`` it tells each run its configuration.
        dir: the folder W&B writes its files under (created when missing); None: wandb's
            default (``./wandb``).
        mode: ``"online"``, ``"offline"`` or ``"disabled"``; None: wandb's default
            (``$WANDB_MODE``, else online).
        num_runs: runs of the rows; None: ``num_seeds`` x configurations of ``config``,
            else 1.
        group: the W&B group of the runs (see above).

    Raises:
        ImportError: wandb is missing or too old, naming ``pip install "pgjax-rl[wandb]"``.
        ValueError: ``num_runs`` is not a positive integer or does not match ``config``.
    """

    def __init__(self, project: str | None = None, run_name: str | None = None,
                 config: Mapping[str, Any] | None = None, dir: str | Path | None = None,
                 mode: str | None = None, num_runs: int | None = None, *,
                 group: str | None = None) -> None:
        wandb = _import_wandb()
        config = dict(config or {})
        combos = configurations(config)
        num_seeds = num_seeds_of(config)
        described = len(combos) * num_seeds
        if num_runs is None:
            num_runs = described if config else 1
        self.num_runs = _check_num_runs(num_runs)
        from_config = bool(config.get("sweep")) or "num_seeds" in config
        if from_config and self.num_runs != described:
            raise ValueError(
                f"num_runs={self.num_runs} does not match config: {len(combos)} "
                f"configuration(s) x num_seeds={num_seeds} = {described} runs")
        if self.num_runs > 1 and group is None:
            stem = "-".join(str(config[k]) for k in ("env", "algo") if config.get(k))
            group = run_name or f"{stem or 'pgjax'}-{secrets.token_hex(3)}"
        self.group = group
        if dir is not None:
            Path(dir).mkdir(parents=True, exist_ok=True)
        seed = config.get("seed")
        self._runs: list[Any] = []
        try:
            for i in range(self.num_runs):
                run_config = dict(config)
                if from_config:
                    combo = combos[i // num_seeds]
                    run_config.update(combo)
                    if combo:
                        run_config["configuration"] = config_label(combo)
                    if isinstance(seed, numbers.Integral):
                        run_config["seed"] = int(seed) + i % num_seeds
                run_config["run"] = i
                name = run_name if self.num_runs == 1 else (
                    f"{run_name}-run{i}" if run_name else None)
                self._runs.append(wandb.init(
                    project=project, name=name, group=group, config=json_safe(run_config),
                    dir=None if dir is None else str(dir), mode=mode, reinit="create_new"))
        except BaseException:
            self.close(exit_code=1)
            raise

    @property
    def runs(self) -> tuple[Any, ...]:
        """The ``wandb.Run`` of each pgjax run (empty once closed)."""
        return tuple(self._runs)

    @property
    def closed(self) -> bool:
        """Whether ``close`` was called."""
        return not self._runs

    def log(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """Log a chunk's rows, each run's in order of iteration.

        Args:
            rows: metric rows ``{"run", "iteration", name: value, ...}`` in any order.

        Raises:
            ValueError: the logger is closed, or a row has no valid run or no step (then
                nothing of this call is logged).
        """
        if self.closed:
            raise ValueError("WandbLogger.log: the logger is closed")
        for run, items in _by_run(rows, self.num_runs).items():
            for step, values in items:
                if values:
                    self._runs[run].log(values, step=step)

    def close(self, exit_code: int = 0) -> None:
        """Finish the W&B runs (``exit_code`` 0: finished, else failed); calling it again
        does nothing."""
        runs, self._runs = self._runs, []
        for run in runs:
            run.finish(exit_code=exit_code)

    def __enter__(self) -> WandbLogger:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close(exit_code=0 if exc_type is None else 1)

    def __repr__(self) -> str:
        return f"WandbLogger(num_runs={self.num_runs}, group={self.group!r})"


_MOVED = {"plot_runs": "pgjax.plotting", "X_AXES": "pgjax.plotting",
          "configurations": "pgjax.spec", "config_label": "pgjax.spec"}


def __getattr__(name: str) -> Any:
    """Names that moved out of this module (it only logs now) are still found here."""
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["TensorBoardLogger", "WandbLogger"]
