"""The one training loop: ``Trainer`` (one run's pure pieces), its configs and shape, the
checks before compiling, and the sweep's stacked hyperparameters."""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.core import Environment
from pgjax.envs.spaces import Discrete
from pgjax.ops import all_finite, masked_mean
from pgjax.rollout import (
    RolloutCarry,
    reset_batch,
    reset_with_pool,
    rollout_episodes,
    rollout_stream,
    run_episodes,
    summarize_episodes,
    training_env,
)
from pgjax.settings import check_fields, setting
from pgjax.sharding import DeviceLayout, shard_envs
from pgjax.types import Array, Learner, Loop, Metrics, PRNGKey, RunShape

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
    reset_pool: int = setting(0, "fresh resets drawn ahead, in units of num_envs, and "
                              "handed out once each where episodes end, drawn again when "
                              "used up (streaming learners; 0: each ended environment "
                              "resets in its step, which costs a reset of every "
                              "environment per step under vmap)", low=0)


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


@dataclass(frozen=True)
class GradientLoop:
    """A gradient learner's loop (``pgjax.types.Loop``): a rollout (whole episodes from
    fresh resets, or ``T`` steps of continuing environments) and ``learner.update`` on its
    transitions."""

    episode_mode: bool

    @property
    def nan_only(self) -> bool:
        return False

    @property
    def num_envs(self) -> None:
        return None  # the run shape's

    @property
    def splits_envs(self) -> bool:
        return True

    def state_finite(self, learner_state: Any) -> Array:
        return all_finite(learner_state)  # parameters, optimiser state, statistics

    def rollout_env(self, env: Environment) -> Environment:
        # whole episodes need no automatic reset
        return training_env(env, episode_mode=self.episode_mode)

    def iterate(self, trainer: Trainer, key: PRNGKey, carry: TrainCarry, hparams: Any,
                params: Any) -> tuple[TrainCarry, Metrics]:
        learner, env, layout = trainer.learner, trainer._wrapped, trainer.layout
        k_reset, k_roll, k_update = jax.random.split(key, 3)
        state = carry.learner_state

        def act_fn(k: PRNGKey, obs: Any, *memory: Any) -> Any:
            return learner.act(k, state, obs, False, *memory)

        if self.episode_mode:
            rc = reset_batch(k_reset, env, params, trainer.num_envs)
            if learner.initial_memory is not None:
                rc = rc._replace(memory=learner.initial_memory(trainer.num_envs))
            rc = shard_envs(rc, layout)
            rc, batch = rollout_episodes(k_roll, env, params, act_fn, rc, trainer.num_steps,
                                         learner.env_action)
        else:
            rc, batch = rollout_stream(k_roll, env, params, act_fn, carry.rollout,
                                       trainer.num_steps, learner.env_action)
        rc, batch = shard_envs(rc, layout), shard_envs(batch, layout, axis=1)
        state, learner_metrics = learner.update(state, batch, k_update, hparams)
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
        return TrainCarry(state, rc, carry.iteration + 1, env_steps, carry.key), metrics

    def describe(self, trainer: Trainer) -> str:
        steps = trainer.num_iterations * trainer.steps_per_iteration
        budget = trainer.settings.get("total_steps", steps)
        rounded = (f" (total_steps {budget:,} rounded up to whole rollouts)"
                   if steps != budget else "")
        return (f"{trainer.num_iterations} iterations of {trainer.num_envs} envs x "
                f"{trainer.num_steps} steps = {steps:,} steps per run{rounded}")


# The loops of gradient learners that bring none of their own (``Learner.loop is None``),
# by ``rollout_mode``.
GRADIENT_LOOPS = {"episodes": GradientLoop(True), "stream": GradientLoop(False)}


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
        if learner.loop is None and learner.rollout_mode not in GRADIENT_LOOPS:
            raise ValueError(f"rollout_mode={learner.rollout_mode!r} needs the learner's own "
                             f"loop; the trainer's are {', '.join(GRADIENT_LOOPS)}")
        self.loop: Loop = learner.loop or GRADIENT_LOOPS[learner.rollout_mode]
        self.nan_only = self.loop.nan_only
        # (a Loop written before state_finite existed: every float of the state finite)
        self.state_finite = getattr(self.loop, "state_finite", all_finite)
        self.num_envs = int(shape.num_envs)
        self.num_steps = int(shape.num_steps)
        self.num_iterations = int(shape.num_iterations)
        self.steps_per_iteration = self.num_envs * self.num_steps
        self.eval_max_steps = int(
            config.eval_max_steps or env.max_episode_steps or self.num_steps
        )
        self._wrapped = self.loop.rollout_env(env)
        # the reset pool's size in states (0: none): streaming rollouts only
        units = int(getattr(config, "reset_pool", 0) or 0)
        stream = isinstance(self.loop, GradientLoop) and not self.loop.episode_mode
        if units and not stream:
            raise ValueError(f"reset_pool={units} applies to learners of continuing "
                             "rollouts (rollout_mode 'stream': ppo, a2c, trpo, ...); this "
                             f"one's rollouts are {learner.rollout_mode!r} (whole episodes "
                             "from fresh resets): use reset_pool=0")
        self.reset_pool_size = units * self.num_envs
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
        if self.reset_pool_size:
            rollout = reset_with_pool(k_env, self._wrapped, params, self.num_envs,
                                      self.reset_pool_size)
        else:
            rollout = reset_batch(k_env, self._wrapped, params, self.num_envs)
        if self.learner.initial_memory is not None:
            rollout = rollout._replace(memory=self.learner.initial_memory(self.num_envs))
        return TrainCarry(
            learner_state=self.learner.init(k_learner, hparams),
            rollout=shard_envs(rollout, self.layout),
            iteration=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.float32),
            key=k_run,
        )

    def iterate(self, carry: TrainCarry, hparams: Any, env_params: Any = None
                ) -> tuple[TrainCarry, Metrics]:
        """One iteration, the method's own (``Learner.loop``): for gradient learners a
        rollout and an update, for gradient-free ones the candidates' episodes, then
        ``tell`` and the next ``ask``. Its randomness is ``fold_in(run_key, iteration)``."""
        params = self.env_params if env_params is None else env_params
        key = jax.random.fold_in(carry.key, carry.iteration)
        return self.loop.iterate(self, key, carry, hparams, params)  # type: ignore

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

        def act_fn(k: PRNGKey, obs: Any, *memory: Any) -> Any:
            return self.learner.act(k, learner_state, obs, det, *memory)

        returns, _ = run_episodes(key, self.env, params, act_fn, n, self.eval_max_steps,
                                  self.learner.env_action, self.learner.initial_memory)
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
        def act(s: Any, o: Any) -> Any:
            memory = () if learner.initial_memory is None else (learner.initial_memory(2),)
            return learner.act(jax.random.key(0), s, o, False, *memory)

        action = jax.eval_shape(act, state, obs)[0]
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

