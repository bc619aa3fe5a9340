"""Metric loggers for TensorBoard and Weights & Biases, and learning curves of run folders.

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

``plot_runs`` draws the learning curves of one or more run folders (mean and band over the
seeds of each configuration) against environment steps or wall time, and
``add_plot_parser``/``cmd_plot`` are the ``pgjax plot`` command.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import math
import numbers
import os
import secrets
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np

from pgjax.types import DependencyError
from pgjax.writers import BANDS, FILLS, PlotData, fill_gaps, json_safe, plot_curves, read_jsonl

X_AXES = ("env_steps", "time")
WANDB_MIN_VERSION = (0, 19, 10)  # the first wandb with reinit="create_new" (runs side by side)
WANDB_INSTALL = 'pip install "pgjax-rl[wandb]"'
# Keys of a metric row that are not metrics: the run index picks the folder / W&B run.
_NOT_LOGGED = ("run",)
# Keys of a metric row that plot_runs does not offer as metrics.
_NOT_PLOTTED = ("run", "iteration")


# --------------------------------------------------------------------------- rows


def _scalar(value: Any) -> float | None:
    """``value`` as a float, or None when it is None, NaN or not a number (a string)."""
    if value is None or isinstance(value, str):
        return None
    if isinstance(value, numbers.Real):
        x = float(value)
    elif hasattr(value, "__array__") and np.ndim(value) == 0:  # a 0-d numpy or JAX array
        arr = np.asarray(value)
        if arr.dtype.kind not in "biuf":
            return None
        x = float(arr)
    else:
        return None
    return None if math.isnan(x) else x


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
        x = _scalar(row.get(key))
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
        iteration = _scalar(row.get("iteration"))
        values = {str(k): x for k, v in row.items()
                  if k not in _NOT_LOGGED and (x := _scalar(v)) is not None}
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


def configurations(config: Mapping[str, Any]) -> list[dict[str, float]]:
    """The configurations of a run's ``config.json``: the grid of its ``sweep``.

    Args:
        config: a run's settings; ``config["sweep"]`` is None or ``{name: [values]}``.

    Returns:
        ``[{name: value}]`` in ``itertools.product`` order (run ``r`` belongs to
        configuration ``r // config["num_seeds"]``); ``[{}]`` without a sweep.

    Raises:
        ValueError: ``sweep`` is not a mapping of non-empty lists of numbers.
    """
    from pgjax.spec import check_sweep, grid

    return grid(check_sweep(config.get("sweep")))


def _num_seeds(config: Mapping[str, Any]) -> int:
    value = config.get("num_seeds", 1)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"num_seeds={value!r} is not allowed: an integer of at least 1")
    return int(value)


def config_label(combo: Mapping[str, float]) -> str:
    """``"learning_rate=0.001, gamma=0.99"`` (``""`` for no sweep), as ``pgjax train``
    labels its configurations."""
    return ", ".join(f"{k}={v:g}" for k, v in combo.items())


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
        num_seeds = _num_seeds(config)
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


# --------------------------------------------------------------------------- run folders


class _RunFolder(NamedTuple):
    path: Path
    config: dict[str, Any]
    runs: dict[int, list[dict[str, Any]]]  # run -> its rows, by iteration, one per iteration
    metrics: tuple[str, ...]


def _read_run(run_dir: str | Path) -> _RunFolder:
    path = Path(run_dir)
    missing = [name for name in ("config.json", "metrics.jsonl") if not (path / name).is_file()]
    if missing:
        what = "no such folder" if not path.is_dir() else f"no {' or '.join(missing)}"
        raise ValueError(f"{str(path)!r} is not a run folder ({what}); a run folder is "
                         "what `pgjax train --out` writes")
    try:
        config = json.loads((path / "config.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {str(path / 'config.json')!r}: {exc}") from exc
    if not isinstance(config, dict):
        raise ValueError(f"{str(path / 'config.json')!r} must hold a JSON object")
    runs: dict[int, dict[int, dict[str, Any]]] = {}
    names: dict[str, None] = {}
    for row in read_jsonl(path / "metrics.jsonl"):
        run, it = row.get("run", 0), row.get("iteration")
        if not isinstance(run, int) or not isinstance(it, int):
            raise ValueError(f"{str(path / 'metrics.jsonl')!r} has a row without an integer "
                             f"run and iteration: {row!r}")
        runs.setdefault(run, {})[it] = row  # a repeated iteration (a resume): the last wins
        names.update(dict.fromkeys(k for k in row if k not in _NOT_PLOTTED))
    by_run = {r: [rows[i] for i in sorted(rows)] for r, rows in sorted(runs.items())}
    return _RunFolder(path, config, by_run, tuple(names))


def _elapsed(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(iterations[K], elapsed_s[K])`` knots of a run's clock, starting at ``(0, 0)``."""
    file = path / "progress.jsonl"
    if not file.is_file():
        raise ValueError(f"{str(path)!r} has no progress.jsonl, so no wall times; plot it "
                         "with x='env_steps'")
    knots: dict[float, float] = {0.0: 0.0}
    for row in read_jsonl(file):
        it, t = _scalar(row.get("iteration")), _scalar(row.get("elapsed_s"))
        if it is not None and t is not None:
            knots[it] = t  # a repeated iteration (a resume): the last wins
    its = np.array(sorted(knots), np.float64)
    times = np.maximum.accumulate(np.array([knots[i] for i in sorted(knots)], np.float64))
    return its, times


def _folder_curves(run: _RunFolder, label: str, x: str, metric: str, fill: str
                   ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """label -> ``(x[N], y[seeds, N])`` for each configuration of one run folder."""
    combos = configurations(run.config)
    num_seeds = _num_seeds(run.config)
    for r in run.runs:
        if not 0 <= r < len(combos) * num_seeds:
            raise ValueError(
                f"{str(run.path / 'metrics.jsonl')!r} has run {r}, but config.json describes "
                f"{len(combos)} configuration(s) x {num_seeds} seed(s)")
    knots = _elapsed(run.path) if x == "time" else None
    out = {}
    for c, combo in enumerate(combos):
        members = [r for r in run.runs if r // num_seeds == c]
        if not members:
            continue
        iterations = sorted({row["iteration"] for r in members for row in run.runs[r]})
        column = {it: j for j, it in enumerate(iterations)}
        y = np.full((len(members), len(iterations)), np.nan)
        steps = np.full_like(y, np.nan)
        for m, r in enumerate(members):
            rows = run.runs[r]
            cols = [column[row["iteration"]] for row in rows]
            values = np.array([_scalar(row.get(metric)) for row in rows], np.float64)
            # Carried forward over the run's own rows only, never past its last row.
            y[m, cols] = fill_gaps(values) if fill == "carry" else values
            steps[m, cols] = np.array([_scalar(row.get("env_steps")) for row in rows],
                                      np.float64)
        if knots is not None:
            its = np.asarray(iterations, np.float64)
            xs = np.interp(its, *knots)
            xs[its > knots[0][-1]] = np.nan  # after the last chunk on record: no time known
        else:
            if np.isnan(steps).all():
                raise ValueError(f"{str(run.path / 'metrics.jsonl')!r} has no env_steps "
                                 "metric; plot it with x='time'")
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN column
                xs = np.nanmean(steps, axis=0)
        keep = np.isfinite(xs)
        name = f"{label}: {config_label(combo)}" if combo else label
        out[name] = (xs[keep], y[:, keep])
    return out


def plot_runs(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    x: str = "env_steps",
    metric: str = "episode_return",
    band: str = "std",
    *,
    fill: str = "carry",
    title: str | None = None,
) -> PlotData:
    """Learning curves of run folders: per configuration, the mean over its seeds and a band.

    Each folder (what ``pgjax train --out`` writes: ``config.json``, ``metrics.jsonl``
    and, for ``x="time"``, ``progress.jsonl``) gives one curve per configuration of its
    sweep (one without a sweep), labelled with the folder's name plus, when swept, the
    configuration's values (``"runA: learning_rate=0.001"``). A curve is drawn over the
    iterations of its seeds: at each iteration the centre and band over the seeds (see
    ``pgjax.writers.curve_stats``) at

    * ``x="env_steps"``: the mean over the seeds of their ``env_steps`` at that iteration;
    * ``x="time"``: the training wall time of that iteration, interpolated linearly
      between the chunk rows of ``progress.jsonl`` (``iteration`` -> ``elapsed_s``, from
      ``(0, 0)``); iterations after the last chunk row are left out.

    Args:
        run_dirs: the run folders, one or more.
        out: the image (its suffix picks the format, ``.png``), replaced atomically.
        x: ``"env_steps"`` or ``"time"``.
        metric: the metric of ``metrics.jsonl`` drawn (``"episode_return"``, ``"loss"``,
            ...).
        band: ``"std"`` (mean +-1 standard deviation of the seeds), ``"sem"`` (mean +-1
            standard error) or ``"quantile"`` (median, 10th-90th percentile).
        fill: ``"carry"`` (a seed's None values, e.g. iterations where no episode ended,
            take its last value; never past its last row) or ``"none"`` (gaps stay).
        title: the title; None: ``"<algo> on <env>"`` of the folders.

    Returns:
        The ``pgjax.writers.PlotData`` drawn; ``curves[k].x`` is ``[N]``, ``center``,
        ``low`` and ``high`` are ``[N]`` (no band for one seed).

    Raises:
        ValueError: no folders; a folder is not a run (no ``config.json`` or
            ``metrics.jsonl``); ``metric`` is not in a folder's metrics (the available
            ones are listed); an unknown ``x``, ``band`` or ``fill``; ``x="time"`` without
            ``progress.jsonl``.
    """
    if x not in X_AXES:
        raise ValueError(f"x={x!r} is not one of {list(X_AXES)}")
    if band not in BANDS:
        raise ValueError(f"band={band!r} is not one of {list(BANDS)}")
    if fill not in FILLS:
        raise ValueError(f"fill={fill!r} is not one of {list(FILLS)}")
    if isinstance(run_dirs, (str, Path)):
        run_dirs = [run_dirs]
    if not run_dirs:
        raise ValueError("run_dirs is empty: name at least one run folder")
    folders = [_read_run(d) for d in run_dirs]
    for folder in folders:
        if metric not in folder.metrics:
            raise ValueError(f"metric={metric!r} is not in {str(folder.path / 'metrics.jsonl')!r}"
                             f"; available: {', '.join(sorted(folder.metrics)) or 'none'}")
    names = [f.path.resolve().name or str(f.path) for f in folders]
    curves: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for folder, name in zip(folders, names, strict=True):
        label = name if names.count(name) == 1 else str(folder.path)
        for key, curve in _folder_curves(folder, label, x, metric, fill).items():
            while key in curves:  # the same folder named twice
                key += " (again)"
            curves[key] = curve
    if title is None:
        seen = dict.fromkeys(f"{f.config['algo']} on {f.config['env']}" for f in folders
                             if f.config.get("algo") and f.config.get("env"))
        title = "; ".join(seen)
    spread = {"std": "mean +- 1 std", "sem": "mean +- 1 s.e.m.",
              "quantile": "median, 10-90% quantiles"}[band]
    ylabel = f"{metric}\n({spread} over seeds" + \
        ("; gaps carried forward)" if fill == "carry" else ")")
    xlabel = "environment steps" if x == "env_steps" else "training wall time (s)"
    return plot_curves(out, curves, xlabel, ylabel, title=title, band=band)


# --------------------------------------------------------------------------- CLI


def add_plot_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]
                    ) -> argparse.ArgumentParser:
    """Add ``pgjax plot RUN_DIR [RUN_DIR ...] --out FILE [--x env_steps|time] [--metric NAME]
    [--band std|sem|quantile] [--fill carry|none]`` to the ``pgjax`` command's subparsers.

    Args:
        subparsers: what ``parser.add_subparsers()`` returned.

    Returns:
        The ``plot`` parser; its default ``fn`` is ``cmd_plot``.
    """
    plot = subparsers.add_parser(
        "plot", help="plot the learning curves of run folders (mean and band over seeds)",
        description="Plot learning curves of run folders written by `pgjax train --out`: "
                    "one curve per folder and configuration, the mean (median for "
                    "--band quantile) over its seeds with a band.")
    plot.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folders")
    plot.add_argument("--out", required=True, metavar="FILE",
                      help="the image to write (.png, .pdf, .svg); folders are created")
    plot.add_argument("--x", default="env_steps", choices=X_AXES,
                      help="x axis: environment steps or training wall time (default "
                           "env_steps)")
    plot.add_argument("--metric", default="episode_return",
                      help="the metric of metrics.jsonl to plot (default episode_return)")
    plot.add_argument("--band", default="std", choices=BANDS,
                      help="band over seeds: +-1 std, +-1 standard error, or 10-90%% "
                           "quantiles around the median (default std)")
    plot.add_argument("--fill", default="carry", choices=FILLS,
                      help="carry a seed's last value over its empty iterations (default) "
                           "or leave gaps")
    plot.set_defaults(fn=cmd_plot)
    return plot


def cmd_plot(args: argparse.Namespace) -> int:
    """Run ``pgjax plot``: write the figure and print what was drawn.

    Returns:
        0.

    Raises:
        ValueError: bad folders or options (see ``plot_runs``), or an unwritable ``--out``.
    """
    out = Path(args.out)
    made = [p for p in (out.parent, *out.parent.parents) if not p.exists()]  # deepest first
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        data = plot_runs(args.run_dirs, out, x=args.x, metric=args.metric, band=args.band,
                         fill=args.fill)
    except BaseException as exc:
        for folder in made:  # a refused plot leaves no empty folders behind
            with contextlib.suppress(OSError):
                folder.rmdir()
        if isinstance(exc, OSError):
            raise ValueError(f"--out {str(out)!r}: {exc}") from exc
        raise
    labels = "; ".join(c.label for c in data.curves)
    print(f"pgjax: wrote {data.path}: {args.metric} against {data.xlabel}, "
          f"{len(data.curves)} curve(s): {labels}", file=sys.stdout)
    return 0


__all__ = [
    "X_AXES",
    "TensorBoardLogger",
    "WandbLogger",
    "add_plot_parser",
    "cmd_plot",
    "config_label",
    "configurations",
    "plot_runs",
]
