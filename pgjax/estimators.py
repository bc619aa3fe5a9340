"""Likelihood-ratio (REINFORCE) gradient estimates: step weights, the surrogate, and the
Monte-Carlo estimator with standard errors, to compare with ``pgjax.exact``.

The REINFORCE learner (``pgjax.algos.reinforce``) builds its updates from the same
``step_weights`` and ``surrogate``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pgjax.distributions import sample_action
from pgjax.envs.core import Environment
from pgjax.nets import Network
from pgjax.returns import episode_return, episode_start_index, reward_to_go
from pgjax.rollout import reset_batch, rollout_episodes, training_env
from pgjax.types import Array, PRNGKey, Transition

ESTIMATORS = ("return", "reward_to_go")


def _batched(fn: Any) -> Any:
    """vmap a one-trajectory function over the batch axis 1 of ``[T, B]`` arrays."""
    return jax.vmap(fn, in_axes=1, out_axes=1)


def step_weights(
    batch: Transition,
    gamma: Array | float,
    estimator: str,
    final_value: Array | None = None,
    discount_weights: bool = False,
) -> tuple[Array, Array]:
    """Per-step weights of the likelihood-ratio estimator, before any baseline.

    Args:
        batch: ``Transition[T, B]`` from an episode-mode rollout.
        gamma: discount.
        estimator: ``"return"`` (``R(tau)`` on every step) or ``"reward_to_go"`` (``G_t``).
        final_value: ``[T, B]`` ``V(final_obs)`` for bootstrapping truncated steps.
        discount_weights: also return the book's ``gamma^t`` factors (else ones).

    Returns:
        ``(weights[T, B], discounts[T, B])``.
    """
    fv = jnp.zeros_like(batch.reward) if final_value is None else final_value
    if estimator == "return":
        w = _batched(lambda r, te, tr, v: episode_return(r, te, tr, gamma, v))(
            batch.reward, batch.terminated, batch.truncated, fv
        )
    else:
        w = _batched(lambda r, te, tr, v: reward_to_go(r, te, tr, gamma, v))(
            batch.reward, batch.terminated, batch.truncated, fv
        )
    if discount_weights:
        start = _batched(episode_start_index)(batch.terminated, batch.truncated)
        t = jnp.arange(batch.reward.shape[0])[:, None]
        disc = jnp.asarray(gamma, jnp.float32) ** (t - start).astype(jnp.float32)
    else:
        disc = jnp.ones_like(w)
    return w, disc


def surrogate(policy: Network, params: Any, batch: Transition, advantages: Array) -> Array:
    """Per-episode surrogate ``sum_t valid * A_t * log pi(a_t | s_t)``, ``[B]``.

    Its gradient, averaged over episodes, is the Monte-Carlo policy gradient.
    """
    logp = policy.apply(params, batch.obs).log_prob(batch.action)
    return jnp.sum(jnp.where(batch.valid, jax.lax.stop_gradient(advantages) * logp, 0.0), axis=0)


class GradientEstimate(NamedTuple):
    """A Monte-Carlo gradient: the mean, the per-episode samples and the standard error."""

    mean: Any
    per_episode: Any
    stderr: Any


def estimate_gradient(
    key: PRNGKey,
    env: Environment,
    env_params: Any,
    policy: Network,
    params: Any,
    num_episodes: int,
    max_steps: int,
    gamma: float = 1.0,
    estimator: str = "return",
    baseline_fn: Any = None,
) -> GradientEstimate:
    """The REINFORCE gradient estimate of ``J`` at ``params`` from ``num_episodes`` episodes.

    Args:
        key: PRNG key.
        env, env_params: the environment (unwrapped episodes run up to ``max_steps``).
        policy, params: the policy network and its parameters.
        num_episodes: ``N`` independent episodes, run in parallel.
        max_steps: the longest episode simulated (cut as truncation).
        gamma: discount.
        estimator: ``"return"`` or ``"reward_to_go"``.
        baseline_fn: optional ``b(obs[..., *obs_shape]) -> [...]`` subtracted from weights.

    Returns:
        ``GradientEstimate`` with leaves ``[...]`` (mean, stderr) and ``[N, ...]`` samples.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator={estimator!r} is not allowed: one of {list(ESTIMATORS)}")
    wrapped = training_env(env, episode_mode=True)
    k_reset, k_run = jax.random.split(key)

    def act_fn(k: PRNGKey, obs: Any) -> tuple[Array, Array]:
        return sample_action(policy.apply(params, obs), k)

    carry = reset_batch(k_reset, wrapped, env_params, num_episodes)
    _, batch = rollout_episodes(k_run, wrapped, env_params, act_fn, carry, max_steps)
    w, _ = step_weights(batch, gamma, estimator)
    if baseline_fn is not None:
        w = w - baseline_fn(batch.obs)

    def one_episode(episode: Transition, weights: Array) -> Any:
        # Restore a batch axis of one, then differentiate that episode's surrogate alone.
        one = jax.tree.map(lambda x: x[:, None], episode)
        return jax.grad(lambda p: surrogate(policy, p, one, weights[:, None])[0])(params)

    per_episode = jax.vmap(one_episode, in_axes=(1, 1))(batch, w)
    mean = jax.tree.map(lambda g: g.mean(0), per_episode)
    stderr = jax.tree.map(lambda g: g.std(0, ddof=1) / jnp.sqrt(g.shape[0]), per_episode)
    return GradientEstimate(mean, per_episode, stderr)
