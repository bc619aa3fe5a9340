"""Export a trained policy as a plain function of observations."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pgjax.types import Array, Learner, PRNGKey


def export_policy(
    learner: Learner, state: Any, deterministic: bool = True
) -> Callable[..., Array]:
    """``policy(obs[B, ...], key=None) -> action[B, ...]`` of a trained learner.

    The learner's observation normalisation (its running statistics at export time) is
    applied exactly as when acting and evaluating. A deterministic policy returns the
    distribution's mode; a stochastic one needs ``key``.
    """
    if learner.distribution is None:
        raise ValueError("this learner does not expose its policy distribution")

    def policy(obs: Any, key: PRNGKey | None = None) -> Array:
        dist = learner.distribution(state, obs)
        if deterministic:
            return dist.mode()  # type: ignore[no-any-return]
        if key is None:
            raise ValueError("a stochastic exported policy needs key=")
        return dist.sample(key)  # type: ignore[no-any-return]

    return policy
