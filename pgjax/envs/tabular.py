"""Finite environments defined by their exact model.

A ``TabularEnv`` samples its dynamics from the very ``TabularModel`` that ``pgjax.exact``
solves, so the sampled and the exact problem cannot drift apart. The state is the index of
the current state (``int32``); the observation is ``model.obs[state]``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from pgjax.envs.core import Environment, TabularModel, make_timestep
from pgjax.types import Array, PRNGKey, TimeStep


class TabularEnv(Environment):
    """Base class: subclasses define ``model(params)`` and optionally ``sample_reward``."""

    def sample_reward(
        self,
        key: PRNGKey,
        state: Array,
        action: Array,
        next_state: Array,
        params: Any,
        model: TabularModel,
    ) -> Array:
        """Reward of one transition; by default its expectation ``model.rewards[s, a]``.

        Overrides must keep ``model.rewards[s, a]`` the expectation of what they sample.
        """
        return model.rewards[state, action]

    def step_info(self, state: Array, action: Array, params: Any) -> dict[str, Array]:
        """Extra per-step information (same structure on reset, with a dummy action)."""
        return {}

    def reset_env(self, key: PRNGKey, params: Any) -> tuple[Array, TimeStep]:
        model = self.model(params)
        state = jax.random.categorical(key, jnp.log(model.start)).astype(jnp.int32)
        ts = make_timestep(model.obs[state], 0.0, False)
        info = self.step_info(state, jnp.zeros((), jnp.int32), params)
        return state, ts._replace(info=jax.tree.map(jnp.zeros_like, info))

    def step_env(
        self, key: PRNGKey, state: Array, action: Array, params: Any
    ) -> tuple[Array, TimeStep]:
        model = self.model(params)
        action = jnp.asarray(action, jnp.int32)
        k_next, k_reward = jax.random.split(key)
        num_states = model.start.shape[0]
        stay = jax.nn.one_hot(state, num_states)
        row = jnp.where(model.terminal[state], stay, model.transitions[state, action])
        next_state = jax.random.categorical(k_next, jnp.log(row)).astype(jnp.int32)
        reward = self.sample_reward(k_reward, state, action, next_state, params, model)
        ts = make_timestep(model.obs[next_state], reward, model.terminal[next_state])
        return next_state, ts._replace(info=self.step_info(state, action, params))


def deterministic_transitions(next_state: Array, num_states: int) -> Array:
    """``[S, A]`` table of next-state indices to ``[S, A, S]`` one-hot probabilities."""
    return jax.nn.one_hot(next_state, num_states, dtype=jnp.float32)
