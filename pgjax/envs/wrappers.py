"""Wrappers: ``TimeLimit``, ``AutoReset`` and ``EpisodeStats``.

Each wrapper is itself an ``Environment`` whose state is a named pytree holding the inner
state, so wrappers compose and stay vmappable.
"""

from __future__ import annotations

import inspect
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pgjax.envs.core import Environment, TabularModel, _is_concrete, check_action
from pgjax.envs.spaces import Box, Discrete
from pgjax.types import Array, EpisodeInfo, PRNGKey, TimeStep


class Wrapper(Environment):
    """Forwards everything to ``env``; subclasses override ``reset_env``/``step_env``.

    A subclass whose ``step_env`` takes a ``predrawn`` argument and passes it on to
    ``self.env.step`` lets the environments below it draw ahead (``predraw``) wherever
    it sits in the stack; one whose ``step_env`` has no such argument turns drawing
    ahead off below it (the results are the same, only slower).
    """

    def __init__(self, env: Environment):
        self.env = env
        self.name = env.name
        self._forwards = "predrawn" in inspect.signature(type(self).step_env).parameters

    def step(self, key: PRNGKey, state: Any, action: Array, params: Any,
             predrawn: Any = None) -> tuple[Any, TimeStep]:
        if not self._forwards:
            return Environment.step(self, key, state, action, params)
        if _is_concrete(action):
            check_action(self.action_space, action)
        return self.step_env(key, state, action, params, predrawn)  # type: ignore[call-arg]

    def predraw(self, keys: PRNGKey, params: Any) -> tuple[PRNGKey, Any]:
        if self._forwards:
            return self.env.predraw(keys, params)
        return keys, None

    @property
    def default_params(self) -> Any:
        return self.env.default_params

    @property
    def observation_space(self) -> Discrete | Box:
        return self.env.observation_space

    @property
    def action_space(self) -> Discrete | Box:
        return self.env.action_space

    @property
    def max_episode_steps(self) -> int | None:
        return self.env.max_episode_steps

    @property
    def unwrapped(self) -> Environment:
        return self.env.unwrapped

    def inner_state(self, state: Any) -> Any:
        """The wrapped environment's state inside this wrapper's ``state``: the state
        itself by default (a wrapper that keeps no state of its own, as ``AutoReset``);
        a wrapper whose state holds the inner one says where (``TimeLimit``: ``.inner``)."""
        return state

    def unwrapped_state(self, state: Any) -> Any:
        return self.env.unwrapped_state(self.inner_state(state))

    def model(self, params: Any) -> TabularModel:
        return self.env.model(params)

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[Any, TimeStep]:
        return self.env.reset(key, params)

    def step_env(  # type: ignore[override]
        self, key: PRNGKey, state: Any, action: Array, params: Any, predrawn: Any = None
    ) -> tuple[Any, TimeStep]:
        return self.env.step(key, state, action, params, predrawn)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.env!r})"


class TimeLimitState(NamedTuple):
    inner: Any
    step_count: Array


class TimeLimit(Wrapper):
    """Cut episodes after ``max_steps`` steps, reported as ``truncated`` (never terminated).

    A step that terminates for real on the last allowed step is reported as terminated
    only: the two flags are never both true.
    """

    def __init__(self, env: Environment, max_steps: int):
        if int(max_steps) < 1:
            raise ValueError(f"TimeLimit: max_steps={max_steps!r} must be a positive integer")
        super().__init__(env)
        self.max_steps = int(max_steps)

    @property
    def max_episode_steps(self) -> int | None:
        return self.max_steps

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[TimeLimitState, TimeStep]:
        inner, ts = self.env.reset(key, params)
        return TimeLimitState(inner, jnp.zeros((), jnp.int32)), ts

    def inner_state(self, state: Any) -> Any:
        return state.inner

    def step_env(  # type: ignore[override]
        self, key: PRNGKey, state: TimeLimitState, action: Array, params: Any,
        predrawn: Any = None,
    ) -> tuple[TimeLimitState, TimeStep]:
        inner, ts = self.env.step(key, state.inner, action, params, predrawn)
        count = state.step_count + 1
        truncated = (ts.truncated | (count >= self.max_steps)) & ~ts.terminated
        return TimeLimitState(inner, count), ts._replace(truncated=truncated)

    def __repr__(self) -> str:
        return f"TimeLimit({self.env!r}, max_steps={self.max_steps})"


def _select(pred: Array, on_true: Any, on_false: Any) -> Any:
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


PREDRAW_BYTES = 64 * 2**20  # largest block of reset states AutoReset draws ahead


class AutoReset(Wrapper):
    """Start a fresh episode, drawn from the step key, whenever one ends.

    On such a step ``obs`` is the first observation of the new episode and ``final_obs``
    the observation the transition really reached; reward and flags are those of the
    ending transition. The reset is always a new draw, never a cached first state.

    ``step(key, ...)`` splits ``k_step, k_reset = split_key(key)``, steps the inner
    environment with ``k_step`` and, where the episode ended, continues from
    ``env.reset(k_reset)``. ``predraw`` makes the same reset draws for many steps in one
    batched call (on a CPU each small PRNG call costs more than a CartPole step), unless
    those states would take more than ``PREDRAW_BYTES``; the results are the same.
    """

    @staticmethod
    def split_key(key: PRNGKey) -> tuple[PRNGKey, PRNGKey]:
        """``(k_step, k_reset)``: the keys of the inner step and of the reset draw."""
        k_step, k_reset = jax.random.split(key)
        return k_step, k_reset

    def below_autoreset(self) -> Environment:
        return self.env

    def predraw(self, keys: PRNGKey, params: Any) -> tuple[PRNGKey, Any]:
        flat = keys.reshape(-1)
        one = jax.eval_shape(lambda k: self.env.reset(k, params), flat[0])
        size = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(one))
        if size * flat.shape[0] > PREDRAW_BYTES:
            return keys, None
        k_step, k_reset = jax.vmap(self.split_key)(flat)
        resets = jax.vmap(self.env.reset, in_axes=(0, None))(k_reset, params)

        def back(x: Array) -> Array:
            return x.reshape(keys.shape + x.shape[1:])

        k_step, inner = self.env.predraw(back(k_step), params)
        return k_step, (jax.tree.map(back, resets), inner)

    def step_env(  # type: ignore[override]
        self, key: PRNGKey, state: Any, action: Array, params: Any, predrawn: Any = None
    ) -> tuple[Any, TimeStep]:
        if predrawn is None:
            key, key_reset = self.split_key(key)
            reset, inner = self.env.reset(key_reset, params), None
        else:
            reset, inner = predrawn
        next_state, ts = self.env.step(key, state, action, params, inner)
        reset_state, reset_ts = reset
        done = ts.terminated | ts.truncated
        new_state = _select(done, reset_state, next_state)
        obs = _select(done, reset_ts.obs, ts.obs)
        return new_state, ts._replace(obs=obs)


class EpisodeStatsState(NamedTuple):
    inner: Any
    episode_return: Array
    episode_length: Array


class EpisodeStats(Wrapper):
    """Record the return and length of each completed episode in ``info["episode"]``.

    ``info["episode"]`` is an ``EpisodeInfo``; its values are meaningful only where
    ``done`` is true, so no placeholder zero is ever counted as an episode.
    """

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[EpisodeStatsState, TimeStep]:
        inner, ts = self.env.reset(key, params)
        zero_f = jnp.zeros((), jnp.float32)
        zero_i = jnp.zeros((), jnp.int32)
        info = dict(ts.info, episode=EpisodeInfo(jnp.asarray(False), zero_f, zero_i))
        return EpisodeStatsState(inner, zero_f, zero_i), ts._replace(info=info)

    def inner_state(self, state: Any) -> Any:
        return state.inner

    def step_env(  # type: ignore[override]
        self, key: PRNGKey, state: EpisodeStatsState, action: Array, params: Any,
        predrawn: Any = None,
    ) -> tuple[EpisodeStatsState, TimeStep]:
        inner, ts = self.env.step(key, state.inner, action, params, predrawn)
        ret = state.episode_return + ts.reward
        length = state.episode_length + 1
        done = ts.terminated | ts.truncated
        info = dict(ts.info, episode=EpisodeInfo(done, ret, length))
        new_state = EpisodeStatsState(
            inner, jnp.where(done, 0.0, ret), jnp.where(done, 0, length).astype(jnp.int32)
        )
        return new_state, ts._replace(info=info)
