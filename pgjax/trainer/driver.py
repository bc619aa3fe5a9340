"""The chunked driver: ``drive`` runs a trainer in compiled chunks, reports ``Progress``
between them, calls its hooks (the run folder) and stops on non-finite values."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.distributed import multiprocess, to_host
from pgjax.trainer.batched import BatchedTrainer
from pgjax.trainer.loop import TrainCarry, Trainer, TrainOutput
from pgjax.types import Array, Metrics, PRNGKey


class Progress(NamedTuple):
    """What progress callbacks receive.

    ``phase`` is ``"compile"`` once, before compiling starts (``iteration`` 0), then
    ``"train"`` after each compiled chunk. ``recent_return`` is the mean training return
    (sampled actions) of the episodes that ended in the last chunk, over all runs (NaN if
    none ended); ``env_steps`` counts steps of all runs.
    """

    iteration: int
    num_iterations: int
    env_steps: int
    recent_return: float
    elapsed_s: float
    steps_per_s: float
    eta_s: float
    compile_s: float
    phase: str = "train"


def chunk_length(num_iterations: int, num_chunks: int) -> int:
    """The iterations of one compiled chunk: the divisor of ``num_iterations`` closest below
    ``num_iterations / num_chunks`` if it is at least half of that, else
    ``ceil(num_iterations / num_chunks)`` (the last chunk then stops at the run's end)."""
    target = max(1, num_iterations // max(1, num_chunks))
    for length in range(target, (target + 1) // 2 - 1, -1):
        if length > 0 and num_iterations % length == 0:
            return length
    return -(-num_iterations // max(1, num_chunks))


class Timing(NamedTuple):
    """Timing of a driven run: compile and run seconds, environment steps of all runs."""

    compile_s: float
    run_s: float
    env_steps: float
    env_steps_per_s: float
    eval_s: float = 0.0  # the final evaluation (``finish``), with its compile unless that
    # was compiled beside the chunk (a new run on one device: then it is in compile_s)
    hooks_s: float = 0.0  # within ``run_s``: the hooks after each chunk (files, checkpoints)


# Metrics the trainer itself reports (episode statistics, step counts) and learner metrics
# that are NaN by design (explained variance of a constant target); every other metric
# comes from the learner's update and must be finite.
TRAINER_METRICS = frozenset({"episode_return", "episode_length", "num_episodes", "env_steps",
                             "simulated_steps", "center_return", "explained_variance"})


class Chunk(NamedTuple):
    """One compiled chunk that has run: what ``drive``'s hooks receive.

    Attributes:
        start: iterations done before the chunk.
        done: iterations done after it.
        carry: the carry after it (leading run axis for several runs).
        metrics: the chunk's metrics as numpy arrays, ``[done - start]`` or
            ``[runs, done - start]``.
        progress: the ``Progress`` reported for it.
    """

    start: int
    done: int
    carry: TrainCarry
    metrics: dict[str, np.ndarray]
    progress: Progress


class NonFinite(NamedTuple):
    """Where a run first went non-finite: ``iteration`` (counted from 1), the ``metric``
    (a learner metric, or ``"parameters"`` for the learner state) and the ``run``."""

    iteration: int
    metric: str
    run: int


class TraceFailedError(TypeError, ValueError):
    """The compiled training loop could not be traced (usually an environment whose step
    changes a shape or dtype); the message points to ``pgjax.check_env``."""


class NonFiniteError(FloatingPointError):
    """Training stopped because a loss or a parameter became NaN or infinite.

    Attributes:
        report: the ``NonFinite`` report.
        checkpoint: the last good checkpoint's folder (``None`` without a run folder).
    """

    def __init__(self, report: NonFinite, checkpoint: str | None = None,
                 folder: bool = False, several: bool = False):
        where = f" in run {report.run}" if several else ""
        if report.metric == "parameters":
            what = f"the learner state (parameters) is not finite by iteration {report.iteration}"
        else:
            what = f"{report.metric} is not finite at iteration {report.iteration}"
        last = (f"; the last good checkpoint is {checkpoint}" if checkpoint
                else "; no checkpoint was written yet" if folder
                else "; no checkpoint was written (no run folder)")
        super().__init__(f"training stopped: {what}{where}{last}. Lower the learning rate or "
                         "pass stop_on_nonfinite=False to train on")
        self.report = report
        self.checkpoint = checkpoint


class Resume(NamedTuple):
    """Where ``drive`` continues a run: the carry after ``done`` iterations, the metrics
    of those iterations (numpy, iteration axis as ``program.time_axis``), the chunk length
    the run was started with and the seconds it had run."""

    carry: TrainCarry
    done: int
    metrics: dict[str, np.ndarray]
    chunk: int
    elapsed_s: float


class DriveHooks:
    """What ``drive`` calls between chunks besides the progress callback (the run folder
    of ``pgjax.train(out=...)`` is one). Each method may raise to stop the run.

    ``writes_checkpoints``: whether ``nonfinite`` can name a checkpoint (for the report of a
    run that diverged before its first one)."""

    writes_checkpoints = False

    def chunk(self, chunk: Chunk) -> None:
        """After every chunk whose metrics and parameters are finite."""

    def nonfinite(self, chunk: Chunk, report: NonFinite) -> str | None:
        """After a chunk that went non-finite; returns the last good checkpoint, if any."""
        return None


def nonfinite_report(metrics: dict[str, np.ndarray], state_finite: np.ndarray, start: int,
                     time_axis: int, nan_only: bool = False) -> NonFinite | None:
    """The first non-finite learner metric of a chunk (iteration-wise, then by name), or
    ``"parameters"`` at the chunk's end when only the state is non-finite; ``None`` when
    everything is finite.

    Args:
        metrics: the chunk's metrics, ``[n]`` or ``[runs, n]``.
        state_finite: ``[]`` or ``[runs]`` booleans, the learner state finite per run.
        start: iterations done before the chunk.
        time_axis: the iteration axis of ``metrics`` (0 or 1).
        nan_only: only NaN counts in fitness metrics (names holding ``fitness``:
            gradient-free methods score a diverged candidate -inf on purpose).
    """
    first: NonFinite | None = None
    for name in sorted(metrics):
        if name in TRAINER_METRICS or name.startswith("info/"):
            continue
        values = np.asarray(metrics[name])
        if not np.issubdtype(values.dtype, np.inexact):
            continue
        bad = np.isnan(values) if nan_only and "fitness" in name else ~np.isfinite(values)
        if not bad.any():
            continue
        runs_first = np.moveaxis(bad, time_axis, -1).reshape(-1, bad.shape[time_axis])
        run, it = min((int(np.argmax(row)), r) for r, row in enumerate(runs_first)
                      if row.any())[::-1]
        found = NonFinite(start + it + 1, name, run)
        if first is None or found.iteration < first.iteration:
            first = found
    if first is not None:
        return first
    finite = np.atleast_1d(np.asarray(state_finite))
    if not finite.all():
        n = np.asarray(next(iter(metrics.values()))).shape[time_axis] if metrics else 0
        return NonFinite(start + n, "parameters", int(np.argmin(finite)))
    return None


def drive(
    program: Trainer | BatchedTrainer,
    key: PRNGKey,
    hparams: Any,
    callback: Callable[[Progress], None] | None = None,
    num_chunks: int = 20,
    *,
    chunk: int | None = None,
    resume: Resume | None = None,
    hooks: DriveHooks | None = None,
    stop_on_nonfinite: bool = True,
) -> tuple[TrainOutput, Timing]:
    """Run a trainer in compiled chunks, reporting progress between them.

    The chunks are one compiled ``run`` of ``chunk_length(num_iterations, num_chunks)``
    iterations each (one chunk when there is no callback and no ``chunk``), so the results
    equal one call of the whole run; a resumed run uses the chunk length it started with
    and continues bitwise as if it had never stopped.

    Args:
        program: a ``Trainer`` (``key`` is one key) or a ``BatchedTrainer`` (``key`` is
            ``[R]`` keys).
        key: PRNG key(s).
        hparams: the hyperparameters as ``program.init`` takes them.
        callback: called with a ``Progress`` before compiling and after each chunk; a
            callback with a ``close()`` method is closed when the run ends or fails.
        num_chunks: about how many chunks (and progress reports) to use.
        chunk: iterations per chunk, instead of the length ``num_chunks`` gives.
        resume: continue from this point instead of ``program.init(key, hparams)``.
        hooks: called after each chunk (checkpoints, metric files).
        stop_on_nonfinite: raise ``NonFiniteError`` after a chunk in which a learner
            metric or the learner state became NaN or infinite.

    Returns:
        ``(TrainOutput, Timing)``; the output's metrics are concatenated over the chunks.
    """
    try:
        return _drive(program, key, hparams, callback, num_chunks, chunk, resume,
                      hooks or DriveHooks(), stop_on_nonfinite)
    finally:
        close = getattr(callback, "close", None)
        if callable(close):  # a progress bar stops its compile ticker, even on errors
            close()


def _drive(program: Trainer | BatchedTrainer, key: PRNGKey, hparams: Any,
           callback: Callable[[Progress], None] | None, num_chunks: int, chunk: int | None,
           resume: Resume | None, hooks: DriveHooks, stop_on_nonfinite: bool
           ) -> tuple[TrainOutput, Timing]:
    num_iterations = program.num_iterations
    if resume is not None:
        chunk = resume.chunk
    elif chunk is None:
        # every process must cut the run alike, whether or not it shows progress
        chunk = chunk_length(num_iterations, num_chunks) if callback or multiprocess() \
            else num_iterations
    if not 1 <= chunk <= num_iterations:
        raise ValueError(f"chunk={chunk} is not allowed: 1 .. {num_iterations} iterations")
    time_axis = program.time_axis
    t0 = time.perf_counter()
    done = 0 if resume is None else int(resume.done)
    if callback is not None:
        callback(Progress(done, num_iterations, 0, math.nan, 0.0, 0.0, math.nan, 0.0,
                          "compile"))
    # The initial state is ready before the chunks are compiled and dispatched, so
    # compile_s is compile time and no chunk waits on the pool for its inputs.
    finish: Callable[[TrainCarry], Any] = jax.jit(program.finish)
    if resume is None and program.layout is None and not multiprocess():
        carry, step, finish = _compile_start(program, key, hparams, chunk)
    else:
        if resume is None:
            carry = jax.block_until_ready(jax.jit(program.init)(key, hparams))
        else:
            carry = resume.carry
        if done < num_iterations:  # (a resumed run that had ended compiles nothing)
            step = _compile_chunk(program, carry, hparams, chunk)
    leaves, hparams_leaves = jax.tree.leaves(carry), jax.tree.leaves(hparams)
    compile_s = time.perf_counter() - t0
    chunks: list[dict[str, np.ndarray]] = [] if resume is None else [dict(resume.metrics)]
    start = time.perf_counter()
    offset = 0.0 if resume is None else float(resume.elapsed_s)
    first_done, steps0 = done, _steps_before(chunks, time_axis)
    hooks_s = 0.0
    # In one process the next chunk is dispatched before this one's host work (metrics to
    # the host, progress, files, checkpoints), so the device never waits for it; a chunk
    # in flight when the run stops (an interrupt, a non-finite state) is dropped. Several
    # processes keep one chunk at a time: the hooks' collectives stay in order.
    ahead = not multiprocess()

    def dispatch(leaves: list[Array], at: int) -> tuple[list[Array], Metrics, Array]:
        if step.sharded:
            leaves = jax.device_put(leaves, step.carry_in)
        return step.run(leaves, hparams_leaves, jnp.asarray(at, jnp.int32))  # type: ignore

    pending = dispatch(leaves, done) if done < num_iterations else None
    while pending is not None:
        leaves, chunk_metrics, finite = pending
        pending = None
        if ahead and done + chunk < num_iterations:
            pending = dispatch(leaves, done + chunk)
        carry = jax.tree.unflatten(step.carry_def, leaves)
        host = {k: np.asarray(v) for k, v in to_host(chunk_metrics).items()}
        if done + chunk > num_iterations:
            valid = num_iterations - done
            host = {k: np.take(v, np.arange(valid), axis=time_axis) for k, v in host.items()}
        before, done = done, min(done + chunk, num_iterations)
        chunks.append(host)
        steps = float(np.sum(np.asarray(to_host(carry.env_steps))))
        elapsed = time.perf_counter() - start
        returns = host["episode_return"]
        recent = float(np.nanmean(returns)) if np.isfinite(returns).any() else math.nan
        progress = Progress(
            iteration=done, num_iterations=num_iterations, env_steps=int(steps),
            recent_return=recent, elapsed_s=offset + elapsed,
            steps_per_s=(steps - steps0) / max(elapsed, 1e-9),
            eta_s=elapsed / (done - first_done) * (num_iterations - done),
            compile_s=compile_s,
        )
        record = Chunk(before, done, carry, host, progress)
        if stop_on_nonfinite:
            report = nonfinite_report(host, np.asarray(to_host(finite)), before,
                                      time_axis, program.nan_only)
            if report is not None:
                raise NonFiniteError(report, hooks.nonfinite(record, report),
                                     hooks.writes_checkpoints, time_axis == 1)
        if callback is not None:
            callback(progress)
        t_hooks = time.perf_counter()
        hooks.chunk(record)
        hooks_s += time.perf_counter() - t_hooks
        if not ahead and done < num_iterations:
            pending = dispatch(leaves, done)
    jax.block_until_ready(carry)
    run_s = time.perf_counter() - start
    metrics: dict[str, Any] = {k: np.concatenate([c[k] for c in chunks], axis=time_axis)
                               for k in chunks[0]}
    t_eval = time.perf_counter()
    eval_returns = jax.block_until_ready(to_host(finish(carry)))
    eval_s = time.perf_counter() - t_eval
    total = float(np.sum(np.asarray(to_host(carry.env_steps))))
    # Spread over several processes, the state comes back whole on each (as numpy).
    state = to_host(carry.learner_state) if multiprocess() else carry.learner_state
    out = program.finalize(TrainOutput(state, metrics, eval_returns))
    return out, Timing(compile_s, run_s, total, (total - steps0) / max(run_s, 1e-9), eval_s,
                       hooks_s)


def _compile_start(program: Trainer | BatchedTrainer, key: PRNGKey, hparams: Any, chunk: int
                   ) -> tuple[TrainCarry, _CompiledChunk, Callable[[TrainCarry], Any]]:
    """The initial carry, the compiled chunk and the compiled final evaluation of a new
    run on one device, compiled side by side: the chunk from the initial state's shapes on
    this thread, the initial state's program and then the evaluation's on another (XLA
    compiles without Python's lock, so on two cores the three cost about the chunk's
    time). The programs are those ``jax.jit`` compiles from the values: the same bits."""
    lowered = jax.jit(program.init).lower(key, hparams)
    shapes = lowered.out_info
    jitted_finish = jax.jit(program.finish)
    side: dict[str, Any] = {}

    def compile_side() -> None:
        try:
            side["init"] = lowered.compile()
            side["finish"] = jitted_finish.lower(shapes).compile()
        except Exception as exc:  # noqa: BLE001 (raised on the calling thread)
            side["error"] = exc

    thread = threading.Thread(target=compile_side, daemon=True, name="pgjax-compile")
    thread.start()
    try:
        step = _compile_chunk(program, shapes, hparams, chunk)
    finally:
        thread.join()
    if "error" in side:
        raise side["error"]
    carry = jax.block_until_ready(side["init"](key, hparams))
    compiled_finish = side["finish"]

    def finish(c: TrainCarry) -> Any:
        try:
            return compiled_finish(c)
        except (TypeError, ValueError):  # a carry laid out otherwise than its shapes said
            return jitted_finish(c)

    return carry, step, finish


class _CompiledChunk(NamedTuple):
    """The compiled chunk of a run and what calling it needs."""

    run: Any  # run(leaves, hparams_leaves, start) -> (leaves, metrics, finite)
    carry_def: Any
    carry_in: Any  # the input sharding of the carry's leaves
    sharded: bool


def _compile_chunk(program: Trainer | BatchedTrainer, carry: TrainCarry, hparams: Any,
                   chunk: int) -> _CompiledChunk:
    """Compile one chunk of ``chunk`` iterations. One compiled chunk serves every chunk;
    when the chunks do not divide the run, the last one masks the iterations past its
    end. It takes and returns the carry's leaves (a flat list), so that its input
    shardings can be read back without rebuilding the carry's classes."""
    num_iterations = program.num_iterations
    leaves, hparams_leaves = jax.tree.leaves(carry), jax.tree.leaves(hparams)
    carry_def, hparams_def = jax.tree.structure(carry), jax.tree.structure(hparams)
    limit = num_iterations if num_iterations % chunk else None

    def run_flat(leaves: list[Array], h: list[Array], i0: Array
                 ) -> tuple[list[Array], Metrics, Array]:
        c, m = program.run(jax.tree.unflatten(carry_def, leaves),
                           jax.tree.unflatten(hparams_def, h), chunk, start=i0, limit=limit)
        # whether each run's state is finite at the chunk's end, in the same program: a
        # second program would be compiled during the first chunks and dispatched after each
        return jax.tree.leaves(c), m, _finite_per_run(program, c)

    try:
        lowered = jax.jit(run_flat).lower(leaves, hparams_leaves, jnp.zeros((), jnp.int32))
    except TypeError as exc:  # most often an environment whose step changes a shape
        inner = program.trainer if isinstance(program, BatchedTrainer) else program
        name = getattr(inner.env, "name", "the environment")
        text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        raise TraceFailedError(f"the training loop on {name} does not trace ("
                        f"{text[:300]}{'...' if len(text) > 300 else ''}); for an "
                        "environment of your own, "
                        "pgjax.check_env(env, params) says what is wrong with it (a step "
                        "that changes a shape or dtype, a reset and a step that disagree)"
                        ) from exc
    compiled = lowered.compile()
    # On a mesh the partitioner may lay the carry out otherwise than it came in: every
    # chunk takes it as the compiled chunk wants it (nothing moves when it already is).
    sharded = any(len(x.sharding.device_set) > 1 for x in leaves
                  if getattr(x, "sharding", None) is not None)
    return _CompiledChunk(compiled, carry_def, compiled.input_shardings[0][0], sharded)


def _steps_before(chunks: list[dict[str, np.ndarray]], time_axis: int) -> float:
    """Environment steps (all runs) at the end of the last of ``chunks`` (0 if none)."""
    if not chunks or "env_steps" not in chunks[-1]:
        return 0.0
    steps = np.asarray(chunks[-1]["env_steps"])
    if steps.shape[time_axis] == 0:
        return 0.0
    return float(np.sum(np.take(steps, -1, axis=time_axis)))


def _finite_per_run(program: Trainer | BatchedTrainer, carry: TrainCarry) -> Array:
    """Whether each run's learner state is sound (its loop's ``state_finite``): ``[]`` for
    one run, ``[runs]``."""
    check = program.state_finite
    if isinstance(program, BatchedTrainer) and program.num_runs > 1:
        return jax.vmap(check)(carry.learner_state)  # type: ignore[no-any-return]
    return check(carry.learner_state)  # type: ignore[no-any-return]


