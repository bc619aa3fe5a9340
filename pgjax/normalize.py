"""Running statistics for observation normalisation and reward scaling, as pytrees."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from pgjax.types import Array


class RunningStats(NamedTuple):
    """Mean and variance of a stream of vectors (Chan et al.'s parallel update)."""

    mean: Array
    var: Array
    weight: Array


def init_stats(shape: tuple[int, ...]) -> RunningStats:
    """Empty statistics (mean 0, variance 1, a tiny count so the first merge dominates)."""
    return RunningStats(jnp.zeros(shape), jnp.ones(shape), jnp.asarray(1e-4))


def merge_moments(count: Array, mean: Array, var: Array, batch_count: Array,
                  batch_mean: Array, batch_var: Array) -> tuple[Array, Array, Array]:
    """The count, mean and (population) variance of two sets of values merged (Chan et
    al.): the one pairwise merge of running statistics (``update_stats``, the search's
    observation filter). With ``batch_count == 0`` the result is the first set's only
    where the caller keeps it (the variance divides by ``max(count + batch_count, 1)``).

    Args:
        count, mean, var: the first set (``[]``, ``[*shape]``, ``[*shape]``).
        batch_count, batch_mean, batch_var: the second.

    Returns:
        ``(count, mean, var)`` of both.
    """
    total = count + batch_count
    safe = jnp.maximum(total, 1.0)
    delta = batch_mean - mean
    new_mean = mean + delta * batch_count / safe
    m2 = var * count + batch_var * batch_count + delta**2 * count * batch_count / safe
    return total, new_mean, m2 / safe


def pool_moments(counts: Array, means: Array, variances: Array) -> tuple[Array, Array, Array]:
    """The count, mean and (population) variance of ``B`` groups pooled at once:
    ``counts[B, 1, ...]``, ``means[B, *shape]``, ``variances[B, *shape]`` (the
    environments of a rollout, ``pgjax.rollout.rollout_returns``).

    Returns:
        ``(count[], mean[*shape], var[*shape])``.
    """
    count = jnp.sum(counts)
    mean = jnp.sum(counts * means, axis=0) / jnp.maximum(count, 1.0)
    var = jnp.sum(counts * (variances + (means - mean) ** 2), axis=0) / jnp.maximum(count, 1.0)
    return count, mean, var


def update_stats(stats: RunningStats, x: Array, mask: Array | None = None) -> RunningStats:
    """Merge a batch ``x[N, *shape]`` (rows where ``mask``) into ``stats``."""
    w = jnp.ones(x.shape[:1]) if mask is None else mask.astype(jnp.float32)
    wx = w.reshape((-1,) + (1,) * (x.ndim - 1))
    n = jnp.sum(w)
    batch_mean = jnp.sum(wx * x, axis=0) / jnp.maximum(n, 1.0)
    batch_var = jnp.sum(wx * (x - batch_mean) ** 2, axis=0) / jnp.maximum(n, 1.0)
    total, mean, var = merge_moments(stats.weight, stats.mean, stats.var, n, batch_mean,
                                     batch_var)
    new = RunningStats(mean, var, total)
    empty = n == 0
    return RunningStats(*(jnp.where(empty, a, b) for a, b in zip(stats, new, strict=True)))


def normalize(stats: RunningStats, x: Array, clip: float | Array) -> Array:
    """``clip((x - mean) / sqrt(var + 1e-8), -clip, clip)``."""
    return jnp.clip((x - stats.mean) / jnp.sqrt(stats.var + 1e-8), -clip, clip)
