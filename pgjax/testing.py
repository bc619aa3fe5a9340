"""``check_env``: a public contract check for pgjax environments."""

from __future__ import annotations

from typing import Any, NoReturn

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.core import Environment
from pgjax.envs.wrappers import AutoReset
from pgjax.types import TimeStep

# Float comparisons of values computed twice (final_obs against obs, a vmapped step against
# single steps): XLA may evaluate the same expression twice, or fuse it differently, and
# differ in the last bits. ``|a - b| <= ATOL + RTOL * |b|`` allows ~80 float32 ulps.
RTOL = 1e-5
ATOL = 1e-6


class EnvCheckError(AssertionError):
    """Raised by ``check_env`` with every contract violation it found."""


def _finite(tree: Any) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x, np.float64)))) for x in jax.tree.leaves(tree))


def _close(a: Any, b: Any) -> bool:
    """Same structure and shapes; floats equal within ``RTOL``/``ATOL``, the rest exactly."""
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    if not _same_structure(a, b):
        return False
    for x, y in zip(leaves_a, leaves_b, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape:
            return False
        if np.issubdtype(x.dtype, np.inexact) or np.issubdtype(y.dtype, np.inexact):
            if not np.allclose(x, y, rtol=RTOL, atol=ATOL, equal_nan=True):
                return False
        elif not np.array_equal(x, y):
            return False
    return True


def _same_structure(a: Any, b: Any) -> bool:
    tree_a: Any = jax.tree.structure(a)
    return bool(tree_a == jax.tree.structure(b))


def _typename(x: Any) -> str:
    return f"{x.dtype}{list(x.shape)}"


def _leaf_types(tree: Any) -> dict[str, str]:
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(path): _typename(leaf) for path, leaf in flat}


def _compare(what: str, reset_tree: Any, step_tree: Any) -> list[str]:
    """Differences between what reset and step return, leaf by leaf."""
    if _same_structure(reset_tree, step_tree):
        types_r, types_s = _leaf_types(reset_tree), _leaf_types(step_tree)
        diffs = [f"{what}{k}: reset {types_r[k]}, step {types_s[k]}"
                 for k in types_r if types_r[k] != types_s[k]]
    else:
        diffs = [f"{what} structure: reset {jax.tree.structure(reset_tree)}, "
                 f"step {jax.tree.structure(step_tree)}"]
    return [
        f"reset and step return different {d}; a jitted step fed its own output needs the "
        "same structure, shapes and dtypes" for d in diffs
    ]


def _timestep_problems(where: str, ts: Any) -> list[str]:
    """Type problems of a (possibly abstract) ``TimeStep`` returned by ``where``."""
    problems = []
    for flag in ("terminated", "truncated"):
        x = getattr(ts, flag)
        if not hasattr(x, "dtype") or x.dtype != jnp.bool_ or x.shape != ():
            got = _typename(x) if hasattr(x, "dtype") else type(x).__name__
            problems.append(
                f"{where}: TimeStep.{flag} is {got}; it must be a bool scalar (bool[]), "
                f"for example jnp.asarray({flag}, bool)"
            )
    r = ts.reward
    if not hasattr(r, "dtype") or r.dtype != jnp.float32 or r.shape != ():
        got = _typename(r) if hasattr(r, "dtype") else type(r).__name__
        problems.append(
            f"{where}: TimeStep.reward is {got}; it must be a float32 scalar (float32[]), "
            "for example jnp.asarray(reward, jnp.float32)"
        )
    if not isinstance(ts.info, dict):
        problems.append(
            f"{where}: TimeStep.info is {ts.info!r:.60}, a {type(ts.info).__name__}; it must "
            "be a dict (empty, {}, when there is nothing to report)"
        )
    if _leaf_types(ts.obs) != _leaf_types(ts.final_obs) or not _same_structure(
        ts.obs, ts.final_obs
    ):
        problems.append(
            f"{where}: TimeStep.final_obs ({_leaf_types(ts.final_obs)}) and TimeStep.obs "
            f"({_leaf_types(ts.obs)}) must have the same structure, shapes and dtypes"
        )
    return problems


def _is_output(out: Any) -> bool:
    return isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], TimeStep)


def _raise(env: Environment, problems: list[str]) -> NoReturn:
    listing = "\n  - ".join(dict.fromkeys(problems))
    raise EnvCheckError(f"{env!r} breaks the environment contract:\n  - {listing}")


def _abstract_problems(env: Environment, params: Any, key: jax.Array) -> list[str]:
    """Types first, abstractly (no computation): a wrong dtype or structure would otherwise
    pass the value checks and fail later in training with a scan-carry error."""
    problems: list[str] = []
    act_space = env.action_space
    try:
        reset_out = jax.eval_shape(lambda k: env.reset(k, params), key)
    except Exception as exc:
        _raise(env, [f"reset failed under jit: {type(exc).__name__}: {exc}"])
    if not _is_output(reset_out):
        _raise(env, [f"reset must return (state, TimeStep), got {reset_out!r:.200}"])
    problems += _timestep_problems("reset", reset_out[1])
    try:
        step_out = jax.eval_shape(
            lambda k, s, a: env.step(k, s, a, params), key, reset_out[0], act_space.dummy()
        )
    except Exception as exc:
        _raise(env, [*problems, f"step failed under jit: {type(exc).__name__}: {exc}"])
    if not _is_output(step_out):
        _raise(env, [*problems, f"step must return (state, TimeStep), got {step_out!r:.200}"])
    problems += _timestep_problems("step", step_out[1])
    problems += _compare("state", reset_out[0], step_out[0])
    problems += _compare("TimeStep", reset_out[1], step_out[1])

    return problems


def _walk_problems(env: Environment, params: Any, key: jax.Array, num_steps: int
                   ) -> list[str]:
    """A random walk of ``num_steps`` jitted steps with automatic resets: spaces, finite
    values, flags, ``final_obs``, determinism, no key in the state, one trace."""
    problems: list[str] = []
    obs_space, act_space = env.observation_space, env.action_space
    traces = {"step": 0}
    auto = AutoReset(env)

    def step(key: jax.Array, state: Any, action: Any) -> Any:
        traces["step"] += 1
        return auto.step(key, state, action, params)

    reset = jax.jit(lambda k: env.reset(k, params))
    jstep = jax.jit(step)
    state, ts = reset(key)
    if any(jnp.issubdtype(jnp.asarray(x).dtype, jax.dtypes.prng_key)
           for x in jax.tree.leaves(state)):
        problems.append("the environment state holds a PRNG key; keys must be arguments")
    if not bool(obs_space.contains(ts.obs)):
        problems.append(f"reset observation {np.asarray(ts.obs)} is outside {obs_space}")
    if bool(ts.terminated) or bool(ts.truncated):
        problems.append("reset returned a terminated or truncated time step")
    state2, ts2 = reset(key)
    if not all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(ts), jax.tree.leaves(ts2),
                                                      strict=True)):
        problems.append("reset with the same key gave different results")
    num_before = len(problems)
    try:
        for i in range(num_steps):
            k_act, k_step = jax.random.split(jax.random.fold_in(key, i))
            action = act_space.sample(k_act)
            if not bool(act_space.contains(action)):
                problems.append(f"action_space.sample gave {action} outside {act_space}")
                break
            state, ts = jstep(k_step, state, action)
            where = f"step {i}"
            if not bool(obs_space.contains(ts.obs)):
                problems.append(f"{where}: observation {np.asarray(ts.obs)} outside {obs_space}")
            if not bool(obs_space.contains(ts.final_obs)):
                problems.append(
                    f"{where}: final_obs {np.asarray(ts.final_obs)} outside {obs_space}"
                )
            if not (_finite(ts.obs) and _finite(ts.reward) and _finite(ts.final_obs)):
                problems.append(f"{where}: non-finite observation or reward")
            if bool(ts.terminated) and bool(ts.truncated):
                problems.append(f"{where}: terminated and truncated are both true")
            done = bool(ts.terminated) or bool(ts.truncated)
            if not done and not _close(ts.final_obs, ts.obs):
                problems.append(
                    f"{where}: final_obs differs from obs without an episode end "
                    f"(beyond rtol={RTOL}, atol={ATOL})"
                )
            if len(problems) > num_before:
                break
    except Exception as exc:  # a failure to step under jit is itself a contract violation
        problems.append(f"stepping under jit with AutoReset failed: {type(exc).__name__}: {exc}")
    if traces["step"] > 1:
        problems.append(f"the jitted step was traced {traces['step']} times, expected once")

    return problems


def _vmap_problems(env: Environment, params: Any, key: jax.Array, num_steps: int,
                   num_envs: int) -> list[str]:
    """A vmapped reset and step of ``num_envs`` environments equal the single ones."""
    problems: list[str] = []
    act_space = env.action_space
    keys = jax.random.split(jax.random.fold_in(key, num_steps + 1), num_envs)
    try:
        states, tss = jax.jit(jax.vmap(lambda k: env.reset(k, params)))(keys)
        actions = jax.vmap(act_space.sample)(keys)
        vstep = jax.jit(jax.vmap(lambda k, s, a: env.step(k, s, a, params)))
        _, vts = vstep(keys, states, actions)
        # one jitted function for all j: a new lambda per j would compile num_envs times
        single = jax.jit(lambda k, s, a: env.step(k, s, a, params))
        for j in range(num_envs):
            s_j = jax.tree.map(lambda x, j=j: x[j], states)
            _, ts_j = single(keys[j], s_j, actions[j])
            got = jax.tree.map(lambda x, j=j: x[j], vts)
            if not _close(got, ts_j):
                problems.append("vmapped step differs from the single-environment step")
                break
    except Exception as exc:  # a failure to vmap is itself a contract violation
        problems.append(f"vmap over reset/step failed: {type(exc).__name__}: {exc}")
    return problems


def check_env(
    env: Environment, params: Any, num_steps: int = 200, num_envs: int = 4, seed: int = 0
) -> None:
    """Check that ``env`` keeps the pgjax environment contract.

    Checks: ``reset`` and ``step`` return ``(state, TimeStep)`` with the same structure,
    shapes and dtypes (so a jitted step can be fed its own output), ``terminated`` and
    ``truncated`` bool scalars, ``reward`` a float32 scalar and ``info`` a dict; they run
    under ``jit`` and ``vmap``; a vmapped step equals the single steps; observations lie in
    the observation space and random actions in the action space; rewards and observations
    are finite; ``terminated`` and ``truncated`` are never both true; ``final_obs`` equals
    ``obs`` except where an automatic reset fired; the same key gives the same result; the
    state holds no PRNG key; a second call of the jitted step does not re-trace. Floats
    computed twice (``final_obs`` and ``obs``, vmapped and single steps) are compared within
    a relative tolerance of ``RTOL`` and an absolute one of ``ATOL``, since XLA may round
    two evaluations of one expression differently in the last bit.

    Args:
        env: the environment (with its wrappers).
        params: its params.
        num_steps: random steps to take (with automatic reset).
        num_envs: batch size of the vmap checks.
        seed: PRNG seed.

    Raises:
        EnvCheckError: listing every violation found.
    """
    key = jax.random.key(seed)
    problems = _abstract_problems(env, params, key)
    problems += _walk_problems(env, params, key, num_steps)
    problems += _vmap_problems(env, params, key, num_steps, num_envs)
    if problems:
        _raise(env, problems)
