"""``check_env``: a public contract check for pgjax environments."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.envs.core import Environment
from pgjax.envs.wrappers import AutoReset


class EnvCheckError(AssertionError):
    """Raised by ``check_env`` with every contract violation it found."""


def _finite(tree: Any) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x, np.float64)))) for x in jax.tree.leaves(tree))


def check_env(
    env: Environment, params: Any, num_steps: int = 200, num_envs: int = 4, seed: int = 0
) -> None:
    """Check that ``env`` keeps the pgjax environment contract.

    Checks: ``reset`` and ``step`` run under ``jit`` and ``vmap``; a vmapped step equals the
    single steps; observations lie in the observation space and random actions in the action
    space; rewards and observations are finite; ``terminated`` and ``truncated`` are never
    both true; ``final_obs`` equals ``obs`` except where an automatic reset fired; the same
    key gives the same result; the state holds no PRNG key; a second call of the jitted
    step does not re-trace.

    Args:
        env: the environment (with its wrappers).
        params: its params.
        num_steps: random steps to take (with automatic reset).
        num_envs: batch size of the vmap checks.
        seed: PRNG seed.

    Raises:
        EnvCheckError: listing every violation found.
    """
    problems: list[str] = []
    obs_space, act_space = env.observation_space, env.action_space
    traces = {"step": 0}
    auto = AutoReset(env)

    def step(key: jax.Array, state: Any, action: Any) -> Any:
        traces["step"] += 1
        return auto.step(key, state, action, params)

    reset = jax.jit(lambda k: env.reset(k, params))
    jstep = jax.jit(step)
    key = jax.random.key(seed)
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
    num_episodes = 0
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
            problems.append(f"{where}: final_obs {np.asarray(ts.final_obs)} outside {obs_space}")
        if not (_finite(ts.obs) and _finite(ts.reward) and _finite(ts.final_obs)):
            problems.append(f"{where}: non-finite observation or reward")
        if jnp.asarray(ts.reward).shape != () or jnp.asarray(ts.terminated).shape != ():
            problems.append(f"{where}: reward and flags must be scalars")
        if bool(ts.terminated) and bool(ts.truncated):
            problems.append(f"{where}: terminated and truncated are both true")
        done = bool(ts.terminated) or bool(ts.truncated)
        num_episodes += int(done)
        same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(ts.obs),
                                                         jax.tree.leaves(ts.final_obs),
                                                         strict=True))
        if not done and not same:
            problems.append(f"{where}: final_obs differs from obs without an episode end")
        if problems:
            break
    if traces["step"] != 1:
        problems.append(f"the jitted step was traced {traces['step']} times, expected once")

    keys = jax.random.split(jax.random.fold_in(key, num_steps + 1), num_envs)
    try:
        states, tss = jax.jit(jax.vmap(lambda k: env.reset(k, params)))(keys)
        actions = jax.vmap(act_space.sample)(keys)
        vstep = jax.jit(jax.vmap(lambda k, s, a: env.step(k, s, a, params)))
        _, vts = vstep(keys, states, actions)
        for j in range(num_envs):
            s_j = jax.tree.map(lambda x, j=j: x[j], states)
            _, ts_j = jax.jit(lambda k, s, a: env.step(k, s, a, params))(
                keys[j], s_j, actions[j]
            )
            got = jax.tree.map(lambda x, j=j: x[j], vts)
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(ts_j), strict=True):
                if not np.allclose(np.asarray(a), np.asarray(b), atol=1e-6, equal_nan=True):
                    problems.append("vmapped step differs from the single-environment step")
                    break
    except Exception as exc:  # a failure to vmap is itself a contract violation
        problems.append(f"vmap over reset/step failed: {type(exc).__name__}: {exc}")
    if problems:
        listing = "\n  - ".join(dict.fromkeys(problems))
        raise EnvCheckError(f"{env!r} breaks the environment contract:\n  - {listing}")
