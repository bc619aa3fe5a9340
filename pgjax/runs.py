"""Run folders that survive: metrics appended after every chunk, orbax checkpoints of the
whole training carry, exact resume, Ctrl-C at a chunk boundary, and a report when a run
goes non-finite.

A run folder (``pgjax.train(out=DIR)``, ``pgjax train --out DIR``) holds::

    config.json      the settings (pgjax.train(**config) reproduces the run)
    metrics.jsonl    one row per run and iteration, appended (and flushed) after each chunk
    metrics.csv      the same rows as CSV
    progress.jsonl   one row per chunk: iterations done, env steps, wall seconds, steps/s
    checkpoints/     orbax checkpoints: <iteration>/ with the carry, the metrics so far and
                     their description; the last ``keep_checkpoints`` are kept
    policy/          the final policy of each run (see ``pgjax.policies``)
    summary.json     status ("complete", "interrupted" or "diverged") and the results

A checkpoint holds the whole ``TrainCarry`` (learner state with optimiser state and
normaliser statistics, environment states, iteration, step count, PRNG key), so a resumed
run continues bitwise as the uninterrupted run would have: iteration ``i`` always draws
from ``fold_in(run_key, i)`` and the resumed run reuses the compiled chunk length.
Checkpoints are written by orbax into a temporary folder and renamed when complete; a
folder left by a write that was cut off is never the one restored.
"""

from __future__ import annotations

import contextlib
import datetime
import os
import shutil
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.distributed import is_primary, multiprocess, to_host
from pgjax.trainer import (
    BatchedTrainer,
    Chunk,
    DriveHooks,
    NonFinite,
    Resume,
    Trainer,
)
from pgjax.writers import (
    csv_text,
    json_safe,
    jsonl_text,
    metrics_rows,
    read_jsonl,
    write_csv,
    write_json,
    write_jsonl,
)

CHECKPOINT_FORMAT = 1
RUN_FILES = ("config.json", "metrics.jsonl", "metrics.csv", "progress.jsonl", "summary.json",
             "checkpoints", "policy")


class MetricLogger(Protocol):
    """Where metric rows go besides the run folder's files (TensorBoard, wandb)."""

    def log(self, rows: Sequence[Mapping[str, Any]]) -> None: ...

    def close(self) -> None: ...


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped training at a chunk boundary after writing a checkpoint.

    Attributes:
        iteration: iterations done (and checkpointed).
        run_dir: the run folder; ``pgjax.train(resume=run_dir)`` continues it.
    """

    def __init__(self, iteration: int, run_dir: Path):
        super().__init__(f"training interrupted after iteration {iteration}; the run folder "
                         f"{str(run_dir)!r} holds a checkpoint: resume with "
                         f"pgjax.train(resume={str(run_dir)!r}) or pgjax train --resume "
                         f"{run_dir}")
        self.iteration = iteration
        self.run_dir = run_dir


# The clock unique_run_dir reads; a module attribute so tests can freeze it.
_clock: Callable[[], datetime.datetime] = datetime.datetime.now


def unique_run_dir(root: str | Path, stem: str) -> Path:
    """Create and return a new folder ``root/<stem>-<YYYYmmdd-HHMMSS>-<microseconds>``.

    It is never an existing folder: when the name is taken (two runs started in the same
    microsecond, or a folder made by hand), ``-2``, ``-3``, ... is appended.

    Args:
        root: the parent folder, created when missing.
        stem: the start of the name, e.g. ``"CartPole-v1-ppo"``; no path separators.

    Returns:
        The new, empty folder.

    Raises:
        ValueError: ``stem`` is empty or holds a path separator.
    """
    seps = [s for s in (os.sep, os.altsep, "/") if s]
    if not stem or stem in (".", "..") or any(s in stem for s in seps):
        raise ValueError(f"stem={stem!r} must be a non-empty folder name without {seps}")
    now = _clock()
    base = Path(root) / f"{stem}-{now:%Y%m%d-%H%M%S}-{now.microsecond:06d}"
    for n in range(1, 10_000):
        path = base if n == 1 else base.with_name(f"{base.name}-{n}")
        try:
            path.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"could not find a free folder name like {str(base)!r}-N")


def holds_run(path: Path) -> bool:
    """Whether ``path`` holds any file of a run folder."""
    return path.is_dir() and any((path / name).exists() for name in RUN_FILES)


REPLACED = ".replaced"  # in a new run folder: where the run it replaced was moved


def check_run_dir(path: str | Path, overwrite: bool = False) -> None:
    """Refuse a folder that a new run cannot take: a file, or a folder that holds a run
    unless ``overwrite``; nothing is written (every process of a several-process run asks
    this before process 0 prepares the folder).

    Raises:
        ValueError: naming the folder and what to do instead.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"out={str(path)!r} is a file, not a folder")
    if holds_run(path) and not overwrite:
        raise ValueError(f"out={str(path)!r} already holds a run; choose another folder, "
                         "resume it (resume=... / --resume) or pass overwrite=True "
                         "(--overwrite)")


def prepare_run_dir(path: str | Path, overwrite: bool = False) -> tuple[Path, Path | None]:
    """Make ``path`` ready for a new run, before anything is written.

    A folder that holds a run is refused unless ``overwrite``; then the old run is moved
    aside to a sibling ``<name>.replaced-<time>`` first (so a new run that is interrupted
    never sits beside the old one's files), and ``discard_replaced`` removes it once the
    new run has completed (resumed or not; the new folder's ``.replaced`` file says where
    it is).

    Returns:
        ``(path, moved_to)``; ``moved_to`` is ``None`` when nothing was moved.

    Raises:
        ValueError: ``path`` holds a run and ``overwrite`` is false, or is a file.
    """
    path = Path(path)
    check_run_dir(path, overwrite)
    moved = None
    if holds_run(path):
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
        moved = path.with_name(f"{path.name}.replaced-{stamp}")
        try:
            path.rename(moved)
        except OSError as exc:
            raise OSError(f"could not move the old run {str(path)!r} aside: {exc}") from exc
    path.mkdir(parents=True, exist_ok=True)
    if moved is not None:
        (path / REPLACED).write_text(str(moved.resolve()) + "\n")
    return path, moved


def discard_replaced(path: Path) -> None:
    """Remove the old run that ``prepare_run_dir`` moved aside for the run in ``path``
    (called when that run has completed)."""
    marker = path / REPLACED
    if not marker.is_file():
        return
    moved = Path(marker.read_text().strip())
    if moved.name.startswith(f"{path.name}.replaced-") and moved.is_dir():
        shutil.rmtree(moved, ignore_errors=True)
    marker.unlink()


def append_text(path: Path, text: str) -> None:
    """Append ``text`` to ``path`` and flush it to disk; on any failure (a full disk, an
    interrupt) the file is cut back to what it held before, so it stays valid.

    Raises:
        OSError: naming the file.
    """
    size = path.stat().st_size if path.exists() else 0
    try:
        with open(path, "a", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except BaseException as exc:
        with contextlib.suppress(OSError), open(path, "r+b") as f:
            f.truncate(size)
        if isinstance(exc, OSError):
            raise OSError(f"could not write {str(path)!r}: {exc}") from exc
        raise


# --------------------------------------------------------------------------- checkpoints


def _is_key(x: Any) -> bool:
    return hasattr(x, "dtype") and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _flat(tree: Any) -> tuple[list[str], list[Any]]:
    pairs = jax.tree_util.tree_flatten_with_path(tree)[0]
    return [jax.tree_util.keystr(p) for p, _ in pairs], [x for _, x in pairs]


def _manager(path: Path, keep: int | None = None) -> Any:
    import orbax.checkpoint as ocp

    me = jax.process_index()  # one process writes (process 0) or reads (each its own)
    several = {"multiprocessing_options": ocp.options.MultiprocessingOptions(
        primary_host=me, active_processes={me})} if multiprocess() else {}
    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                           enable_async_checkpointing=False, **several)
    return ocp.CheckpointManager(path.absolute(), options=options, item_names=("arrays", "meta"))


def save_checkpoint(folder: Path, carry: Any, metrics: Mapping[str, np.ndarray],
                    meta: Mapping[str, Any], keep: int | None = None) -> Path:
    """Write the carry and the metrics so far as checkpoint ``meta["iteration"]``.

    PRNG keys are stored as their key data (and the implementation's name). orbax writes a
    temporary folder and renames it when complete.

    Returns:
        The checkpoint's folder.
    """
    import orbax.checkpoint as ocp

    names, leaves = _flat(carry)
    arrays: dict[str, Any] = {}
    keys: dict[str, str] = {}  # leaf index -> PRNG implementation
    for i, leaf in enumerate(leaves):
        if _is_key(leaf):
            keys[str(i)] = str(jax.random.key_impl(leaf))
            leaf = jax.random.key_data(leaf)
        arrays[f"carry_{i:04d}"] = np.asarray(leaf)
    metric_names = list(metrics)
    for i, name in enumerate(metric_names):
        arrays[f"metric_{i:04d}"] = np.asarray(metrics[name])
    step = int(meta["iteration"])
    info = {**dict(meta), "format": CHECKPOINT_FORMAT, "carry_paths": names,
            "key_leaves": keys, "metric_names": metric_names,
            "carry_shapes": [list(np.shape(arrays[f"carry_{i:04d}"])) for i in range(len(names))],
            "metric_shapes": [list(np.shape(metrics[n])) for n in metric_names],
            "metric_dtypes": [str(np.asarray(metrics[n]).dtype) for n in metric_names]}
    manager = _manager(folder, keep)
    try:
        manager.save(step, args=ocp.args.Composite(arrays=ocp.args.StandardSave(arrays),
                                                   meta=ocp.args.JsonSave(json_safe(info))),
                     force=True)
        manager.wait_until_finished()
    finally:
        manager.close()
    return folder / str(step)


def checkpoint_steps(folder: Path) -> list[int]:
    """Iterations of the complete checkpoints in ``folder``, oldest first (folders left by
    a write that was cut off, which orbax names ``*.orbax-checkpoint-tmp-*``, and step
    folders without orbax's metadata are not complete)."""
    if not folder.is_dir():
        return []
    steps = []
    for child in folder.iterdir():
        if child.is_dir() and child.name.isdigit() and (child / "_CHECKPOINT_METADATA").exists() \
                and (child / "meta").exists() and (child / "arrays").exists():
            steps.append(int(child.name))
    return sorted(steps)


def load_checkpoint(folder: Path, abstract_carry: Any, step: int | None = None
                    ) -> tuple[Any, dict[str, np.ndarray], dict[str, Any], int]:
    """Restore the newest loadable checkpoint (or checkpoint ``step``) into the structure
    of ``abstract_carry`` (``jax.eval_shape`` of the trainer's ``init``).

    A checkpoint that cannot be read (cut off, damaged) is skipped for the one before it.

    Returns:
        ``(carry, metrics, meta, step)``; ``meta["skipped_steps"]`` lists the newer
        checkpoints that could not be read.

    Raises:
        ValueError: no checkpoint can be read, or the checkpoint's carry does not fit this
            run (``CheckpointMismatchError``: another algorithm, environment or shape).
    """
    import orbax.checkpoint as ocp

    steps = checkpoint_steps(folder) if step is None else [int(step)]
    if not steps:
        raise ValueError(f"{str(folder)!r} holds no complete checkpoint")
    names, leaves = _flat(abstract_carry)
    errors = []
    for s in reversed(steps):
        manager = _manager(folder)
        try:
            meta = manager.restore(s, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
            _check_fits(meta, names, leaves, folder / str(s))
            target = {f"carry_{i:04d}": np.zeros(shape, _stored_dtype(leaf))
                      for i, (shape, leaf) in enumerate(
                          zip(meta["carry_shapes"], leaves, strict=True))}
            for i, (shape, dtype) in enumerate(zip(meta["metric_shapes"],
                                                   meta["metric_dtypes"], strict=True)):
                target[f"metric_{i:04d}"] = np.zeros(tuple(shape), np.dtype(dtype))
            restored = manager.restore(s, args=ocp.args.Composite(
                arrays=ocp.args.StandardRestore(target)))
        except CheckpointMismatchError:
            raise
        except Exception as exc:  # a damaged checkpoint: try the one before
            errors.append(f"{s}: {type(exc).__name__}: {exc}")
            continue
        finally:
            manager.close()
        arrays = restored.arrays
        out_leaves = []
        for i, leaf in enumerate(leaves):
            value = np.asarray(arrays[f"carry_{i:04d}"])
            if _is_key(leaf):
                out_leaves.append(jax.random.wrap_key_data(
                    jnp.asarray(value), impl=meta["key_leaves"][str(i)]))
            else:
                out_leaves.append(jnp.asarray(value))
        carry = jax.tree.unflatten(jax.tree.structure(abstract_carry), out_leaves)
        metrics = {name: np.asarray(arrays[f"metric_{i:04d}"])
                   for i, name in enumerate(meta["metric_names"])}
        return carry, metrics, {**dict(meta), "skipped_steps": [t for t in steps if t > s]}, s
    raise ValueError(f"no checkpoint in {str(folder)!r} could be read: " + "; ".join(errors))


def _stored_dtype(leaf: Any) -> Any:
    return np.uint32 if _is_key(leaf) else np.dtype(leaf.dtype)


class CheckpointMismatchError(ValueError):
    """A readable checkpoint whose carry does not fit the run being resumed."""


def _check_fits(meta: Mapping[str, Any], names: list[str], leaves: list[Any],
                where: Path) -> None:
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointMismatchError(
            f"checkpoint {str(where)!r} has format {meta.get('format')!r}; this pgjax reads "
            f"format {CHECKPOINT_FORMAT}")
    stored = meta["carry_paths"]
    if list(stored) != names:
        raise CheckpointMismatchError(
            f"checkpoint {str(where)!r} holds the state of another learner ({len(stored)} "
            f"arrays, not {len(names)}): it does not fit this run")
    for name, shape, leaf in zip(names, meta["carry_shapes"], leaves, strict=True):
        want = list(jax.eval_shape(jax.random.key_data, leaf).shape) if _is_key(leaf) \
            else list(leaf.shape)
        if list(shape) != want:
            raise CheckpointMismatchError(
                f"checkpoint {str(where)!r}: {name} has shape {tuple(shape)}, this run's has "
                f"{tuple(want)}: it does not fit this run")


# --------------------------------------------------------------------------- Ctrl-C


class InterruptFlag:
    """SIGINT while training: the first Ctrl-C asks for a checkpoint at the next chunk
    boundary, a second one raises ``KeyboardInterrupt`` at once. Installed only in the
    main thread; elsewhere it is never set."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None
        self._installed = False

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\npgjax: interrupted: a checkpoint is written at the end of this chunk "
              "(Ctrl-C again to stop at once)", file=sys.stderr, flush=True)

    @contextlib.contextmanager
    def installed(self) -> Iterator[InterruptFlag]:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
            self._installed = True
        try:
            yield self
        finally:
            if self._installed:
                signal.signal(signal.SIGINT, self._previous)
                self._installed = False


# --------------------------------------------------------------------------- the folder


class RunFolder(DriveHooks):
    """The files of one run, written between compiled chunks (``drive``'s hooks).

    Args:
        path: the run folder (created by ``prepare_run_dir`` or resumed).
        program: the trainer being driven.
        steps_per_iteration: environment steps per iteration of one run.
        checkpoint_every: iterations between checkpoints (at chunk boundaries); the end of
            the run and an interrupt always write one.
        keep_checkpoints: how many checkpoints to keep.
        meta: what every checkpoint records besides the carry (settings, chunk length).
        loggers: where the rows go besides the files.
        interrupt: the SIGINT flag to obey at chunk boundaries.
    """

    writes_checkpoints = True

    def __init__(self, path: Path, program: Trainer | BatchedTrainer, steps_per_iteration: int,
                 checkpoint_every: int, keep_checkpoints: int, meta: Mapping[str, Any],
                 loggers: Sequence[MetricLogger] = (), interrupt: InterruptFlag | None = None):
        self.path = Path(path)
        self.program = program
        self.steps_per_iteration = int(steps_per_iteration)
        self.checkpoint_every = int(checkpoint_every)
        self.keep = int(keep_checkpoints)
        self.meta = dict(meta)
        self.loggers = list(loggers)
        self.interrupt = interrupt
        self.metrics: list[dict[str, np.ndarray]] = []
        self.last_saved = 0
        self.csv_keys: list[str] | None = None
        self.last_checkpoint: Path | None = None
        self.primary = is_primary()  # only process 0 writes

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    def start(self, resume: Resume | None, last_checkpoint: Path | None = None) -> None:
        """Begin the metric files: empty for a new run; for a resumed one, exactly the
        rows of the checkpoint's iterations (rows written after it are dropped)."""
        jsonl, csv_path = self.path / "metrics.jsonl", self.path / "metrics.csv"
        if resume is not None:
            self.metrics = [dict(resume.metrics)] if resume.metrics else []
            self.last_saved = resume.done
            self.last_checkpoint = last_checkpoint
        if not self.primary:
            return
        if resume is None:
            for p in (jsonl, csv_path, self.path / "progress.jsonl"):
                if p.exists():
                    p.unlink()
            return
        rows = []
        axis = self.program.time_axis
        for first in range(0, resume.done, resume.chunk):  # the rows as the chunks wrote them
            part = {k: np.take(v, np.arange(first, min(first + resume.chunk, resume.done)),
                               axis=axis) for k, v in resume.metrics.items()}
            rows += self._rows(part, first)
        write_jsonl(jsonl, rows)
        if rows:
            write_csv(csv_path, rows)
            self.csv_keys = list(rows[0])
        elif csv_path.exists():
            csv_path.unlink()
        progress_file = self.path / "progress.jsonl"
        progress = [r for r in (read_jsonl(progress_file) if progress_file.exists() else [])
                    if int(r.get("iteration", 0)) <= resume.done]
        write_jsonl(self.path / "progress.jsonl", progress)

    def _rows(self, metrics: Mapping[str, np.ndarray], start: int) -> list[dict[str, Any]]:
        return metrics_rows(metrics, self.steps_per_iteration, first_iteration=start)

    def _append(self, rows: list[dict[str, Any]], progress: Mapping[str, Any] | None) -> None:
        if not self.primary:
            return
        if rows:
            append_text(self.path / "metrics.jsonl", jsonl_text(rows))
            csv_path = self.path / "metrics.csv"
            if self.csv_keys is None or not csv_path.exists():
                self.csv_keys = list(rows[0])
                append_text(csv_path, csv_text(rows, self.csv_keys, header=True))
            else:
                append_text(csv_path, csv_text(rows, self.csv_keys, header=False))
        if progress is not None:
            append_text(self.path / "progress.jsonl", jsonl_text([progress]))
        for logger in self.loggers:
            logger.log(rows)

    def chunk(self, chunk: Chunk) -> None:
        self.metrics.append(chunk.metrics)
        p = chunk.progress
        self._append(self._rows(chunk.metrics, chunk.start),
                     {"iteration": chunk.done, "env_steps": p.env_steps,
                      "elapsed_s": round(p.elapsed_s, 6), "steps_per_s": round(p.steps_per_s, 3)})
        end = chunk.done >= self.program.num_iterations
        asked = self.interrupt is not None and self.interrupt.requested
        if multiprocess():  # every process stops at the same boundary
            from jax.experimental import multihost_utils

            asked = bool(np.any(multihost_utils.process_allgather(np.int32(asked))))
        if end or asked or chunk.done - self.last_saved >= self.checkpoint_every:
            self.save(chunk)
        if asked and not end:
            self.write_summary({"status": "interrupted", "iterations_done": chunk.done,
                                "iterations": self.program.num_iterations,
                                "checkpoint": str(self.last_checkpoint)})
            raise TrainingInterrupted(chunk.done, self.path)

    def save(self, chunk: Chunk) -> None:
        axis = self.program.time_axis
        metrics = {k: np.concatenate([m[k] for m in self.metrics], axis=axis)
                   for k in self.metrics[0]}
        meta = {**self.meta, "iteration": chunk.done, "elapsed_s": chunk.progress.elapsed_s}
        carry = to_host(chunk.carry)  # every process takes part in gathering it
        if self.primary:
            save_checkpoint(self.checkpoints, carry, metrics, meta, self.keep)
        self.last_checkpoint = self.checkpoints / str(chunk.done)
        self.last_saved = chunk.done

    def nonfinite(self, chunk: Chunk, report: NonFinite) -> str | None:
        keep = report.iteration - chunk.start
        axis = self.program.time_axis
        head = {k: np.take(v, np.arange(keep), axis=axis) for k, v in chunk.metrics.items()}
        self._append(self._rows(head, chunk.start), None)
        where = str(self.last_checkpoint) if self.last_checkpoint is not None else None
        self.write_summary({"status": "diverged", "iteration": report.iteration,
                            "metric": report.metric, "run": report.run,
                            "last_good_checkpoint": where})
        return where

    def write_summary(self, summary: Mapping[str, Any]) -> None:
        if self.primary:
            write_json(self.path / "summary.json", summary)

    def close(self) -> None:
        for logger in self.loggers:
            logger.close()


def recent_mean(curves: np.ndarray, count: int = 10) -> float | None:
    """Mean over runs of the last ``count`` finite values of each curve ``[..., iters]``.

    Iterations in which no episode ended are NaN (long episodes leave many); runs without
    any finished episode are left out, and ``None`` comes back only if no run has one.
    """
    rows = curves.reshape(-1, curves.shape[-1])
    means = [row[np.isfinite(row)][-count:].mean() for row in rows if np.isfinite(row).any()]
    return float(np.mean(means)) if means else None


def _mean(x: np.ndarray) -> float | None:
    return float(np.mean(x)) if x.size else None


def config_labels(combos: Sequence[Mapping[str, float]], algo: str) -> list[str]:
    """``"learning_rate=0.001, gamma=0.99"`` per configuration (``algo`` without a sweep)."""
    from pgjax.spec import config_label

    return [config_label(c) or algo for c in combos]


def complete_summary(eval_returns: np.ndarray, other_returns: np.ndarray | None,
                     greedy_first: bool, combos: Sequence[Mapping[str, float]],
                     num_seeds: int, algo: str, train_returns: np.ndarray, iterations: int,
                     steps_per_run: int, timing: Mapping[str, Any]) -> dict[str, Any]:
    """The ``summary.json`` of a complete run (the one schema of the library and the CLI).

    Args:
        eval_returns: ``[runs, episodes]`` returns of the final evaluation.
        other_returns: ``[runs, episodes]`` of the other mode (sampled after greedy, or
            the reverse), or ``None`` when it was not evaluated (its fields are null).
        greedy_first: the final evaluation was greedy.
        combos: the configurations; run ``r`` is configuration ``r // num_seeds``.
        algo: the method's name (the label without a sweep).
        train_returns: ``[..., iterations]`` training returns (NaN: no episode ended).
        iterations, steps_per_run, timing: the run's length and ``Result.timing``.
    """
    num_runs = len(combos) * int(num_seeds)
    head = np.asarray(eval_returns).reshape(num_runs, -1)
    second = np.zeros((num_runs, 0)) if other_returns is None else \
        np.asarray(other_returns).reshape(num_runs, -1)
    headline, other = ("greedy", "stochastic") if greedy_first else ("stochastic", "greedy")
    per_run = head.mean(axis=-1) if head.size else np.full(num_runs, np.nan)
    per_run_other = second.mean(axis=-1) if second.size else np.full(num_runs, np.nan)
    per_config = per_run.reshape(len(combos), num_seeds)
    per_config_other = per_run_other.reshape(len(combos), num_seeds)
    configs = []
    for label, combo, r, r2 in zip(config_labels(combos, algo), combos, per_config,
                                   per_config_other, strict=True):
        configs.append({"label": label, "hparams": dict(combo),
                        "eval_mean": _mean(r[np.isfinite(r)]),
                        "eval_std": float(np.std(r)) if np.isfinite(r).all() else None,
                        "eval_per_seed": r.tolist(),
                        f"{other}_eval_mean": _mean(r2[np.isfinite(r2)]),
                        f"{other}_eval_per_seed": r2.tolist()})
    finite = np.isfinite(per_config).all(axis=1)
    best = int(np.argmax(np.where(finite, per_config.mean(axis=1), -np.inf))) \
        if finite.any() else 0
    swept = len(combos) > 1 or bool(combos[0])
    return {
        "status": "complete",
        "eval_mode": headline,
        "eval_mean_return": _mean(per_run[np.isfinite(per_run)]),
        f"{other}_eval_mean_return": _mean(per_run_other[np.isfinite(per_run_other)]),
        "eval_episodes": int(head.shape[-1]),
        "configs": configs,
        "best_config": configs[best] if swept else None,
        "final_train_return": recent_mean(np.atleast_2d(train_returns)),
        "iterations": int(iterations),
        "env_steps_per_run": int(steps_per_run),
        "policy": [f"policy/run-{i}" for i in range(num_runs)],
        **dict(timing),
    }


def read_config_json(file: Path) -> dict[str, Any]:
    """A run folder's ``config.json`` as a dict (the one reader of that file).

    Raises:
        ValueError: it cannot be read or is not a JSON object.
    """
    import json

    try:
        config = json.loads(file.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {str(file)!r}: {exc}") from exc
    if not isinstance(config, dict):
        raise ValueError(f"{str(file)!r} must hold a JSON object")
    return config


def read_run_config(path: str | Path) -> dict[str, Any]:
    """The ``config.json`` of a run folder to resume.

    Raises:
        ValueError: ``path`` is not a run folder (no folder, no or a broken config.json,
            no checkpoint).
    """
    folder = Path(path)
    if not folder.is_dir():
        raise ValueError(f"resume={str(path)!r} is not a run folder: no such folder")
    file = folder / "config.json"
    if not file.is_file():
        raise ValueError(f"resume={str(path)!r} is not a run folder: it has no config.json")
    try:
        config = read_config_json(file)
    except ValueError as exc:
        raise ValueError(f"resume={str(path)!r}: {exc}") from exc
    if not all(k in config for k in ("env", "algo")):
        raise ValueError(f"resume={str(path)!r}: config.json is not a run's configuration")
    if not (folder / "checkpoints").is_dir():
        raise ValueError(f"resume={str(path)!r} has no checkpoints/ folder: it was not "
                         "written by pgjax.train(out=...) or pgjax train")
    return config


class RunRecord(NamedTuple):
    """What a run folder recorded: its ``config.json`` and its metric rows by run."""

    path: Path
    config: dict[str, Any]
    runs: dict[int, list[dict[str, Any]]]  # run -> its rows, by iteration, one per iteration
    metrics: tuple[str, ...]


def read_run_record(run_dir: str | Path) -> RunRecord:
    """The ``config.json`` and ``metrics.jsonl`` of a run folder (plotting's reader).

    Raises:
        ValueError: not a run folder, or a file that cannot be read.
    """
    path = Path(run_dir)
    missing = [name for name in ("config.json", "metrics.jsonl") if not (path / name).is_file()]
    if missing:
        what = "no such folder" if not path.is_dir() else f"no {' or '.join(missing)}"
        raise ValueError(f"{str(path)!r} is not a run folder ({what}); a run folder is "
                         "what `pgjax train --out` writes")
    config = read_config_json(path / "config.json")
    runs: dict[int, dict[int, dict[str, Any]]] = {}
    names: dict[str, None] = {}
    for row in read_jsonl(path / "metrics.jsonl"):
        run, it = row.get("run", 0), row.get("iteration")
        if not isinstance(run, int) or not isinstance(it, int):
            raise ValueError(f"{str(path / 'metrics.jsonl')!r} has a row without an integer "
                             f"run and iteration: {row!r}")
        runs.setdefault(run, {})[it] = row  # a repeated iteration (a resume): the last wins
        names.update(dict.fromkeys(k for k in row if k not in ("run", "iteration")))
    by_run = {r: [rows[i] for i in sorted(rows)] for r, rows in sorted(runs.items())}
    return RunRecord(path, config, by_run, tuple(names))



__all__ = ["RunFolder", "TrainingInterrupted", "checkpoint_steps", "complete_summary",
           "load_checkpoint", "prepare_run_dir", "read_run_config", "save_checkpoint"]
