"""Export a trained policy as a plain function of observations."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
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
    """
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
