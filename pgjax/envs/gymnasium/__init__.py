"""Gymnasium adapters, both ways.

pgjax to gymnasium (fast: one jitted call per step)::

    env = pgjax.envs.gymnasium.to_gymnasium("CartPole-v1", render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

    envs = pgjax.envs.gymnasium.to_gymnasium_vector("CartPole-v1", num_envs=8)  # one vmapped step

``to_gymnasium`` gives a ``gymnasium.Env`` that holds the pgjax state and a PRNG key
between calls: ``reset(seed=s)`` restarts the key stream at ``jax.random.key(s)``, and every
reset or step splits that key (``key, k = jax.random.split(key)``) and uses ``k``, so a
seed gives a reproducible sequence of episodes and ``reset()`` without a seed continues
the stream. The jitted reset and step are shared by every adapter of the same environment
object (compiled once per environment, action dtype and params structure).
``to_gymnasium_vector`` runs ``num_envs`` of these key streams in one vmapped call, with
environment ``i`` seeded by ``seed + i`` as gymnasium's ``SyncVectorEnv`` does, and reports
automatic resets in gymnasium 1.x's ``SAME_STEP`` or ``NEXT_STEP`` layout, so it gives the
same results as a ``SyncVectorEnv`` of ``to_gymnasium`` environments.

gymnasium to pgjax (slow: a host round-trip per step)::

    env, params = pgjax.envs.gymnasium.from_gymnasium("CartPole-v1")
    result = pgjax.train((env, params), "ppo", total_steps=20_000)

``from_gymnasium`` steps a pool of ordinary gymnasium environments from JAX through
``jax.pure_callback``; see ``HostGymEnv`` for how it stays correct under pgjax's automatic
resets, ``vmap`` and episode rollouts, and for its limits.

gymnasium is imported only when one of these functions (or the classes ``GymEnv`` and
``GymVectorEnv``) is used: ``import pgjax`` does not import it.

The package: ``spaces`` (both ways), ``env`` (``to_gymnasium``, ``to_gymnasium_vector``),
``vector`` (``GymVectorEnv``, a file that imports gymnasium, imported on first use) and
``host`` (``from_gymnasium``'s pool of gymnasium environments).
"""


from __future__ import annotations

from typing import Any

from pgjax.envs.gymnasium.env import AUTORESET_MODES, RENDER_SIZE, to_gymnasium, to_gymnasium_vector
from pgjax.envs.gymnasium.host import HostGymEnv, HostGymState, HostPoolStats, from_gymnasium
from pgjax.envs.gymnasium.spaces import from_gymnasium_space, to_gymnasium_space


def __getattr__(name: str) -> Any:
    """``GymEnv`` and ``GymVectorEnv``, which import gymnasium, on first use."""
    if name == "GymEnv":
        from pgjax.envs.gymnasium.env import _gym_env_class

        return _gym_env_class()
    if name == "GymVectorEnv":
        from pgjax.envs.gymnasium.vector import GymVectorEnv

        return GymVectorEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "AUTORESET_MODES",
    "RENDER_SIZE",
    "HostGymEnv",
    "HostGymState",
    "HostPoolStats",
    "from_gymnasium",
    "from_gymnasium_space",
    "to_gymnasium",
    "to_gymnasium_space",
    "to_gymnasium_vector",
]
