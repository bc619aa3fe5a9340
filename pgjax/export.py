"""Export a trained policy as a plain function of observations."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pgjax.types import Array, Learner, PRNGKey


def policy_action(learner: Learner, state: Any, obs: Array, deterministic: bool,
                  key: PRNGKey | None = None) -> Array:
    """The environment's action of a trained learner: the mode (or a sample with ``key``)
    of its distribution at ``obs[B, *obs_shape]`` (its observation normalisation applied),
    mapped by its ``env_action``; ``[B, *action_shape]``. The one "act with a trained
    state" of exported and saved policies."""
    dist = learner.distribution(state, obs)
    action = dist.mode() if deterministic else dist.sample(key)
    if learner.env_action is not None:
        action = learner.env_action(action)
    return action  # type: ignore[no-any-return]


def memory_policy_action(learner: Learner, state: Any, obs: Array, memory: Any,
                         deterministic: bool, key: PRNGKey | None = None
                         ) -> tuple[Array, Any]:
    """``policy_action`` of a policy with memory (``Learner.initial_memory``): the
    environment's action at ``obs[B, *obs_shape]`` and the memory after it, from
    ``memory`` (leaves ``[B, ...]``; ``learner.initial_memory(B)`` at an episode's start)."""
    k = jax.random.key(0) if key is None else key  # the mode draws nothing
    action, _, memory = learner.act(k, state, obs, deterministic, memory)
    if learner.env_action is not None:
        action = learner.env_action(action)
    return action, memory


class MemoryPolicy:
    """A policy with memory as a function: ``policy(obs, key=None, memory=None) ->
    (action, memory)``.

    ``obs`` is one observation ``[*obs_shape]`` (memory leaves ``[...]``) or a batch
    ``[B, *obs_shape]`` (memory leaves ``[B, ...]``); ``memory=None`` is an episode's start
    (``initial_memory``). Pass the returned memory with the next observation of the same
    episode. NumPy in, NumPy out; JAX in, JAX out.
    """

    def __init__(self, call: Callable[..., tuple[Any, Any]], memory_leaves: list[Any],
                 memory_tree: Any, obs_shape: tuple[int, ...], obs_dtype: Any,
                 greedy: bool):
        self._call = call  # call(key_data | None, obs[B], memory[B]) -> (action[B], memory[B])
        self._leaves = [(tuple(int(d) for d in x.shape), np.dtype(x.dtype))
                        for x in memory_leaves]
        self._tree = memory_tree
        self._obs_shape = tuple(obs_shape)
        self._obs_dtype = np.dtype(obs_dtype)
        self.greedy = bool(greedy)

    def initial_memory(self, batch: int | None = None) -> Any:
        """Zeros: the memory at an episode's start, for one observation (``None``) or a
        batch of ``batch``."""
        lead = () if batch is None else (int(batch),)
        return jax.tree.unflatten(self._tree, [np.zeros(lead + shape, dtype)
                                               for shape, dtype in self._leaves])

    def __call__(self, obs: Any, key: PRNGKey | Any = None, memory: Any = None
                 ) -> tuple[Any, Any]:
        is_jax = isinstance(obs, jax.Array)
        x = obs if is_jax else np.asarray(obs, self._obs_dtype)
        n = len(self._obs_shape)
        if x.ndim not in (n, n + 1) or tuple(x.shape[x.ndim - n:]) != self._obs_shape:
            raise ValueError(f"obs of shape {tuple(x.shape)} is not allowed: this policy "
                             f"takes one observation {self._obs_shape} or a batch "
                             f"[B, {', '.join(map(str, self._obs_shape))}]")
        single = x.ndim == n
        if memory is None:
            memory = self.initial_memory(None if single else int(x.shape[0]))
        if single:
            x = x[None]
            memory = jax.tree.map(lambda m: m[None], memory)
        data = None
        if not self.greedy:
            if key is None:
                raise ValueError("a sampling policy (greedy=False) needs key=")
            is_key = hasattr(key, "dtype") and jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
            data = jax.random.key_data(key) if is_key else jnp.asarray(key, jnp.uint32)
        action, memory = self._call(data, x, memory)
        if single:
            action, memory = action[0], jax.tree.map(lambda m: m[0], memory)
        if not is_jax:
            action, memory = np.asarray(action), jax.tree.map(np.asarray, memory)
        return action, memory


def export_policy(
    learner: Learner, state: Any, deterministic: bool = True
) -> Callable[..., Any]:
    """``policy(obs, key=None) -> action`` of a trained learner.

    ``obs`` is one observation ``[*obs_shape]`` or a batch ``[B, *obs_shape]``; the action
    has the same leading shape. The learner's observation normalisation (its running
    statistics at export time) is applied exactly as when acting and evaluating, and so is
    its ``env_action`` (clipping or squashing into a ``Box``): the action is the
    environment's. A deterministic policy returns the distribution's mode; a stochastic
    one needs ``key``.
    Numpy (or list) input gives numpy output; JAX input gives JAX output. The function is
    compiled once per input shape.

    A policy with memory (``Learner.initial_memory``) is a ``MemoryPolicy``:
    ``policy(obs, key=None, memory=None) -> (action, memory)``.
    """
    if learner.initial_memory is not None:
        return _export_memory_policy(learner, state, deterministic)
    if learner.distribution is None:
        raise ValueError("this learner does not expose its policy distribution")
    space = learner.spec.observation_space if learner.spec is not None else None
    obs_ndim = len(space.shape) if space is not None else None
    dtype = np.dtype(space.dtype) if space is not None else np.dtype(np.float32)

    def act(obs: Array, key: PRNGKey | None) -> Array:
        return policy_action(learner, state, obs, deterministic, key)

    compiled = jax.jit(act)

    def policy(obs: Any, key: PRNGKey | None = None) -> Any:
        if not deterministic and key is None:
            raise ValueError("a stochastic exported policy needs key=")
        is_jax = isinstance(obs, jax.Array)
        x = obs if is_jax else np.asarray(obs, dtype)
        single = obs_ndim is not None and x.ndim == obs_ndim
        if single:
            x = x[None]
        out = compiled(x, key)
        if single:
            out = out[0]
        return out if is_jax else np.asarray(out)

    return policy


def _export_memory_policy(learner: Learner, state: Any, deterministic: bool) -> MemoryPolicy:
    if learner.spec is None:
        raise ValueError("this learner was built without an EnvSpec, so its spaces are unknown")
    space = learner.spec.observation_space
    leaves, tree = jax.tree.flatten(jax.eval_shape(lambda: learner.initial_memory(1)))

    @jax.jit
    def call(key_data: Array | None, obs: Array, memory: Any) -> tuple[Array, Any]:
        key = None if key_data is None else jax.random.wrap_key_data(key_data)
        return memory_policy_action(learner, state, obs, memory, deterministic, key)

    return MemoryPolicy(call, [jax.ShapeDtypeStruct(x.shape[1:], x.dtype) for x in leaves],
                        tree, tuple(space.shape), space.dtype, deterministic)
