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
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from pgjax.distributed import multiprocess, to_host
from pgjax.envs.core import Environment
from pgjax.envs.spaces import Discrete
from pgjax.ops import masked_mean
from pgjax.rollout import (
    RolloutCarry,
    reset_batch,
    rollout_episodes,
    rollout_returns,
    rollout_stream,
    run_episodes,
    summarize_episodes,
    training_env,
)
from pgjax.settings import check_count, check_fields, setting
from pgjax.sharding import RUNS, DeviceLayout, shard_envs
from pgjax.types import Array, Learner, Metrics, PRNGKey, RunShape

_EVAL_STREAM = 2**31 - 1  # fold_in index of the evaluation key, never an iteration
STREAM_STEPS = 128  # default rollout length of streaming learners


@dataclass(frozen=True)
class EvalConfig:
    """The final evaluation's settings, shared by every loop config."""

    eval_episodes: int = setting(20, "episodes of the final evaluation (0 to skip)", low=0)
    eval_deterministic: bool = setting(True, "evaluate the greedy policy (the mode); false "
                                       "samples actions")
    eval_max_steps: int | None = setting(None, "cut of evaluation episodes (none: the time "
                                         "limit or the rollout length)", low=1)

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass(frozen=True)
class TrainConfig(EvalConfig):
    """Static settings of a gradient learner's run (shapes and loop lengths)."""

    num_envs: int = setting(16, "parallel environments per rollout", low=1)
    num_steps: int | None = setting(None, "rollout length T (none: the time limit for "
                                    "whole-episode learners, 128 for streaming ones)", low=1)
    total_steps: int = setting(500_000, "budget of environment steps; the iteration count "
                               "is rounded up to whole rollouts", low=1)


@dataclass(frozen=True)
class SearchTrainConfig(EvalConfig):
    """Static settings of a gradient-free search run: generations and the episode cut.

    The environments of a generation are the population's: ``P`` candidates x
    ``episodes_per_candidate`` (the method's settings), so there is no ``num_envs``.
    """

    num_generations: int = setting(100, "generations (ask, evaluate, tell)", low=1)
    max_steps: int | None = setting(None, "cut of the candidates' episodes (none: the "
                                    "environment's time limit)", low=1)


def rollout_length(config: TrainConfig, episode_mode: bool,
                   max_episode_steps: int | None = None) -> int:
    """The rollout length ``T`` a run uses: ``config.num_steps`` if set, else the time
    limit in episode mode (whole episodes) and ``STREAM_STEPS`` in stream mode."""
    if config.num_steps is not None:
        return int(config.num_steps)
    if episode_mode and max_episode_steps is not None:
        return int(max_episode_steps)
    return STREAM_STEPS


def run_shape(config: TrainConfig, episode_mode: bool, max_episode_steps: int | None
              ) -> RunShape:
    """The ``RunShape`` of a run: ``ceil(total_steps / (num_envs * T))`` iterations, so a
    run takes at least ``total_steps`` environment steps (500,000 at 4 x 128 is 977
    iterations, 500,224 steps)."""
    num_steps = rollout_length(config, episode_mode, max_episode_steps)
    per_iteration = int(config.num_envs) * num_steps
    return RunShape(int(config.num_envs), num_steps,
                    -(-int(config.total_steps) // per_iteration))


class TrainCarry(NamedTuple):
    """The state of a run between iterations."""

    learner_state: Any
    rollout: RolloutCarry
    iteration: Array
    env_steps: Array
    key: PRNGKey


class TrainOutput(NamedTuple):
    """What a run returns: the final learner state, stacked metrics and evaluation.

    Attributes:
        state: final learner state.
        metrics: dict of ``[num_iterations]`` arrays (leading run axes under vmap).
        eval_returns: ``[eval_episodes]`` returns of the final evaluation.
    """

    state: Any
    metrics: Metrics
    eval_returns: Array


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


class Trainer:
    """One training run's pure pieces; built by ``pgjax.make_trainer``.

    Attributes:
        env, env_params, learner, config: what the run trains.
        shape: the ``RunShape`` the learner was built with.
        settings: every setting's value (learner, hyperparameters, loop), as
            ``make_trainer`` resolved them.
        num_envs, num_steps, num_iterations, steps_per_iteration: the same, spelled out.
    """

    time_axis = 0  # the iteration axis of metrics (``BatchedTrainer``'s is 1)

    def __init__(self, env: Environment, env_params: Any, learner: Learner,
                 config: EvalConfig, shape: RunShape, settings: dict[str, Any] | None = None):
        self.env = env
        self.env_params = env_params
        self.learner = learner
        self.config = config
        self.shape = shape
        self.population = learner.population
        if (learner.rollout_mode == "candidates") != (self.population is not None):
            raise ValueError("a learner has a population exactly when its rollout_mode is "
                             f"'candidates' (rollout_mode={learner.rollout_mode!r})")
        self.episode_mode = learner.rollout_mode in ("episodes", "candidates")
        self.num_envs = int(shape.num_envs)
        self.num_steps = int(shape.num_steps)
        self.num_iterations = int(shape.num_iterations)
        self.steps_per_iteration = self.num_envs * self.num_steps
        self.eval_max_steps = int(
            config.eval_max_steps or env.max_episode_steps or self.num_steps
        )
        # Candidates' fitness needs returns only: the bare environment, no statistics.
        self._wrapped = env if self.population is not None else training_env(
            env, self.episode_mode)
        self.settings: dict[str, Any] = dict(settings or {})
        self.layout: DeviceLayout | None = None  # see ``on_devices``

    def on_devices(self, layout: DeviceLayout | None) -> Trainer:
        """This trainer with its environment batch split over ``layout``'s ``envs`` axis
        (a copy; ``None``: one device). ``pgjax.train(devices=..., env_devices=...)``."""
        out = copy.copy(self)
        out.layout = layout
        return out

    # -- pure pieces -------------------------------------------------------------------
    def init(self, key: PRNGKey, hparams: Any, env_params: Any = None) -> TrainCarry:
        """Initial carry: learner state, reset environments, iteration 0."""
        params = self.env_params if env_params is None else env_params
        k_learner, k_env, k_run = jax.random.split(key, 3)
        return TrainCarry(
            learner_state=self.learner.init(k_learner, hparams),
            rollout=shard_envs(reset_batch(k_env, self._wrapped, params, self.num_envs),
                               self.layout),
            iteration=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.float32),
            key=k_run,
        )

    def iterate(self, carry: TrainCarry, hparams: Any, env_params: Any = None
                ) -> tuple[TrainCarry, Metrics]:
        """One iteration: a rollout and a learner update (for gradient-free learners: the
        candidates' episodes, then ``tell`` and the next ``ask``)."""
        params = self.env_params if env_params is None else env_params
        key = jax.random.fold_in(carry.key, carry.iteration)
        if self.population is not None:
            return self._search_iterate(carry, params, key)
        k_reset, k_roll, k_update = jax.random.split(key, 3)
        state = carry.learner_state

        def act_fn(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
            return self.learner.act(k, state, obs)  # type: ignore[no-any-return]

        if self.episode_mode:
            rc = shard_envs(reset_batch(k_reset, self._wrapped, params, self.num_envs),
                            self.layout)
            rc, batch = rollout_episodes(k_roll, self._wrapped, params, act_fn, rc,
                                         self.num_steps, self.learner.env_action)
        else:
            rc, batch = rollout_stream(k_roll, self._wrapped, params, act_fn, carry.rollout,
                                       self.num_steps, self.learner.env_action)
        rc, batch = shard_envs(rc, self.layout), shard_envs(batch, self.layout, axis=1)
        state, learner_metrics = self.learner.update(state, batch, k_update, hparams)
        summary = summarize_episodes(batch.episode)
        env_steps = carry.env_steps + jnp.sum(batch.valid).astype(jnp.float32)
        metrics = dict(learner_metrics)
        metrics.update(
            episode_return=summary.mean_return,
            episode_length=summary.mean_length,
            num_episodes=summary.num_episodes,
            env_steps=env_steps,
        )
        for name, value in batch.info.items():
            metrics[f"info/{name}"] = masked_mean(jnp.asarray(value, jnp.float32), batch.valid)
        new = TrainCarry(state, rc, carry.iteration + 1, env_steps, carry.key)
        return new, metrics

    def _search_iterate(self, carry: TrainCarry, params: Any, key: PRNGKey
                        ) -> tuple[TrainCarry, Metrics]:
        pop = self.population
        assert pop is not None
        k_reset, k_roll, k_update, k_center = jax.random.split(key, 4)
        state = carry.learner_state
        groups = pop.episodes_per_candidate if pop.common_random_numbers else None

        def act_fn(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
            return pop.act(k, state, obs)  # type: ignore[no-any-return]

        res = rollout_returns(k_roll, self.env, params, act_fn,
                              reset_batch(k_reset, self.env, params, self.num_envs, groups),
                              self.num_steps, self.learner.env_action, groups)
        state, learner_metrics = self.learner.update(state, res, k_update, None)
        env_steps = carry.env_steps + jnp.sum(res.lengths).astype(jnp.float32)
        metrics = dict(learner_metrics)
        metrics.update(
            episode_return=jnp.mean(res.returns),
            episode_length=jnp.mean(res.lengths.astype(jnp.float32)),
            num_episodes=jnp.asarray(self.num_envs, jnp.int32),
            env_steps=env_steps,
            simulated_steps=res.simulated_steps,
        )
        if pop.center_episodes > 0:
            metrics["center_return"] = jnp.mean(self.center_returns(k_center, state, params))
        return TrainCarry(state, carry.rollout, carry.iteration + 1, env_steps,
                          carry.key), metrics

    def center_returns(self, key: PRNGKey, learner_state: Any, env_params: Any = None
                       ) -> Array:
        """``[center_episodes]`` greedy returns of a gradient-free learner's current
        solution (fresh resets; the observation statistics are not updated)."""
        assert self.population is not None
        params = self.env_params if env_params is None else env_params
        k_reset, k_run = jax.random.split(key)
        n = self.population.center_episodes

        def act_fn(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
            return self.learner.act(k, learner_state, obs, True)  # type: ignore

        return rollout_returns(k_run, self.env, params, act_fn,
                               reset_batch(k_reset, self.env, params, n),
                               self.eval_max_steps, self.learner.env_action).returns

    def run(self, carry: TrainCarry, hparams: Any, num_iterations: int,
            env_params: Any = None, start: Array | None = None, limit: int | None = None
            ) -> tuple[TrainCarry, Metrics]:
        """``num_iterations`` iterations in one ``lax.scan``; metrics stacked ``[n]``.

        With ``start`` (the index of this chunk's first iteration, an unbatched scalar)
        and ``limit``, iterations from ``limit`` on leave the carry unchanged and give
        zero metrics: the driver's last chunk when the run does not divide into equal
        chunks (one compiled chunk serves them all).
        """

        def body(c: TrainCarry, _: None) -> tuple[TrainCarry, Metrics]:
            return self.iterate(c, hparams, env_params)

        if start is None or limit is None:
            return jax.lax.scan(body, carry, None, num_iterations)  # type: ignore

        example = jax.eval_shape(body, carry, None)[1]

        def masked(c: TrainCarry, i: Array) -> tuple[TrainCarry, Metrics]:
            def skip(c2: TrainCarry) -> tuple[TrainCarry, Metrics]:
                return c2, jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), example)

            return jax.lax.cond(start + i < limit, lambda c2: body(c2, None), skip, c)

        return jax.lax.scan(masked, carry, jnp.arange(num_iterations))  # type: ignore

    def evaluate(self, key: PRNGKey, learner_state: Any, env_params: Any = None,
                 num_episodes: int | None = None, deterministic: bool | None = None) -> Array:
        """Returns ``[N]`` of ``N`` evaluation episodes of the learner's policy."""
        params = self.env_params if env_params is None else env_params
        n = int(num_episodes if num_episodes is not None else self.config.eval_episodes)
        det = self.config.eval_deterministic if deterministic is None else deterministic

        def act_fn(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
            return self.learner.act(k, learner_state, obs, det)  # type: ignore[no-any-return]

        returns, _ = run_episodes(key, self.env, params, act_fn, n, self.eval_max_steps,
                                  self.learner.env_action)
        return returns

    def finish(self, carry: TrainCarry, env_params: Any = None) -> Array:
        """Final evaluation of a carry (``[eval_episodes]`` returns, empty if disabled)."""
        if self.config.eval_episodes <= 0:
            return jnp.zeros((0,), jnp.float32)
        k_eval = jax.random.fold_in(carry.key, _EVAL_STREAM)
        return self.evaluate(k_eval, carry.learner_state, env_params)

    def __call__(self, key: PRNGKey, hparams: Any, env_params: Any = None) -> TrainOutput:
        """The whole run: ``init``, ``num_iterations`` iterations, final evaluation.

        Args:
            key: the run's PRNG key (``jax.random.key(seed)``).
            hparams: the learner's hyperparameters (validated when they were built).
            env_params: environment params to use instead of the trainer's.

        Returns:
            ``TrainOutput`` with ``[num_iterations]`` metrics.
        """
        carry = self.init(key, hparams, env_params)
        carry, metrics = self.run(carry, hparams, self.num_iterations, env_params)
        return TrainOutput(carry.learner_state, metrics, self.finish(carry, env_params))

    def finalize(self, out: TrainOutput) -> TrainOutput:
        """The outputs as they are (``BatchedTrainer`` adds the run axis of one run)."""
        return out

    # -- checks before compiling ---------------------------------------------------------
    def check(self, hparams: Any, num_runs: int = 1) -> None:
        """Raise ``ValueError`` before compiling if the learner does not fit the
        environment (spaces, observation and action shapes) or the run cannot fit in
        memory. Traces the learner's ``init`` and ``act`` abstractly (no compilation)."""
        check_learner(self.env, self.learner, hparams)
        check_memory(self, num_runs)


def check_learner(env: Environment, learner: Learner, hparams: Any) -> None:
    """Raise ``ValueError`` if ``learner`` was built for other spaces than ``env``'s, or
    its ``act`` fails on (or returns actions that do not fit) the environment's spaces."""
    spec = env.spec
    if learner.spec is not None:
        for which in ("observation_space", "action_space"):
            mine, theirs = getattr(learner.spec, which), getattr(spec, which)
            if mine != theirs:
                raise ValueError(f"the learner was built for the {which.replace('_', ' ')} "
                                 f"{mine} but {env.name} has {theirs}")
    obs = jax.ShapeDtypeStruct((2,) + tuple(spec.observation_space.shape),
                               spec.observation_space.dtype)
    try:
        state = jax.eval_shape(learner.init, jax.random.key(0), hparams)
        action, _ = jax.eval_shape(lambda s, o: learner.act(jax.random.key(0), s, o),
                                   state, obs)
    except Exception as exc:
        raise ValueError(
            f"the learner cannot act on {env.name}'s observations (shape "
            f"{tuple(spec.observation_space.shape)}, {spec.observation_space.dtype}): "
            f"{type(exc).__name__}: {exc}") from exc
    want = (2,) + tuple(spec.action_space.shape)
    discrete = isinstance(spec.action_space, Discrete)
    if tuple(action.shape) != want or discrete != jnp.issubdtype(action.dtype, jnp.integer):
        raise ValueError(f"the learner's actions have shape {tuple(action.shape[1:])} and "
                         f"dtype {action.dtype}; {env.name}'s action space "
                         f"{spec.action_space} needs shape {want[1:]}"
                         f"{' integers' if discrete else ' floats'}")
    if discrete and learner.distribution is not None:
        dist = jax.eval_shape(learner.distribution, state, obs)
        logits = getattr(dist, "logits", None)
        n = spec.action_space.n  # type: ignore[union-attr]
        if logits is not None and logits.shape[-1] != n:
            raise ValueError(f"the learner's policy has {logits.shape[-1]} actions but "
                             f"{env.name} has {n}")


def machine_memory_bytes() -> int:
    """Physical memory of this machine (``os.sysconf``; 0 where unknown)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0


def rollout_bytes(trainer: Trainer, num_runs: int = 1) -> int:
    """Estimated bytes of the rollout buffers of ``num_runs`` runs: the ``[T, B]``
    transitions (observation, final observation, action, reward, flags, log-probability)
    and the environment states, held about three times (the buffer, its flattened copy
    and the update's working set)."""
    spec = trainer.env.spec

    def nbytes(space: Any) -> int:
        return int(np.prod(space.shape, dtype=np.int64)) * np.dtype(space.dtype).itemsize

    per_step = 2 * nbytes(spec.observation_space) + nbytes(spec.action_space) + 24
    state = jax.eval_shape(lambda k: trainer.env.reset(k, trainer.env_params),
                           jax.random.key(0))
    state_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state))
    steps = trainer.num_envs * trainer.num_steps
    return int(num_runs) * (3 * steps * per_step + 2 * trainer.num_envs * state_bytes)


def check_memory(trainer: Trainer, num_runs: int = 1) -> None:
    """Raise ``ValueError`` if ``rollout_bytes`` exceeds this machine's memory."""
    need = rollout_bytes(trainer, num_runs)
    have = machine_memory_bytes()
    if have and need > have:
        raise ValueError(
            f"the rollout of {num_runs} run(s) x num_envs={trainer.num_envs} x "
            f"num_steps={trainer.num_steps} needs about {need / 2**30:.1f} GiB "
            f"({need:,} bytes), more than this machine's {have / 2**30:.1f} GiB of memory; "
            "lower num_envs, num_steps or the number of runs")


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
        self.population = trainer.population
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


def _all_finite(tree: Any, nan_only: bool = False) -> Array:
    check = (lambda x: ~jnp.isnan(x)) if nan_only else jnp.isfinite
    leaves = [jnp.all(check(x)) for x in jax.tree.leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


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
        nan_only: only NaN counts (gradient-free methods keep -inf fitness on purpose).
    """
    first: NonFinite | None = None
    for name in sorted(metrics):
        if name in TRAINER_METRICS or name.startswith("info/"):
            continue
        values = np.asarray(metrics[name])
        if not np.issubdtype(values.dtype, np.inexact):
            continue
        bad = np.isnan(values) if nan_only else ~np.isfinite(values)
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
    if resume is None:
        carry = jax.block_until_ready(jax.jit(program.init)(key, hparams))
    else:
        carry = resume.carry
    # One compiled chunk serves every chunk; when the chunks do not divide the run, the
    # last one masks the iterations past its end.
    # The chunk takes and returns the carry's leaves (a flat list), so that the compiled
    # chunk's input shardings can be read back without rebuilding the carry's classes.
    leaves, hparams_leaves = jax.tree.leaves(carry), jax.tree.leaves(hparams)
    carry_def, hparams_def = jax.tree.structure(carry), jax.tree.structure(hparams)
    if done < num_iterations:  # (a resumed run that had ended compiles nothing)
        limit = num_iterations if num_iterations % chunk else None
        length = chunk

        def run_flat(leaves: list[Array], h: list[Array], i0: Array
                     ) -> tuple[list[Array], Metrics]:
            c, m = program.run(jax.tree.unflatten(carry_def, leaves),
                               jax.tree.unflatten(hparams_def, h), length, start=i0,
                               limit=limit)
            return jax.tree.leaves(c), m

        compiled = jax.jit(run_flat).lower(leaves, hparams_leaves,
                                           jnp.zeros((), jnp.int32)).compile()
        # On a mesh the partitioner may lay the carry out otherwise than it came in: every
        # chunk takes it as the compiled chunk wants it (nothing moves when it already is).
        carry_in = compiled.input_shardings[0][0]
        sharded = any(len(x.sharding.device_set) > 1 for x in leaves if hasattr(x, "sharding"))
        nan_only = program.population is not None
        finite_fn = jax.jit(lambda c: _finite_per_run(program, c, nan_only))
    compile_s = time.perf_counter() - t0
    chunks: list[dict[str, np.ndarray]] = [] if resume is None else [dict(resume.metrics)]
    start = time.perf_counter()
    offset = 0.0 if resume is None else float(resume.elapsed_s)
    first_done, steps0 = done, _steps_before(chunks, time_axis)
    while done < num_iterations:
        if sharded:
            leaves = jax.device_put(leaves, carry_in)
        leaves, metrics = compiled(leaves, hparams_leaves, jnp.asarray(done, jnp.int32))
        carry = jax.tree.unflatten(carry_def, leaves)
        host = {k: np.asarray(v) for k, v in to_host(metrics).items()}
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
            report = nonfinite_report(host, np.asarray(to_host(finite_fn(carry))), before,
                                      time_axis, nan_only)
            if report is not None:
                raise NonFiniteError(report, hooks.nonfinite(record, report),
                                     hooks.writes_checkpoints, time_axis == 1)
        if callback is not None:
            callback(progress)
        hooks.chunk(record)
    jax.block_until_ready(carry)
    run_s = time.perf_counter() - start
    metrics = {k: np.concatenate([c[k] for c in chunks], axis=time_axis) for k in chunks[0]}
    eval_returns = to_host(jax.jit(program.finish)(carry))
    total = float(np.sum(np.asarray(to_host(carry.env_steps))))
    # Spread over several processes, the state comes back whole on each (as numpy).
    state = to_host(carry.learner_state) if multiprocess() else carry.learner_state
    out = program.finalize(TrainOutput(state, metrics, eval_returns))
    return out, Timing(compile_s, run_s, total, (total - steps0) / max(run_s, 1e-9))


def _steps_before(chunks: list[dict[str, np.ndarray]], time_axis: int) -> float:
    """Environment steps (all runs) at the end of the last of ``chunks`` (0 if none)."""
    if not chunks or "env_steps" not in chunks[-1]:
        return 0.0
    steps = np.asarray(chunks[-1]["env_steps"])
    if steps.shape[time_axis] == 0:
        return 0.0
    return float(np.sum(np.take(steps, -1, axis=time_axis)))


def _finite_per_run(program: Trainer | BatchedTrainer, carry: TrainCarry, nan_only: bool
                    ) -> Array:
    """Whether each run's learner state is finite: ``[]`` for one run, ``[runs]``."""
    if isinstance(program, BatchedTrainer) and program.num_runs > 1:
        return jax.vmap(lambda s: _all_finite(s, nan_only))(  # type: ignore[no-any-return]
            carry.learner_state)
    return _all_finite(carry.learner_state, nan_only)


def broadcast_hparams(hparams: Any, num_runs: int) -> Any:
    """Give every leaf of ``hparams`` a leading axis of ``num_runs`` (for ``in_axes=0``).

    Scalar leaves are repeated; leaves that already have a leading axis of ``num_runs``
    (the swept values) are kept. ``ValueError`` for any other shape.
    """

    def fix(x: Any) -> Array:
        arr = jnp.asarray(x)
        if arr.ndim == 0:
            return jnp.broadcast_to(arr, (num_runs,))
        if arr.shape[0] != num_runs:
            raise ValueError(
                f"hyperparameter values of shape {arr.shape} do not match {num_runs} runs"
            )
        return arr

    return jax.tree.map(fix, hparams)


def sweep_grid(
    hparams: Any, values: dict[str, list[float]], num_seeds: int = 1
) -> tuple[Any, list[dict[str, float]]]:
    """Stack hyperparameters for a grid sweep: every combination, ``num_seeds`` runs each.

    Args:
        hparams: the base hyperparameters (a pytree dataclass).
        values: ``{field: [v1, v2, ...]}``; only numeric hyperparameter fields can be swept
            (settings that change shapes live in the static configs).
        num_seeds: runs per combination.

    Returns:
        ``(stacked, combos)``: hyperparameters with a leading axis of
        ``len(combos) * num_seeds`` runs (run ``i`` uses ``combos[i // num_seeds]``), and the
        list of combinations.

    Raises:
        ValueError: for a field that is not a hyperparameter, an empty list, or a value
            outside the field's range.
    """
    import dataclasses

    from pgjax.spec import grid

    fields = [f.name for f in dataclasses.fields(hparams)]
    for name, vals in values.items():
        if name not in fields:
            raise ValueError(
                f"cannot sweep {name!r}: only numeric hyperparameters can be vmapped "
                f"({', '.join(fields)}); settings that change shapes or loop lengths "
                "(num_envs, num_steps, network sizes) need separate runs"
            )
        if not vals:
            raise ValueError(f"sweep over {name!r} has no values")
    if int(num_seeds) < 1:
        raise ValueError(f"num_seeds={num_seeds!r} is not allowed: at least 1 seed")
    names = list(values)
    combos = grid(values)
    for combo in combos:  # each value checked against its declared range
        hparams.replace(**combo)
    num_runs = len(combos) * int(num_seeds)
    stacked = broadcast_hparams(hparams, num_runs)
    updates = {
        n: jnp.repeat(jnp.asarray([c[n] for c in combos], jnp.float32), int(num_seeds))
        for n in names
    }
    return stacked.replace(**updates), combos
