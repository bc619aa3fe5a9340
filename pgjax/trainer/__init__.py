"""The one training loop, its batched form over runs, and the chunked driver.

``Trainer`` holds the pure pieces of one run: ``init(key, hparams)``, ``run(carry, hparams,
n)`` (``n`` iterations in one ``lax.scan``), ``finish(carry)`` (the final evaluation), and
``trainer(key, hparams)``, the whole run as one pure function that ``jax.jit`` compiles once
and ``jax.vmap`` batches::

    trainer, hparams = pgjax.make_trainer("CartPole-v1", "ppo")
    out = jax.jit(trainer)(jax.random.key(0), hparams)                          # one run
    keys = jax.vmap(jax.random.key)(jnp.arange(8))
    outs = jax.jit(jax.vmap(trainer, in_axes=(0, None)))(keys, hparams)          # 8 seeds

``BatchedTrainer`` runs several runs (seeds, or one configuration per run) as a leading
axis, and the unbatched path when there is one run. ``drive`` runs either in compiled
chunks, reporting progress between them; it knows nothing about seeds. Results equal those
of a single call, because iteration ``i`` always draws its randomness from
``fold_in(run_key, i)``.

The package: ``loop`` (``Trainer``, its configs, the checks), ``batched``
(``BatchedTrainer``, ``run_batch``) and ``driver`` (``drive``, ``Progress``, the
non-finite stop); every name is importable from ``pgjax.trainer``.
"""

from pgjax.trainer.batched import BatchedTrainer, resolved_run_batch, run_batch_size
from pgjax.trainer.driver import (
    TRAINER_METRICS,
    Chunk,
    DriveHooks,
    NonFinite,
    NonFiniteError,
    Progress,
    Resume,
    Timing,
    chunk_length,
    drive,
    nonfinite_report,
)
from pgjax.trainer.loop import (
    STREAM_STEPS,
    EvalConfig,
    SearchTrainConfig,
    TrainCarry,
    TrainConfig,
    Trainer,
    TrainOutput,
    broadcast_hparams,
    check_learner,
    check_memory,
    machine_memory_bytes,
    rollout_bytes,
    rollout_length,
    run_shape,
    sweep_grid,
)

__all__ = [
    "STREAM_STEPS",
    "TRAINER_METRICS",
    "BatchedTrainer",
    "Chunk",
    "DriveHooks",
    "EvalConfig",
    "NonFinite",
    "NonFiniteError",
    "Progress",
    "Resume",
    "SearchTrainConfig",
    "Timing",
    "TrainCarry",
    "TrainConfig",
    "TrainOutput",
    "Trainer",
    "broadcast_hparams",
    "check_learner",
    "check_memory",
    "chunk_length",
    "drive",
    "machine_memory_bytes",
    "nonfinite_report",
    "resolved_run_batch",
    "rollout_bytes",
    "rollout_length",
    "run_batch_size",
    "run_shape",
    "sweep_grid",
]
