"""Exact objective and gradient for finite MDPs, from an environment's ``TabularModel``.

For a policy over observations ``pi(a | obs(s))`` the state values solve the linear system
``(I - gamma P_pi) v = r_pi`` (terminal rows of ``P`` are zero), and
``J(theta) = start . v``. Everything is differentiable, so ``jax.grad`` of ``objective``
gives the exact policy gradient. Time limits are ignored: values are those of the
untruncated problem.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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


class MemorylessOptimum(NamedTuple):
    """The best memoryless policy ``best_memoryless`` found.

    Attributes:
        value: its exact ``J`` from the start distribution (a float).
        probs: ``[S, A]`` its action probabilities in each state (equal rows for states
            with the same observation).
        observations: ``[K, F]`` the distinct observations (flattened), in the order of
            ``obs_probs``.
        obs_probs: ``[K, A]`` its action probabilities per distinct observation.
    """

    value: float
    probs: np.ndarray
    observations: np.ndarray
    obs_probs: np.ndarray


def best_memoryless(model: TabularModel, num_restarts: int = 16, num_steps: int = 2000,
                    learning_rate: float = 0.05, seed: int = 0) -> MemorylessOptimum:
    """The best expected return of a memoryless policy ``pi(a | obs(s))``: what any policy
    without memory can reach on a task whose observations alias states.

    Maximises the exact ``J`` over softmax policies with one logit vector per distinct
    observation, by Adam on the exact gradient from ``num_restarts`` random starts, and
    keeps the best. ``J`` need not be concave in the logits, so this is the best of the
    local optima found: a policy that reaches ``value`` exists, and on the tasks shipped
    here it equals the closed-form optimum (the T-maze's ``1.95``, checked in the tests).
    Deterministic optima are approached as logits grow, so ``value`` is within a small
    tolerance below them.

    Args:
        model: the MDP (``env.model(params)`` of a ``TabularEnv``).
        num_restarts, num_steps, learning_rate, seed: the search.

    Returns:
        A ``MemorylessOptimum``.
    """
    import optax

    flat = np.asarray(model.obs, np.float32).reshape(model.obs.shape[0], -1)
    observations, inverse = np.unique(flat, axis=0, return_inverse=True)
    index = jnp.asarray(inverse.reshape(-1))
    num_actions = int(model.rewards.shape[1])
    optimizer = optax.adam(learning_rate)

    def value_of(logits: Array) -> Array:
        return objective(model, jax.nn.softmax(logits)[index])

    def search(key: Array) -> tuple[Array, Array]:
        logits = jax.random.normal(key, (len(observations), num_actions))

        def step(carry: tuple[Array, Any], _: None) -> tuple[tuple[Array, Any], None]:
            x, state = carry
            grad = jax.grad(value_of)(x)
            updates, state = optimizer.update(-grad, state, x)  # ascent
            return (optax.apply_updates(x, updates), state), None

        (logits, _), _ = jax.lax.scan(step, (logits, optimizer.init(logits)), None,
                                      num_steps)
        return value_of(logits), logits

    keys = jax.random.split(jax.random.key(seed), num_restarts)
    values, logits = jax.jit(jax.vmap(search))(keys)
    values = np.where(np.isfinite(np.asarray(values)), np.asarray(values), -np.inf)
    best = int(np.argmax(values))
    obs_probs = np.asarray(jax.nn.softmax(logits[best]))
    return MemorylessOptimum(float(values[best]), obs_probs[np.asarray(index)], observations,
                             obs_probs)


def best_with_memory(model: TabularModel, horizon: int) -> float:
    """The best expected return of any policy that remembers everything it has observed,
    over the first ``horizon`` steps: the optimum a policy with memory can reach.

    Exact finite-horizon planning over beliefs (the distribution over states given the
    observations and actions so far; the episode's end is observed): ``V_h(b) = max_a
    [r(b, a) + gamma sum_o P(o | b, a) V_{h-1}(b'_{a,o})]``. Beliefs are kept as exact
    sums of the model's probabilities and shared between histories that reach the same
    one, which keeps the search small on the tabular tasks shipped here (deterministic
    moves; a model whose beliefs never repeat grows as ``(A K)^horizon``, K distinct
    observations). With ``horizon`` the task's time limit this is the optimum under it;
    on a fully observed task it is the MDP's optimal value.

    Args:
        model: the MDP with its observations (``env.model(params)`` of a ``TabularEnv``).
        horizon: steps (the time limit), at least 1.

    Returns:
        The optimal expected return from the start distribution (a float).

    Raises:
        ValueError: for ``horizon`` below 1.
    """
    if int(horizon) < 1:
        raise ValueError(f"horizon={horizon} must be at least 1 (the steps to plan over)")
    trans = np.asarray(model.transitions, np.float64)
    rewards = np.asarray(model.rewards, np.float64)
    live = ~np.asarray(model.terminal, bool)
    flat = np.asarray(model.obs, np.float64).reshape(trans.shape[0], -1)
    _, obs_id = np.unique(flat, axis=0, return_inverse=True)
    obs_id = obs_id.reshape(-1)
    gamma = float(model.gamma)
    memo: dict[tuple[bytes, int], float] = {}

    def value(belief: np.ndarray, steps: int) -> float:
        """``V`` of a normalised belief over live states with ``steps`` left."""
        key = (np.round(belief, 12).tobytes(), steps)
        if key in memo:
            return memo[key]
        best = -np.inf
        for a in range(trans.shape[1]):
            total = float(belief @ rewards[:, a])
            if steps > 1:
                nxt = (belief @ trans[:, a, :]) * live
                for o in np.unique(obs_id[nxt > 0]):
                    mass = np.where(obs_id == o, nxt, 0.0)
                    p = float(mass.sum())
                    total += gamma * p * value(mass / p, steps - 1)
            best = max(best, total)
        memo[key] = best
        return best

    start = np.asarray(model.start, np.float64) * live
    result = 0.0
    for o in np.unique(obs_id[start > 0]):
        mass = np.where(obs_id == o, start, 0.0)
        result += float(mass.sum()) * value(mass / mass.sum(), int(horizon))
    return result
