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


def update_stats(stats: RunningStats, x: Array, mask: Array | None = None) -> RunningStats:
    """Merge a batch ``x[N, *shape]`` (rows where ``mask``) into ``stats``."""
    w = jnp.ones(x.shape[:1]) if mask is None else mask.astype(jnp.float32)
    wx = w.reshape((-1,) + (1,) * (x.ndim - 1))
    n = jnp.sum(w)
    batch_mean = jnp.sum(wx * x, axis=0) / jnp.maximum(n, 1.0)
    batch_var = jnp.sum(wx * (x - batch_mean) ** 2, axis=0) / jnp.maximum(n, 1.0)
    total = stats.weight + n
    delta = batch_mean - stats.mean
    mean = stats.mean + delta * n / total
    m2 = stats.var * stats.weight + batch_var * n + delta**2 * stats.weight * n / total
    new = RunningStats(mean, m2 / total, total)
    empty = n == 0
    return RunningStats(*(jnp.where(empty, a, b) for a, b in zip(stats, new, strict=True)))


def normalize(stats: RunningStats, x: Array, clip: float | Array) -> Array:
    """``clip((x - mean) / sqrt(var + 1e-8), -clip, clip)``."""
    return jnp.clip((x - stats.mean) / jnp.sqrt(stats.var + 1e-8), -clip, clip)
