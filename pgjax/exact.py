"""Exact objective and gradient for finite MDPs, from an environment's ``TabularModel``.

For a policy over observations ``pi(a | obs(s))`` the state values solve the linear system
``(I - gamma P_pi) v = r_pi`` (terminal rows of ``P`` are zero), and
``J(theta) = start . v``. Everything is differentiable, so ``jax.grad`` of ``objective``
gives the exact policy gradient. Time limits are ignored: values are those of the
untruncated problem.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from pgjax.envs.core import Environment, TabularModel
from pgjax.nets import Network
from pgjax.types import Array


def state_values(model: TabularModel, probs: Array, rewards: Array | None = None) -> Array:
    """Values ``v[S]`` of the policy ``probs[S, A]`` by a linear solve.

    Args:
        model: the MDP.
        probs: ``[S, A]`` action probabilities in each state.
        rewards: ``[S, A]`` rewards to use instead of ``model.rewards`` (for example ones,
            to get expected episode lengths).

    Returns:
        ``[S]`` values (0 in terminal states).
    """
    r = model.rewards if rewards is None else rewards
    p_pi = jnp.einsum("sa,sat->st", probs, model.transitions)
    r_pi = jnp.sum(probs * r, axis=-1) * ~model.terminal
    eye = jnp.eye(p_pi.shape[0], dtype=p_pi.dtype)
    return jnp.linalg.solve(eye - model.gamma * p_pi, r_pi)


def objective(model: TabularModel, probs: Array) -> Array:
    """``J = sum_s start[s] v[s]`` for the policy ``probs[S, A]`` (a scalar)."""
    return model.start @ state_values(model, probs)


def expected_length(model: TabularModel, probs: Array) -> Array:
    """Expected number of steps per episode from the start distribution (undiscounted)."""
    ones = jnp.ones_like(model.rewards)
    undiscounted = model._replace(gamma=1.0)
    return undiscounted.start @ state_values(undiscounted, probs, ones)


def policy_probs(policy: Network, params: Any, model: TabularModel) -> Array:
    """``[S, A]`` probabilities of a categorical policy network on each state's observation."""
    return policy.apply(params, model.obs).probs


def make_objective(
    env: Environment, env_params: Any, policy: Network
) -> Callable[[Any], Array]:
    """``J(policy_params)``: the exact expected return of the policy from the start.

    ``jax.grad(make_objective(env, params, policy))(theta)`` is the exact policy gradient.
    """
    model = env.model(env_params)

    def value_of(policy_params: Any) -> Array:
        return objective(model, policy_probs(policy, policy_params, model))

    return value_of


def exact_gradient(env: Environment, env_params: Any, policy: Network, params: Any) -> Any:
    """The exact gradient of ``J`` at ``params`` (same pytree structure)."""
    return jax.grad(make_objective(env, env_params, policy))(params)
