"""The entry points: ``pgjax.train`` (one call) and ``pgjax.make_trainer`` (composable).

``pgjax.train(env, algo, **settings)`` validates every setting, builds the learner with the
run's shape, compiles once and runs, and returns a ``Result``; ``pgjax.make_trainer(env,
algo, **settings)`` returns the pure function underneath with its hyperparameters, for
users who compose ``jax.jit`` and ``jax.vmap`` themselves. Underneath, ``train`` is
``pgjax.planner.run(pgjax.planner.plan(pgjax.spec.RunSpec(...)))``; the CLI is argument
parsing and output on top of those.

Seeds: ``train(seed=s, num_seeds=n)`` runs the seeds ``s, s + 1, ..., s + n - 1``, run ``i``
with ``jax.random.key(s + i)``, so each run equals ``train(seed=s + i)`` and
``jax.jit(trainer)(jax.random.key(s + i), hparams)``. A sweep runs those seeds for every
configuration (the same seeds across configurations).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pgjax.planner import AlgoArg, EnvArg, Result, build, plan, resumed_spec, run
from pgjax.spec import DEFAULT_ALGO, DEFAULT_ENV, RunSpec
from pgjax.trainer import Progress, Trainer

if TYPE_CHECKING:
    from pgjax.runs import MetricLogger


def make_trainer(env: EnvArg, algo: AlgoArg, env_options: Mapping[str, Any] | None = None,
                 *, num_runs: int = 1, **settings: Any) -> tuple[Trainer, Any]:
    """The pure training function of ``algo`` on ``env`` and its hyperparameters.

    Args:
        env: a registered environment name or an ``(env, params)`` pair.
        algo: a registered algorithm name or an ``AlgoSpec``.
        env_options: options for ``pgjax.make`` (constructor options, params fields,
            ``max_steps``), with a registered name.
        num_runs: how many runs you will batch with ``jax.vmap`` (the memory check).
        **settings: learner, hyperparameter and loop settings by name (``pgjax algos
            NAME`` lists them); each is checked against its declared type and range.

    Returns:
        ``(trainer, hparams)``: ``trainer(key, hparams) -> TrainOutput`` is one pure
        function of the whole run (``jax.jit`` it, ``jax.vmap`` it over keys and
        hyperparameters).

    Raises:
        ValueError: for any bad setting, before anything is traced or compiled.
    """
    built = build(env, algo, env_options, num_runs, **settings)
    return built.trainer, built.hparams


def train(env: EnvArg | None = None, algo: AlgoArg | None = None, *, seed: int | None = None,
          num_seeds: int | None = None, sweep: Mapping[str, list[float]] | None = None,
          callback: Callable[[Progress], None] | None = None,
          env_options: Mapping[str, Any] | None = None, num_chunks: int = 20,
          out: str | Path | None = None, overwrite: bool = False,
          resume: str | Path | None = None, checkpoint_every: int | None = None,
          keep_checkpoints: int = 3, loggers: Sequence[MetricLogger] = (),
          stop_on_nonfinite: bool = True, devices: int | str | None = None,
          env_devices: int = 1, run_batch: int | str | None = None,
          **settings: Any) -> Result:
    """Train ``algo`` on ``env``: validate, compile once, run, evaluate.

    Args:
        env: a registered environment name or an ``(env, params)`` pair (default
            ``"CartPole-v1"``).
        algo: a registered algorithm name or an ``AlgoSpec`` (default ``"ppo"``).
        seed: the first seed (default 0); run ``i`` uses ``jax.random.key(seed + i)``.
        num_seeds: seeds run in one compiled call (per configuration; default 1), see
            ``run_batch``.
        sweep: ``{hyperparameter: [values]}``: a grid of numeric hyperparameters, every
            configuration with ``num_seeds`` seeds, all in one compiled call.
        callback: called with ``Progress`` before compiling and between compiled chunks
            (``pgjax.callbacks.ProgressBar()`` shows a bar); with neither a callback nor a
            run folder the run is one chunk.
        env_options: options for ``pgjax.make`` with a registered name.
        num_chunks: about how many chunks to report progress (and checkpoint) after.
        out: a run folder to write (``config.json``, metrics appended after every chunk,
            checkpoints, the final policies, ``summary.json``; see ``pgjax.runs``).
        overwrite: replace a run already in ``out`` (moved aside first, removed once this
            run completes).
        resume: a run folder to continue from its last checkpoint, with its own settings;
            the metrics and parameters equal those of the run had it never stopped.
            Arguments given besides must equal the run's.
        checkpoint_every: iterations between checkpoints (at chunk boundaries; default a
            quarter of the run); the end and a Ctrl-C always write one.
        keep_checkpoints: how many checkpoints a run folder keeps.
        loggers: where the metric rows go besides the files (``pgjax.loggers``).
        stop_on_nonfinite: stop with ``NonFiniteError`` (naming the iteration, the metric
            and the last good checkpoint) when a learner metric or parameter becomes NaN
            or infinite.
        devices: run over this many devices (``"all"``: every device; default one), a
            mesh of ``runs x envs`` (see ``pgjax.sharding``): the runs (seeds x
            configurations) split over ``devices / env_devices``, results bitwise those
            of one device for the same ``run_batch`` (see ``pgjax.sharding``).
        env_devices: devices that share one run's environments (gradients and normaliser
            statistics reduced across them; equal to one device up to reduction order).
        run_batch: how many runs a device computes side by side (vmapped); its runs go
            ``run_batch`` at a time. A positive integer dividing the runs of a device,
            ``"all"``, or ``None``: a group size that every device count of the machine
            can use (all the runs on a machine of one device;
            ``pgjax.trainer.run_batch_size``). For a given ``run_batch`` the results do
            not depend on the number of devices of the runs axis, to the bit (within a
            process that sees the same devices: XLA's code also depends on how many the
            process has); with 1, every run of a sweep is bitwise the same run made alone.
            Recorded (resolved) in the run's ``config``; a resume uses the recorded value
            unless given another (then it continues in other groups: equal up to
            floating-point rounding, not bitwise).
        **settings: learner, hyperparameter and loop settings by name (``pgjax algos
            NAME``); ``total_steps`` is the budget of environment steps.

    Returns:
        A ``Result``.

    Raises:
        ValueError: for any bad setting, folder or resume, before anything is compiled.
        NonFiniteError: the run went non-finite (``stop_on_nonfinite``).
        TrainingInterrupted: Ctrl-C stopped a run with a folder at a chunk boundary, after
            writing a checkpoint (a ``KeyboardInterrupt``).
    """
    given = {"env": env, "algo": algo, "seed": seed, "num_seeds": num_seeds,
             "sweep": sweep or None, "env_options": env_options or None, **settings}
    options: dict[str, Any] = dict(devices=devices, env_devices=env_devices, run_batch=run_batch,
                   out=out, overwrite=overwrite, checkpoint_every=checkpoint_every,
                   keep_checkpoints=keep_checkpoints, num_chunks=num_chunks,
                   stop_on_nonfinite=stop_on_nonfinite)
    if resume is not None:
        spec = resumed_spec(resume, given, **options)
    else:
        spec = RunSpec(env=DEFAULT_ENV if env is None else env,
                       algo=DEFAULT_ALGO if algo is None else algo, settings=settings,
                       env_options=env_options or {}, seed=0 if seed is None else seed,
                       num_seeds=1 if num_seeds is None else num_seeds, sweep=dict(sweep or {}),
                       **options)
    return run(plan(spec), callback, loggers)


__all__ = ["Result", "make_trainer", "train"]
