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
from pgjax.integrity import (
    LOCK_FILE,
    FolderLock,
    IntegrityError,
    has_manifest,
    no_links,
    plain_name,
    verify_manifest,
    write_manifest,
)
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


RUN_MARKER = ".pgjax-run"  # written first into every folder a run takes
REPLACED = ".replaced"  # in a new run folder: the name of the old run moved aside for it
# The longest path a checkpoint write adds below a run folder (orbax's temporary step
# folder, its array store and a data file), with room to spare; ``check_path_fits`` keeps
# the folder's own path short enough for it.
CHECKPOINT_PATH_ROOM = 240


def holds_run(path: Path) -> bool:
    """Whether ``path`` holds any file of a run folder (or pgjax's marker)."""
    return path.is_dir() and any((path / name).exists() or (path / name).is_symlink()
                                 for name in (*RUN_FILES, RUN_MARKER))


def _contents(path: Path) -> list[str]:
    """The names in ``path`` besides the lock and a marker being written by the run that
    is taking the folder right now (its lock then refuses this one)."""
    def ours(name: str) -> bool:
        return name == LOCK_FILE or (name.startswith(f".{RUN_MARKER}.") and name.endswith(".tmp"))

    return sorted(p.name for p in path.iterdir() if not ours(p.name))


def _listing(names: Sequence[str]) -> str:
    return ", ".join(names[:6]) + (f" and {len(names) - 6} more" if len(names) > 6 else "")


def check_path_fits(path: Path, what: str) -> None:
    """Refuse a run folder whose path, or any part of it, is longer than the file system
    takes once a checkpoint's deepest file is added below it.

    Raises:
        ValueError: naming the setting, the length and the limit.
    """
    full = Path(os.path.abspath(path))
    name_max, path_max = 255, 4096
    for parent in full.parents:  # the nearest folder that exists answers for its disk
        try:
            if parent.is_dir():
                name_max = os.pathconf(parent, "PC_NAME_MAX")
                path_max = os.pathconf(parent, "PC_PATH_MAX")
                break
        except (OSError, ValueError):
            continue
    for part in full.parts:
        if len(os.fsencode(part)) > name_max:
            raise ValueError(f"{what}: the folder name {part[:40]!r}... has "
                             f"{len(os.fsencode(part))} bytes; this file system allows "
                             f"{name_max}")
    room = path_max - CHECKPOINT_PATH_ROOM
    if len(os.fsencode(str(full))) > room:
        raise ValueError(f"{what}: the folder's path has {len(os.fsencode(str(full)))} bytes;"
                         f" its checkpoints need it to have at most {room} (the system's "
                         f"limit {path_max} less {CHECKPOINT_PATH_ROOM} for the files below "
                         "it): choose a shorter path")


def check_run_dir(path: str | Path, overwrite: bool = False) -> None:
    """Refuse a folder that a new run cannot take, writing nothing (every process of a
    several-process run asks this before process 0 takes the folder): a file, a path too
    long for the checkpoints, a folder that holds a run unless ``overwrite``, a folder that
    holds anything else (even with ``overwrite``: only a folder a pgjax run marked is ever
    moved aside).

    Raises:
        ValueError: naming the folder, what is in it and what to do instead.
    """
    path = Path(path)
    what = f"out={str(path)!r}"
    check_path_fits(path, what)
    if path.is_symlink():
        raise ValueError(f"{what} is a symbolic link: give the real folder")
    for parent in (path, *path.parents):
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                where = "is a file" if parent == path else f"is inside {str(parent)!r}, a file"
                raise ValueError(f"{what} {where}, not a folder")
            break
    if not path.is_dir():
        return
    names = _contents(path)
    if not names:
        return
    if (path / RUN_MARKER).is_file() and not (path / RUN_MARKER).is_symlink():
        if not overwrite:
            raise ValueError(f"{what} already holds a run; choose another folder, resume it "
                             "(resume=... / --resume) or pass overwrite=True (--overwrite)")
        return
    kind = "files of a run written before pgjax marked its run folders, or of something " \
        "else" if holds_run(path) else "files that are not a pgjax run's"
    raise ValueError(f"{what} is not empty: it holds {kind} ({_listing(names)}); "
                     f"--overwrite moves aside only a folder a pgjax run marked ({RUN_MARKER})"
                     ", so move or remove these yourself, or choose another folder")


class TakenFolder(NamedTuple):
    """A run folder taken by ``take_run_dir``: its path, where the old run went (or
    ``None``) and the lock held while the run writes it."""

    path: Path
    moved: Path | None
    lock: FolderLock


def take_run_dir(path: str | Path, overwrite: bool = False) -> TakenFolder:
    """Take ``path`` for a new run, before anything else is written: create it, lock it,
    check it under the lock, move an old run aside when ``overwrite``, and write
    ``.pgjax-run`` first.

    A run that ``overwrite`` replaces is moved to a sibling ``<name>.replaced-<time>`` (so a
    new run that is interrupted never sits beside the old one's files) and
    ``discard_replaced`` removes it once the new run has completed in this process.

    Returns:
        The ``TakenFolder``; release its ``lock`` when the run ends.

    Raises:
        ValueError: as ``check_run_dir``, or another run holds the folder
            (``FolderBusyError``), or it cannot be created or written (naming the reason).
    """
    path = Path(path)
    what = f"out={str(path)!r}"
    check_run_dir(path, overwrite)
    try:
        path.mkdir(parents=True, exist_ok=True)
        lock = FolderLock(path, what)
    except OSError as exc:
        raise ValueError(f"{what} cannot be used: {exc.strerror or exc}") from exc  # read-only
    try:
        check_run_dir(path, overwrite)  # again under the lock: a run may have just ended
        moved = None
        if (path / RUN_MARKER).is_file():
            stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
            moved = path.with_name(f"{path.name}.replaced-{stamp}")
            try:
                path.rename(moved)
                path.mkdir()
            except OSError as exc:
                raise ValueError(f"could not move the old run {str(path)!r} aside: "
                                 f"{exc.strerror or exc}") from exc
            old = lock
            try:
                lock = FolderLock(path, what)
            except (OSError, ValueError) as exc:
                raise ValueError(f"{exc} (the old run was moved to {str(moved)!r} just "
                                 "before another run took the folder)") from exc
            finally:
                old.release()
        write_json(path / RUN_MARKER, {"pgjax_run": 1, "pid": os.getpid(),
                                        "created": datetime.datetime.now().isoformat()})
        if moved is not None:
            write_json(path / REPLACED, {"moved": moved.name})
    except BaseException:
        lock.release()
        raise
    return TakenFolder(path, moved, lock)


def is_marked_run(path: Path) -> bool:
    """Whether ``path`` is a folder a pgjax run took (it holds ``.pgjax-run``)."""
    marker = Path(path) / RUN_MARKER
    return marker.is_file() and not marker.is_symlink()


def discard_replaced(path: Path, moved: Path | None = None) -> str | None:
    """Once the run in ``path`` has completed, remove the old run that ``take_run_dir``
    moved aside for it, but only when this process moved it (``moved``, known from
    ``TakenFolder``, never read from the folder). A resumed run finds only the name in
    ``.replaced`` and says where that run is: nothing the folder holds makes pgjax read or
    delete a path outside it.

    Returns:
        ``None``, or one line saying what was left and where.
    """
    import json

    marker = path / REPLACED
    if marker.is_symlink() or not marker.is_file():
        return None
    try:
        text = marker.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        marker.unlink()
        return f"pgjax: {marker} was not used: {exc}"
    marker.unlink()
    if moved is not None:
        shutil.rmtree(moved, ignore_errors=True)
        return None
    try:
        record = json.loads(text)
        name = plain_name(record.get("moved") if isinstance(record, dict) else None,
                          f"{marker}'s moved")
    except (ValueError, AttributeError) as exc:
        legacy = text.strip()
        where = repr(legacy) if legacy.startswith(os.sep) else f"a folder it names ({exc})"
        return (f"pgjax: the run this one replaced was moved aside to {where}; it is left "
                "for you to remove")
    return (f"pgjax: the run this one replaced was moved aside to "
            f"{str(path.parent / name)!r} before this run was interrupted; it is left for "
            "you to remove")


def append_text(path: Path, text: str) -> None:
    """Append ``text`` to ``path`` and flush it to disk; on any failure (a full disk, an
    interrupt) the file is cut back to what it held before, so it stays valid.

    Raises:
        OSError: naming the file.
    """
    size = path.stat().st_size if path.exists() else 0
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT
                     | getattr(os, "O_NOFOLLOW", 0), 0o644)
        with os.fdopen(fd, "a", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    except BaseException as exc:
        if not path.is_symlink():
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
    manager = _manager(folder)  # it keeps every step: the old ones go once this one verifies
    try:
        manager.save(step, args=ocp.args.Composite(arrays=ocp.args.StandardSave(arrays),
                                                   meta=ocp.args.JsonSave(json_safe(info))),
                     force=True)
        manager.wait_until_finished()
    finally:
        manager.close()
    write_manifest(folder / str(step), {"iteration": step})  # last: the step is complete
    if keep is not None:  # only now, so a kill at any moment leaves a step that verifies
        for old in checkpoint_steps(folder)[:-int(keep)]:
            if old < step:
                shutil.rmtree(folder / str(old), ignore_errors=True)
    return folder / str(step)


def checkpoint_steps(folder: Path) -> list[int]:
    """Iterations of the complete checkpoints in ``folder``, oldest first (folders left by
    a write that was cut off, which orbax names ``*.orbax-checkpoint-tmp-*``, and step
    folders without orbax's metadata are not complete)."""
    if not folder.is_dir():
        return []
    steps = []
    for child in folder.iterdir():
        if child.is_dir() and not child.is_symlink() and child.name.isdigit() \
                and (child / "_CHECKPOINT_METADATA").exists() \
                and (child / "meta").exists() and (child / "arrays").exists():
            steps.append(int(child.name))
    return sorted(steps)


def checkpoint_problem(step_folder: Path, require_manifest: bool) -> str | None:
    """Why the checkpoint ``step_folder`` cannot be trusted (``None``: it verifies): a
    file that does not match its manifest, a link, or no manifest where one is required
    (a run folder pgjax marked writes one for every step; older folders have none)."""
    if not require_manifest and not has_manifest(step_folder):
        try:
            no_links(step_folder)
        except IntegrityError as exc:
            return str(exc)
        return None
    try:
        verify_manifest(step_folder)
    except IntegrityError as exc:
        return str(exc)
    return None


def load_checkpoint(folder: Path, abstract_carry: Any, step: int | None = None,
                    require_manifest: bool = False
                    ) -> tuple[Any, dict[str, np.ndarray], dict[str, Any], int]:
    """Restore the newest checkpoint that verifies and loads (or checkpoint ``step``) into
    the structure of ``abstract_carry`` (``jax.eval_shape`` of the trainer's ``init``).

    A checkpoint whose files do not match its manifest (damaged, cut off, changed), or
    that cannot be read, is skipped for the one before it; orbax never reads one that does
    not verify.

    Args:
        folder: the ``checkpoints`` folder.
        abstract_carry: the carry's structure, shapes and dtypes.
        step: the one checkpoint to load (``None``: the newest that verifies).
        require_manifest: refuse a checkpoint without a manifest (every checkpoint of a
            folder pgjax marked has one).

    Returns:
        ``(carry, metrics, meta, step)``; ``meta["skipped_steps"]`` lists the newer
        checkpoints that did not verify or load, ``meta["skipped_why"]`` says why, one
        reason each.

    Raises:
        ValueError: no checkpoint can be read, or the checkpoint's carry does not fit this
            run (``CheckpointMismatchError``: another algorithm, environment or shape).
    """
    import orbax.checkpoint as ocp

    steps = checkpoint_steps(folder) if step is None else [int(step)]
    if not steps:
        raise ValueError(f"{str(folder)!r} holds no complete checkpoint")
    names, leaves = _flat(abstract_carry)
    errors: list[str] = []
    for s in reversed(steps):
        problem = checkpoint_problem(folder / str(s), require_manifest)
        if problem is not None:
            errors.append(f"checkpoint {s}: {problem}")
            continue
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
            errors.append(f"checkpoint {s}: cannot be read ({type(exc).__name__}: {exc})")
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
        return carry, metrics, {**dict(meta), "skipped_steps": [t for t in steps if t > s],
                                "skipped_why": errors}, s
    raise ValueError(f"no checkpoint in {str(folder)!r} verifies and loads: "
                     + "; ".join(errors))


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
    """SIGINT (Ctrl-C) or SIGTERM (what job schedulers send before they kill a job) while
    training: the first asks for a checkpoint at the next chunk boundary, a second one
    raises ``KeyboardInterrupt`` at once. Installed only in the main thread; elsewhere it is
    never set. A scheduler's grace period (SLURM's ``KillWait``, 30 s by default; Kubernetes'
    ``terminationGracePeriodSeconds``) must be longer than one chunk for the checkpoint to
    be written before the final SIGKILL."""

    SIGNALS = ("SIGINT", "SIGTERM")

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        name = "interrupted" if signum == signal.SIGINT else "terminated (SIGTERM)"
        print(f"\npgjax: {name}: a checkpoint is written at the end of this chunk "
              "(a second signal stops at once)", file=sys.stderr, flush=True)

    @contextlib.contextmanager
    def installed(self) -> Iterator[InterruptFlag]:
        if threading.current_thread() is threading.main_thread():
            for name in self.SIGNALS:
                number = getattr(signal, name)
                self._previous[number] = signal.signal(number, self._handle)
        try:
            yield self
        finally:
            for number, previous in self._previous.items():
                signal.signal(number, previous)
            self._previous.clear()


# --------------------------------------------------------------------------- the folder


class RunFolder(DriveHooks):
    """The files of one run, written between compiled chunks (``drive``'s hooks).

    Args:
        path: the run folder (taken by ``take_run_dir`` or resumed).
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


class AlreadyCompleteError(ValueError):
    """``resume`` of a run that has already completed: there is nothing to continue and
    nothing is changed."""


# The top-level entries of a run folder that a resume reads or writes (none may be a link).
RESUME_ENTRIES = (*RUN_FILES, RUN_MARKER, REPLACED, LOCK_FILE, "learning_curve.png",
                  "tensorboard", "damaged-checkpoints")


def read_run_config(path: str | Path) -> dict[str, Any]:
    """The ``config.json`` of a run folder to resume, once the folder is checked: no link
    where a resume reads or writes, a configuration and at least one complete checkpoint.

    Raises:
        ValueError: ``path`` is not a run folder that can be resumed (naming why).
    """
    folder = Path(path)
    where = f"resume={str(path)!r}"
    if folder.is_symlink():
        raise ValueError(f"{where} is a symbolic link: give the real folder")
    if not folder.is_dir():
        raise ValueError(f"{where} is not a run folder: no such folder")
    try:
        no_links(folder, RESUME_ENTRIES, shallow=("wandb",))  # W&B links inside it itself
    except IntegrityError as exc:
        raise ValueError(f"{where}: {exc}") from exc
    file = folder / "config.json"
    if not file.is_file():
        raise ValueError(f"{where} is not a run folder: it has no config.json")
    try:
        config = read_config_json(file)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from exc
    if not all(k in config for k in ("env", "algo")):
        raise ValueError(f"{where}: config.json is not a run's configuration")
    if not checkpoint_steps(folder / "checkpoints"):
        if not (folder / "checkpoints").is_dir() and not is_marked_run(folder):
            raise ValueError(f"{where} has no checkpoints/ folder: it was not written by "
                             "pgjax.train(out=...) or pgjax train")
        raise ValueError(f"{where} holds no complete checkpoint: the run stopped before "
                         "its first checkpoint was written, so there is nothing to resume; "
                         "start it again (--out ... --overwrite, or overwrite=True)")
    return config


def check_not_complete(path: Path) -> None:
    """Refuse to resume a run whose ``summary.json`` says it completed.

    Raises:
        AlreadyCompleteError: saying so (nothing is changed).
    """
    status = None
    if (path / "summary.json").is_file():
        with contextlib.suppress(ValueError):
            status = read_config_json(path / "summary.json").get("status")
    if status == "complete":
        raise AlreadyCompleteError(f"resume={str(path)!r} is already complete; nothing is "
                                   f"resumed or changed (evaluate it with pgjax eval {path})")


# Settings a resume may change (how the runs are grouped on the devices, not what they do).
RESUMABLE_CHANGES = ("run_batch",)


def check_checkpoint_settings(meta: Mapping[str, Any], config: Mapping[str, Any],
                              where: str) -> None:
    """Refuse a resume whose ``config.json`` differs from the settings the checkpoint
    recorded when it was written (checkpoints from before they recorded them pass).

    Raises:
        ValueError: naming the setting and both values.
    """
    recorded = meta.get("config")
    if not isinstance(recorded, Mapping):
        return
    for key in sorted(set(recorded) | set(config)):
        if key in RESUMABLE_CHANGES:
            continue
        if json_safe(recorded.get(key)) != json_safe(config.get(key)):
            raise ValueError(f"{where}: config.json has {key}={config.get(key)!r} but the "
                             f"checkpoint was trained with {key}={recorded.get(key)!r}; a "
                             "resumed run continues with the settings it was trained with: "
                             "restore config.json, or train a new run")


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



__all__ = ["AlreadyCompleteError", "RunFolder", "TakenFolder", "TrainingInterrupted",
           "check_checkpoint_settings", "checkpoint_steps", "complete_summary",
           "load_checkpoint", "read_run_config", "save_checkpoint", "take_run_dir"]
