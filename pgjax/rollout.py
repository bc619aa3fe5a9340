"""Vectorised rollouts: ``lax.scan`` over time, ``vmap`` over environments."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pgjax.envs.core import Environment
from pgjax.envs.wrappers import AutoReset, EpisodeStats
from pgjax.normalize import pool_moments
from pgjax.ops import block_length, reset_memory, scan_blocks, select_rows
from pgjax.types import Array, EpisodeInfo, PRNGKey, Transition

ActFn = Callable[[PRNGKey, Any], tuple[Array, Array]]
ActionMap = Callable[[Array], Array] | None


class ResetPool(NamedTuple):
    """Fresh reset states drawn ahead in one batch and handed out, each once, where
    episodes end (``reset_pool``).

    Attributes:
        states: the states below ``AutoReset``, leaves ``[P, ...]``.
        obs: their first observations ``[P, *obs_shape]``.
        next: ``[]`` int32, the first state not yet handed out.
        key: the key of the next draw.
    """

    states: Any
    obs: Any
    next: Array
    key: PRNGKey

    @property
    def size(self) -> int:
        return int(jax.tree.leaves(self.obs)[0].shape[0])


class RolloutCarry(NamedTuple):
    """Environment states and current observations of ``B`` parallel environments, the
    policy's memory of each (``None`` for a memoryless policy) and the pool of fresh
    resets (``None``: each ended environment resets in its step)."""

    env_state: Any
    obs: Any
    memory: Any = None
    pool: ResetPool | None = None


def draw_pool(key: PRNGKey, env: Environment, env_params: Any, size: int) -> ResetPool:
    """``size`` fresh resets of ``env``, the environment below ``training_env``'s
    ``AutoReset`` (each from its own key), none handed out yet."""
    pool = reset_with_pool(key, env, env_params, 0, size).pool
    assert pool is not None
    return pool


def reset_with_pool(key: PRNGKey, env: Environment, env_params: Any, num_envs: int,
                    pool_size: int) -> RolloutCarry:
    """``num_envs`` reset environments and a pool of ``pool_size`` more fresh resets, all
    drawn in one batched reset (one reset in the compiled program, not two)."""
    below = env.below_autoreset()
    if below is None:
        raise ValueError(f"a reset pool needs an automatic reset at the top of the stack "
                         f"(training_env); got {env!r}")
    k_draw, k_next = jax.random.split(key)
    states, ts = jax.vmap(below.reset, in_axes=(0, None))(
        jax.random.split(k_draw, num_envs + pool_size), env_params)

    def head(x: Array) -> Array:
        return x[:num_envs]

    def tail(x: Array) -> Array:
        return x[num_envs:]

    pool = ResetPool(jax.tree.map(tail, states), jax.tree.map(tail, ts.obs),
                     jnp.zeros((), jnp.int32), k_next)
    return RolloutCarry(jax.tree.map(head, states), jax.tree.map(head, ts.obs), pool=pool)


def reset_from_pool(env: Environment, env_params: Any, pool: ResetPool, state: Any, ts: Any
                    ) -> tuple[Any, Any, ResetPool]:
    """Continue the ``B`` environments whose step ended an episode from the pool's next
    unused states, in order of the environment index (``AutoReset`` does the same with a
    reset drawn in the step); ``ts.obs`` becomes their first observation. When the pool
    has fewer unused states than ended episodes it is drawn again first (``P >= B``), so
    no state is handed out twice.

    Returns:
        ``(states[B], ts, pool)``.
    """
    done = ts.terminated | ts.truncated
    size = pool.size
    need = jnp.sum(done, dtype=jnp.int32)
    pool = jax.lax.cond(pool.next + need > size,
                        lambda p: draw_pool(p.key, env, env_params, size), lambda p: p, pool)
    index = jnp.where(done, pool.next + jnp.cumsum(done, dtype=jnp.int32) - 1, 0)
    fresh = jax.tree.map(lambda x: x[index], (pool.states, pool.obs))
    state = select_rows(done, fresh[0], state)
    obs = select_rows(done, fresh[1], ts.obs)
    return state, ts._replace(obs=obs), pool._replace(next=pool.next + need)


def training_env(env: Environment, episode_mode: bool = False) -> Environment:
    """The wrapper stack rollouts run on: ``AutoReset(EpisodeStats(env))``.

    In episode mode only the first episode of each environment counts and later steps are
    padding, so no automatic reset is needed: ``EpisodeStats(env)``.
    """
    return EpisodeStats(env) if episode_mode else AutoReset(EpisodeStats(env))


def reset_batch(key: PRNGKey, env: Environment, env_params: Any, num_envs: int,
                key_groups: int | None = None) -> RolloutCarry:
    """Reset ``num_envs`` environments; leaves get a leading ``[B]``.

    With ``key_groups`` ``E``, environment ``b`` resets with the key of ``b mod E`` (the
    common random numbers of ``rollout_returns``' candidate-major slots); ``None``:
    independent keys.
    """
    keys = jax.random.split(key, key_groups or num_envs)
    if key_groups is not None:
        keys = keys[jnp.arange(num_envs) % key_groups]
    state, ts = jax.vmap(env.reset, in_axes=(0, None))(keys, env_params)
    return RolloutCarry(state, ts.obs)


def _step_fn(env: Environment, env_params: Any, act_fn: ActFn, episode_mode: bool,
             env_action: ActionMap = None
             ) -> Callable[..., tuple[RolloutCarry, Array, Transition]]:
    """One step of ``B`` environments: act, step (on ``env_action(action)``), record the
    transition (with the learner's own action). A carry with memory calls
    ``act_fn(key, obs, memory) -> (action, log_prob, memory)`` and resets the memory where
    the episode ended."""

    def one_step(c: RolloutCarry, alive: Array, xs: tuple[PRNGKey, PRNGKey, Any]
                 ) -> tuple[RolloutCarry, Array, Transition]:
        k_act, step_keys, predrawn = xs
        memory = None
        if c.memory is None:
            action, log_prob = act_fn(k_act, c.obs)
        else:
            action, log_prob, memory = act_fn(k_act, c.obs, c.memory)  # type: ignore[call-arg,misc]
        to_env = action if env_action is None else env_action(action)
        pool = c.pool
        if pool is None:
            env_state, ts = jax.vmap(env.step, in_axes=(0, 0, 0, None, 0))(
                step_keys, c.env_state, to_env, env_params, predrawn)
        else:  # the step below the automatic reset, then the ended ones from the pool
            below = env.below_autoreset()
            assert below is not None
            env_state, ts = jax.vmap(below.step, in_axes=(0, 0, 0, None, 0))(
                step_keys, c.env_state, to_env, env_params, predrawn)
            env_state, ts, pool = reset_from_pool(env, env_params, pool, env_state, ts)
        info = dict(ts.info)
        episode: EpisodeInfo = info.pop("episode")
        done = ts.terminated | ts.truncated
        trans = Transition(
            obs=c.obs,
            action=action,
            reward=ts.reward,
            terminated=ts.terminated,
            truncated=ts.truncated,
            final_obs=ts.final_obs,
            valid=alive,
            log_prob=log_prob,
            episode=episode._replace(done=episode.done & alive),
            info=info,
            memory=c.memory,
        )
        still = alive & ~done if episode_mode else alive
        if memory is not None:
            memory = reset_memory(memory, done)
        return RolloutCarry(env_state, ts.obs, memory, pool), still, trans

    return one_step


def _step_inputs(key: PRNGKey, env: Environment, env_params: Any, carry: RolloutCarry,
                 num_steps: int, predraw: bool) -> tuple[Any, Array]:
    """The per-step inputs ``(act_keys[T], env_keys[T, B], predrawn)`` and ``alive[B]``.

    All keys of the rollout come from one batched split, and what the environment draws
    ahead from one batched call: on CPU each small threefry call costs microseconds, more
    than a CartPole step.
    """
    num_envs = jax.tree.leaves(carry.obs)[0].shape[0]
    keys = jax.random.split(key, (num_steps, num_envs + 1))
    act_keys, env_keys = keys[:, 0], keys[:, 1:]
    predrawn = None
    if predraw:  # with a pool, the resets come from it: only what is below draws ahead
        below = (env.below_autoreset() if carry.pool is not None else None) or env
        env_keys, predrawn = below.predraw(env_keys, env_params)
    return (act_keys, env_keys, predrawn), jnp.ones((num_envs,), bool)


def rollout_stream(
    key: PRNGKey,
    env: Environment,
    env_params: Any,
    act_fn: ActFn,
    carry: RolloutCarry,
    num_steps: int,
    env_action: ActionMap = None,
) -> tuple[RolloutCarry, Transition]:
    """Collect ``num_steps`` steps from each of ``B`` continuing environments.

    Args:
        key: PRNG key.
        env: the environment with episode statistics and automatic resets
            (``training_env``); whatever it can draw ahead (``env.predraw``: the resets of
            an ``AutoReset`` anywhere in the stack) is drawn for all ``T x B`` steps
            before the loop.
        env_params: its params (shared by the batch).
        act_fn: ``act_fn(key, obs[B, ...]) -> (action[B, ...], log_prob[B])``.
        carry: states and observations of the ``B`` environments.
        num_steps: ``T``.
        env_action: the map from ``act_fn``'s actions to the environment's (the
            learner's ``env_action``: clipping or squashing into a ``Box``); the
            ``Transition`` keeps ``act_fn``'s actions. ``None``: the identity.

    Returns:
        The new carry and a ``Transition`` with leaves ``[T, B, ...]``.
    """
    xs, alive0 = _step_inputs(key, env, env_params, carry, num_steps, predraw=True)
    one_step = _step_fn(env, env_params, act_fn, False, env_action)

    def scan_step(c: RolloutCarry, step_xs: Any) -> tuple[RolloutCarry, Transition]:
        c, _, trans = one_step(c, alive0, step_xs)
        return c, trans

    return jax.lax.scan(scan_step, carry, xs)  # type: ignore[no-any-return]


class _EpisodesCarry(NamedTuple):
    """The scan carry of ``rollout_episodes``: the environments and which still run."""

    rollout: RolloutCarry
    alive: Array


def rollout_episodes(
    key: PRNGKey,
    env: Environment,
    env_params: Any,
    act_fn: ActFn,
    carry: RolloutCarry,
    num_steps: int,
    env_action: ActionMap = None,
) -> tuple[RolloutCarry, Transition]:
    """The first episode of each of ``B`` environments, cut at ``num_steps`` steps.

    Steps after an environment's episode ended are padding (``valid = False``, zeros); an
    episode still running at step ``T - 1`` is marked ``truncated`` there (a cut, not a
    terminal). The loop stops as soon as every episode has ended; the keys of step ``t``
    are those a full scan would use.

    Args:
        key, env, env_params, act_fn, carry, num_steps, env_action: as for
            ``rollout_stream`` (the environment needs no automatic reset:
            ``training_env(env, episode_mode=True)``).

    Returns:
        The carry after the last step run and a ``Transition`` with leaves ``[T, B, ...]``.
    """
    xs, alive0 = _step_inputs(key, env, env_params, carry, num_steps, predraw=False)
    one_step = _step_fn(env, env_params, act_fn, True, env_action)

    def scan_step(state: _EpisodesCarry, step_xs: Any) -> tuple[_EpisodesCarry, Transition]:
        c, a, trans = one_step(state.rollout, state.alive, step_xs)
        return _EpisodesCarry(c, a), trans

    # Steps run in blocks, so the buffer is written once per block and the loop can stop
    # early.
    final, _, batch = scan_blocks(scan_step, _EpisodesCarry(carry, alive0), xs, num_steps,
                                  lambda _, state: jnp.any(state.alive), keep_outputs=True)
    carry = final.rollout
    last = batch.valid[-1] & ~batch.terminated[-1] & ~batch.truncated[-1]
    batch = batch._replace(truncated=batch.truncated.at[-1].set(batch.truncated[-1] | last))
    return carry, batch


class EpisodeSummary(NamedTuple):
    """Statistics of the episodes completed in a batch (NaN where none completed)."""

    mean_return: Array
    mean_length: Array
    num_episodes: Array


def summarize_episodes(episode: EpisodeInfo) -> EpisodeSummary:
    """Mean return and length over completed episodes only (``[T, B]`` leaves in)."""
    done = episode.done
    n = jnp.sum(done)
    denom = jnp.maximum(n, 1)
    nan = jnp.asarray(jnp.nan, jnp.float32)
    mean_ret = jnp.where(n > 0, jnp.sum(jnp.where(done, episode.episode_return, 0.0)) / denom, nan)
    mean_len = jnp.where(n > 0, jnp.sum(jnp.where(done, episode.episode_length, 0)) / denom, nan)
    return EpisodeSummary(mean_ret, mean_len, n)


def run_episodes(
    key: PRNGKey,
    env: Environment,
    env_params: Any,
    act_fn: ActFn,
    num_episodes: int,
    max_steps: int,
    env_action: ActionMap = None,
    initial_memory: Callable[[int], Any] | None = None,
) -> tuple[Array, Array]:
    """Run ``num_episodes`` episodes in parallel from fresh resets, each cut at ``max_steps``.

    ``env_action`` maps ``act_fn``'s actions to the environment's (see ``rollout_stream``).
    With ``initial_memory`` (a policy with memory, ``Learner.initial_memory``) each
    episode starts from it and ``act_fn`` is ``act_fn(key, obs, memory) -> (action,
    log_prob, memory)``.

    Returns:
        ``(returns[N], lengths[N])``, undiscounted; an episode still running at
        ``max_steps`` counts as ended there.
    """
    wrapped = training_env(env, episode_mode=True)
    k_reset, k_run = jax.random.split(key)
    carry = reset_batch(k_reset, wrapped, env_params, num_episodes)
    if initial_memory is not None:
        carry = carry._replace(memory=initial_memory(num_episodes))
    _, batch = rollout_episodes(k_run, wrapped, env_params, act_fn, carry, max_steps,
                                env_action)
    valid = batch.valid
    returns = jnp.sum(jnp.where(valid, batch.reward, 0.0), axis=0)
    lengths = jnp.sum(valid, axis=0)
    return returns, lengths


class EpisodeReturns(NamedTuple):
    """Per-episode results of ``rollout_returns`` (no per-step buffer is kept).

    Attributes:
        returns: ``[B]`` undiscounted returns.
        lengths: ``[B]`` live steps of each episode.
        obs_count: ``[]`` observations acted on (live steps of all episodes).
        obs_mean: ``[*obs_shape]`` mean of those observations.
        obs_var: ``[*obs_shape]`` their (population) variance.
        simulated_steps: ``[]`` environment steps computed, padding included (a loop that
            stops early simulates fewer than ``B x T``). Under ``vmap`` (several runs) the
            batched loop runs until every run's episodes have ended, so each run's count
            is a lower bound on what the batch computed.
    """

    returns: Array
    lengths: Array
    obs_count: Array
    obs_mean: Any
    obs_var: Any
    simulated_steps: Array


class _ReturnsCarry(NamedTuple):
    """The scan carry of ``rollout_returns``: the environments and the per-environment
    sums (observations as offsets from the first one)."""

    env_state: Any
    obs: Any
    alive: Array
    ret: Array
    length: Array
    obs_sum: Array
    obs_sq: Array


def rollout_returns(
    key: PRNGKey,
    env: Environment,
    env_params: Any,
    act_fn: ActFn,
    carry: RolloutCarry,
    num_steps: int,
    env_action: ActionMap = None,
    key_groups: int | None = None,
) -> EpisodeReturns:
    """The first episode of each of ``B`` environments, cut at ``num_steps``: returns,
    lengths and the statistics of the observations seen, without a per-step buffer.

    The fitness evaluation of gradient-free search: the loop (blocks of a ``lax.scan``
    inside a ``while_loop``) stops once every episode has ended.

    Args:
        key: PRNG key of the actions and environment steps.
        env: the environment (no automatic reset, no episode statistics needed).
        env_params: its params.
        act_fn: ``act_fn(key, obs[B, ...]) -> (action[B, ...], _)``.
        carry: the ``B`` reset environments.
        num_steps: ``T``, the cut.
        env_action: the map to the environment's actions (see ``rollout_stream``).
        key_groups: with ``E``, environment ``b`` steps with the keys of ``b mod E``
            (common random numbers: candidate-major slots ``[P, E]`` see the same noise);
            ``None``: independent keys.

    Returns:
        ``EpisodeReturns``.
    """
    num_envs = jax.tree.leaves(carry.obs)[0].shape[0]
    width = num_envs if key_groups is None else int(key_groups)
    keys = jax.random.split(key, (num_steps, width + 1))
    act_keys, env_keys = keys[:, 0], keys[:, 1:]
    if key_groups is not None:
        env_keys = jnp.tile(env_keys, (1, num_envs // width))
    # Observations are summed as offsets from each environment's first one, so the
    # per-environment variance keeps its digits when the mean is large next to the spread.
    obs0 = jnp.asarray(carry.obs, jnp.float32)
    zeros_obs = jnp.zeros_like(obs0)

    def one_step(acc: _ReturnsCarry, xs: tuple[PRNGKey, PRNGKey]
                 ) -> tuple[_ReturnsCarry, None]:
        k_act, step_keys = xs
        action, _ = act_fn(k_act, acc.obs)
        to_env = action if env_action is None else env_action(action)
        env_state, ts = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            step_keys, acc.env_state, to_env, env_params)
        # jnp.where, not a multiplication by the mask: an ended episode keeps stepping and
        # may produce NaN (a diverged simulation), which must not leak into the sums.
        d = jnp.asarray(acc.obs, jnp.float32) - obs0
        live_obs = acc.alive.reshape((-1,) + (1,) * (d.ndim - 1))
        d = jnp.where(live_obs, d, 0.0)
        done = ts.terminated | ts.truncated
        return _ReturnsCarry(
            env_state, ts.obs, acc.alive & ~done,
            acc.ret + jnp.where(acc.alive, ts.reward, 0.0),
            acc.length + acc.alive.astype(jnp.int32), acc.obs_sum + d, acc.obs_sq + d * d,
        ), None

    acc0 = _ReturnsCarry(carry.env_state, carry.obs, jnp.ones((num_envs,), bool),
                         jnp.zeros((num_envs,), jnp.float32), jnp.zeros((num_envs,), jnp.int32),
                         zeros_obs, zeros_obs)
    acc, blocks, _ = scan_blocks(one_step, acc0, (act_keys, env_keys), num_steps,
                                 lambda _, a: jnp.any(a.alive))
    # Per-environment moments, merged across environments (Chan et al.).
    n_b = acc.length.astype(jnp.float32).reshape((-1,) + (1,) * (obs0.ndim - 1))
    offset = acc.obs_sum / jnp.maximum(n_b, 1.0)
    mean_b = obs0 + offset
    var_b = jnp.maximum(acc.obs_sq / jnp.maximum(n_b, 1.0) - offset**2, 0.0)
    count = jnp.sum(acc.length).astype(jnp.float32)
    _, mean, var = pool_moments(n_b, mean_b, var_b)
    return EpisodeReturns(acc.ret, acc.length, count, mean, var,
                          (blocks * block_length(num_steps) * num_envs).astype(jnp.float32))
